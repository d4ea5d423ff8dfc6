"""PX4's services against the real stack (`amv-sitl --lockstep-max`), with independent clients on
the API link (UDP 14540 + I, PX4's onboard stream profile):

- pymavlink: the log protocol by hand (LOG_REQUEST_LIST / LOG_REQUEST_DATA, as MAVProxy's log
  module does it) and pymavlink's own MAVFTP client (list and read of /log);
- MAVSDK 4.x (the C++ library behind the native binding, in its own process:
  services_mavsdk_driver.py): telemetry.set_rate_imu (HIGHRES_IMU at 200 Hz), log_files (entries,
  download), ftp (list, burst download), failure (injected once SYS_FAILURE_EN is 1, UNSUPPORTED
  for a sensor the vehicle lacks); pymavlink checks the refusal while SYS_FAILURE_EN is 0;
- pyulog: every downloaded log is the onboard file byte for byte and reads as a ULog.

One arm / disarm on the ground writes the flight log the clients fetch.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from mavlink_dialect import register_with_mavutil  # noqa: E402
from pymavlink import mavutil  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]
register_with_mavutil()


@pytest.fixture(scope="module")
def stack(instance_picker, tmp_path_factory):
    instance = instance_picker()
    out = tmp_path_factory.mktemp("services")
    env = dict(os.environ, XDG_STATE_HOME=str(out / "state"))
    hold = f"{shlex.quote(sys.executable)} -c 'import time; time.sleep(140)'"
    log = open(out / "sitl.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "sim.launcher", "--instance", str(instance), "--lockstep-max",
                             "--ulog-dir", str(out / "logs"), "--run", hold], cwd=REPO, env=env, stdout=log,
                            stderr=subprocess.STDOUT)
    try:
        yield {"instance": instance, "sysid": instance + 1, "logs": out / "logs", "out": out}
    finally:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def _recv(conn, types, cond=lambda m: True, timeout_s: float = 10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    return None


def _command(conn, sysid: int, command: int, *params: float, tries: int = 3, timeout_s: float = 3.0):
    """COMMAND_LONG as a ground station sends it: retransmitted (confirmation + 1) until acknowledged.

    Under --lockstep-max the API link carries a few thousand messages per wall second; a Python
    client on a loaded machine falls behind and its socket drops datagrams (pymavlink counts the
    sequence gaps), so a single try can lose the ACK although the vehicle answered.
    """
    p = (list(params) + [0.0] * 7)[:7]
    for confirmation in range(tries):
        conn.mav.command_long_send(sysid, 1, command, confirmation, *p)
        ack = _recv(conn, "COMMAND_ACK", lambda m: m.command == command, timeout_s)
        if ack is not None:
            return ack
    return None


def _download_by_log_protocol(conn, sysid: int, log_id: int, size: int, rounds: int = 5) -> bytes:
    """LOG_REQUEST_DATA for the whole log, then for each range still missing, as MAVProxy's log
    module does when datagrams were lost."""
    chunks: dict[int, bytes] = {}
    missing = [(0, size)]
    for _ in range(rounds):
        for ofs, count in missing:
            conn.mav.log_request_data_send(sysid, 1, log_id, ofs, count)
        while True:
            d = _recv(conn, "LOG_DATA", timeout_s=2.0)
            if d is None:
                break
            if d.count:
                chunks[d.ofs] = bytes(d.data[:d.count])
            if sum(len(c) for c in chunks.values()) >= size:
                break
        missing, at = [], 0
        for ofs in sorted(chunks):
            if ofs > at:
                missing.append((at, ofs - at))
            at = max(at, ofs + len(chunks[ofs]))
        if at < size:
            missing.append((at, size - at))
        if not missing:
            break
    assert not missing, f"LOG_DATA still missing {missing[:3]} after {rounds} rounds"
    return b"".join(chunks[o] for o in sorted(chunks))


def test_pymavlink_downloads_the_flight_log_by_log_protocol_and_ftp(stack):
    from pymavlink.mavftp import MAVFTP

    sysid = stack["sysid"]
    conn = mavutil.mavlink_connection(f"udpin:0.0.0.0:{14540 + stack['instance']}", source_system=250,
                                      source_component=190, dialect="aerial_manipulation")
    M = mavutil.mavlink
    try:
        assert conn.wait_heartbeat(timeout=30) is not None
        conn.target_system, conn.target_component = sysid, 1
        # the onboard profile streams HIGHRES_IMU (PX4: 50 Hz)
        assert _recv(conn, "HIGHRES_IMU") is not None
        # failure injection is refused while SYS_FAILURE_EN is 0, with the reason
        ack = _command(conn, sysid, M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        assert _recv(conn, "STATUSTEXT", lambda m: "SYS_FAILURE_EN" in m.text) is not None
        # arm and disarm once on the ground: a flight log is written
        ok = _recv(conn, "SYS_STATUS", lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, 30)
        assert ok is not None, "the vehicle never became armable"
        for arm in (1, 0):
            ack = _command(conn, sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, arm)
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, (arm, ack)
            time.sleep(1.0)
        files = sorted(stack["logs"].glob("*.ulg"))
        assert len(files) == 1
        onboard = files[0].read_bytes()
        # the log protocol, as MAVProxy's `log list` / `log download` use it
        entry = None
        for _ in range(3):  # retried as MAVProxy's `log list` does
            conn.mav.log_request_list_send(sysid, 1, 0, 0xFFFF)
            entry = _recv(conn, "LOG_ENTRY", timeout_s=3.0)
            if entry is not None:
                break
        assert entry is not None, "no LOG_ENTRY"
        assert (entry.id, entry.num_logs, entry.size) == (0, 1, len(onboard))
        got = _download_by_log_protocol(conn, sysid, entry.id, entry.size)
        conn.mav.log_request_end_send(sysid, 1)
        assert got == onboard
        # pymavlink's own MAVLink FTP client
        ftp = MAVFTP(conn, sysid, 1)
        listing = ftp.cmd_list(["/log"])
        assert listing.error_code == 0
        assert [(e.name, e.size_b) for e in ftp.list_result] == [(files[0].name, len(onboard))]
        assert ftp.read(f"/log/{files[0].name}", len(onboard)) == onboard
    finally:
        conn.close()


def test_mavsdk_imu_rate_log_files_ftp_and_failure_injection(stack, tmp_path):
    pyulog = pytest.importorskip("pyulog")
    files = sorted(stack["logs"].glob("*.ulg"))
    assert files, "run after the pymavlink test, which writes the flight log"
    onboard = files[0].read_bytes()
    p = subprocess.run([sys.executable, str(REPO / "tests" / "e2e" / "services_mavsdk_driver.py"),
                        str(14540 + stack["instance"]), str(tmp_path), files[0].name],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads((tmp_path / "mavsdk.json").read_text())
    stamps = res["imu_timestamps_us"]
    gaps = [b - a for a, b in zip(stamps[1:], stamps[2:])]  # the first may predate the request
    assert sum(gaps) / len(gaps) == pytest.approx(5000, rel=0.05)  # 200 Hz of the vehicle's clock
    assert res["log_entries"] == [[0, len(onboard)]]
    assert res["ftp_listing"] == [[files[0].name, len(onboard)]]
    assert res["airspeed"] == "UNSUPPORTED" and res["gps_off_ok"]
    assert (tmp_path / "log_files.ulg").read_bytes() == onboard
    assert (tmp_path / "ftp" / files[0].name).read_bytes() == onboard
    log = pyulog.ULog(str(tmp_path / "log_files.ulg"))
    assert log.msg_info_dict["ver_hw"] == "SITL_MUJOCO_PELICAN_ARM"
    assert "vehicle_status" in {d.name for d in log.data_list}
