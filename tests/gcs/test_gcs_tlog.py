"""Telemetry logs: the byte layout, `amv-gcs log record` (both directions), and pymavlink's readers."""

from __future__ import annotations

import csv
import io
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from gcs.cli import main
from gcs.tlog import LINK_SENT, TlogError, TlogWriter, read_tlog
from gcs_fake_vehicle import FakeVehicle, free_udp_port
from mavlink_dialect import Codec, mavlink as M

REPO = Path(__file__).resolve().parents[2]


def test_record_layout_is_big_endian_microseconds_then_the_raw_frame(tmp_path):
    vehicle, gcs = Codec(3, 1), Codec(255, 190)
    rx = vehicle.pack(M.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3))
    tx = gcs.pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    t = 1_797_000_000_123_457  # us since the epoch (2026)
    with TlogWriter(tmp_path / "a.tlog") as w:
        w.write(rx, sent=False, time_us=t)
        w.write(tx, sent=True, time_us=t + 1000)
    raw = (tmp_path / "a.tlog").read_bytes()
    assert len(raw) == 8 + len(rx) + 8 + len(tx)
    (t0,) = struct.unpack(">Q", raw[:8])
    assert t0 == t & ~3 and t0 & 3 == 0  # received: low bits 0
    assert raw[8:8 + len(rx)] == rx and raw[8] == 0xFD
    (t1,) = struct.unpack(">Q", raw[8 + len(rx): 16 + len(rx)])
    assert t1 == ((t + 1000) & ~3) | LINK_SENT  # sent: low bits 3, as MAVProxy marks its own
    assert raw[16 + len(rx):] == tx
    recs = list(read_tlog(tmp_path / "a.tlog"))
    assert [(r.sent, r.msg.get_srcSystem()) for r in recs] == [(False, 3), (True, 255)]


def test_read_tlog_rejects_other_files_and_resyncs_after_garbage(tmp_path):
    (tmp_path / "x.txt").write_text("hello, not a log\n" * 10)
    with pytest.raises(TlogError, match="not a MAVLink telemetry log"):
        list(read_tlog(tmp_path / "x.txt"))
    (tmp_path / "empty.tlog").write_bytes(b"")
    with pytest.raises(TlogError, match="empty file"):
        list(read_tlog(tmp_path / "empty.tlog"))
    c = Codec(3, 1)
    f = tmp_path / "g.tlog"
    with TlogWriter(f) as w:
        for i in range(3):
            w.write(c.pack(M.MAVLink_heartbeat_message(2, 12, 1, i, 3, 3)), time_us=1_797_000_000_000_000 + i)
    data = f.read_bytes()
    one = len(data) // 3
    f.write_bytes(data[:one] + b"\x00\xfdjunk" + data[one:] + data[:5])  # garbage inside, truncated tail
    assert [r.msg.custom_mode for r in read_tlog(f)] == [0, 1, 2]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """`amv-gcs log record` of a fake vehicle for 1.5 s (it also asks for higher stream rates)."""
    out = tmp_path_factory.mktemp("rec") / "fake.tlog"
    port = free_udp_port()
    with FakeVehicle(port, sysid=4) as v:
        rc = main(["--connect", f"udpin:127.0.0.1:{port}", "log", "record", str(out), "--duration", "1.5"])
        assert rc == 0
        intervals = [m for m in v.of_type("COMMAND_LONG") if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]
    # four streams raised to 20 Hz, then reset to the vehicle's defaults (0) at the end
    assert sorted((int(m.param1), m.param2) for m in intervals) == sorted(
        [(mid, 50000.0) for mid in (45000, 45001, 32, 30)] + [(mid, 0.0) for mid in (45000, 45001, 32, 30)])
    return out


def test_log_record_writes_both_directions(recorded):
    recs = list(read_tlog(recorded))
    sent = [r for r in recs if r.sent]
    got = [r for r in recs if not r.sent]
    assert got and all(r.msg.get_srcSystem() == 4 for r in got)
    assert sent and all((r.msg.get_srcSystem(), r.msg.get_srcComponent()) == (255, 190) for r in sent)
    assert {r.msg.get_type() for r in sent} >= {"HEARTBEAT", "COMMAND_LONG"}
    assert {r.msg.get_type() for r in got} >= {"HEARTBEAT", "END_EFFECTOR_STATE", "ARM_JOINT_STATE", "COMMAND_ACK"}
    times = [r.time_us for r in recs]
    assert times == sorted(times) and abs(times[-1] * 1e-6 - time.time()) < 60


def test_mavlogdump_reads_the_recorded_log(recorded):
    p = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--format", "csv", "--types",
                        "HEARTBEAT", str(recorded)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    rows = list(csv.DictReader(io.StringIO(p.stdout)))
    assert rows and set(rows[0]) >= {"timestamp", "HEARTBEAT.type", "HEARTBEAT.autopilot", "HEARTBEAT.custom_mode"}
    types = {r["HEARTBEAT.type"] for r in rows}
    assert types == {"2", "6"}  # the vehicle's (quadrotor) and ours (GCS)
    assert all(abs(float(r["timestamp"]) - time.time()) < 60 for r in rows)


def test_dialect_messages_decode_with_mavutil(recorded):
    # In a subprocess: set_dialect changes pymavlink's module-wide dialect.
    code = textwrap.dedent(f"""
        import mavlink_dialect
        mavlink_dialect.register_with_mavutil()
        from pymavlink import mavutil
        m = mavutil.mavlink_connection({str(recorded)!r}, dialect="aerial_manipulation")
        ee = joints = sent = 0
        while True:
            msg = m.recv_match()
            if msg is None:
                break
            t = msg.get_type()
            ee += t == "END_EFFECTOR_STATE"
            joints += t == "ARM_JOINT_STATE" and msg.joint_count == 2
            sent += msg._link == 3 and msg.get_srcSystem() == 255
            if t == "END_EFFECTOR_STATE":
                last = msg
        print(ee, joints, sent, last.status, round(last.position[1], 3))
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert p.returncode == 0, p.stderr
    ee, joints, sent, status, y = p.stdout.split()
    assert int(ee) > 5 and int(joints) > 5 and int(sent) >= 2
    assert (status, y) == ("0", "0.0")
