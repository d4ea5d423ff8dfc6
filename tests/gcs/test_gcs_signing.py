"""Signing over real sockets: `amv-gcs signing setup|status|remove`, `--key-file` on ordinary commands,
and pymavlink's own signing (mavutil, in a process of its own) as an independent peer both ways, plus
a signed tlog recorded by `amv-gcs log record` verified by pymavlink. The vehicle is the autopilot's
ground links on a socket thread (tests/gcs/gcs_signed_vehicle.py)."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli import main
from gcs.keys import KeyFileError, key_id, load_key
from gcs_fake_vehicle import free_udp_port
from gcs_signed_vehicle import GroundVehicle
from autopilot.mavlink.ground import _chunks, statustext
from mavlink_dialect import REJECT_BAD_SIGNATURE, REJECT_UNSIGNED, Codec, _crc16, mavlink as M

HERE = Path(__file__).resolve().parent
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(50, 82))


def run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    c = capsys.readouterr()
    return rc, c.out, c.err


def peer(*args: str) -> dict:
    p = subprocess.run([sys.executable, str(HERE / "pymavlink_peer.py"), *args], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


def key_file(path: Path, key: bytes) -> Path:
    path.write_text(key.hex() + "\n")
    path.chmod(0o600)
    return path


def test_setup_status_rotate_and_remove_with_amv_gcs(tmp_path, capsys, monkeypatch):
    port = free_udp_port()
    vehicle_key = tmp_path / "vehicle" / "mavlink" / "mavlink-signing-key.bin"
    conn = ["--connect", f"udpin:127.0.0.1:{port}", "--timeout", "3"]
    k1, k2 = tmp_path / "ground" / "k1.key", tmp_path / "ground" / "k2.key"
    with GroundVehicle(port, key_file=vehicle_key) as v:
        # Given a vehicle without a key: status says so
        rc, out, _ = run(capsys, *conn, "signing", "status")
        assert rc == 0 and out == "vehicle 1: signing off (its messages are unsigned)\n"
        # When `signing setup` runs with a --key-file that does not exist yet
        rc, out, err = run(capsys, *conn, "--key-file", str(k1), "signing", "setup")
        # Then the key file is created owner-only, the vehicle took that key and stored it owner-only
        key = load_key(k1)
        assert rc == 0, err
        assert f"created a new signing key in {k1} (mode 0600, key id {key_id(key)})" in err
        assert out == f"vehicle 1: signing on, key id {key_id(key)} ({k1}); unsigned commands are now refused\n"
        assert stat.S_IMODE(os.stat(k1).st_mode) == 0o600 and stat.S_IMODE(os.stat(vehicle_key).st_mode) == 0o600
        assert v.policy.state.secret_key == key == vehicle_key.read_bytes()[:32]
        rc, out, _ = run(capsys, *conn, "--key-file", str(k1), "signing", "status")
        assert rc == 0 and out.splitlines()[:3] == ["vehicle 1: signing on, with this key",
                                                    f"key file: {k1} (key id {key_id(key)})",
                                                    "rejected by the vehicle: 0 frames"]
        # An ordinary command without the key is refused by the vehicle, and the error says why
        rc, _, err = run(capsys, *conn, "params", "get", "POS_X_P")
        assert rc == 1 and "the vehicle signs its messages, so it refuses unsigned commands: give --key-file" in err
        assert v.policy.rejected[REJECT_UNSIGNED] >= 1
        # ... and works with it (AMV_GCS_KEY_FILE works as --key-file)
        monkeypatch.setenv("AMV_GCS_KEY_FILE", str(k1))
        rc, out, _ = run(capsys, *conn, "params", "set", "POS_X_P", "9.5")
        monkeypatch.delenv("AMV_GCS_KEY_FILE")
        assert rc == 0 and out.startswith("POS_X_P = 9.5") and v.vehicle.params["POS_X_P"] == 9.5
        # Rotation: the new key is installed with a change signed with the old one
        rc, out, err = run(capsys, *conn, "--key-file", str(k1), "signing", "setup", "--new-key-file", str(k2))
        new = load_key(k2)
        assert rc == 0, err
        assert v.policy.state.secret_key == new != key
        rc, out, _ = run(capsys, *conn, "--key-file", str(k1), "signing", "status")
        assert rc == 1 and out.startswith("vehicle 1: signing on, with ANOTHER key")
        # Removal with the current key
        rc, out, err = run(capsys, *conn, "--key-file", str(k2), "signing", "remove")
        assert rc == 0, err
        assert out == "vehicle 1: signing off; it accepts unsigned commands from anyone again\n"
        assert not v.policy.active and vehicle_key.read_bytes() == bytes(40)
        # The keys were never printed
        for text in (out, err):
            assert key.hex() not in text and new.hex() not in text


def test_signing_commands_refuse_what_cannot_work(tmp_path, capsys):
    port = free_udp_port()
    conn = ["--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1"]
    rc, _, err = run(capsys, *conn, "signing", "remove")
    assert rc == 2 and err == "amv-gcs: error: signing remove needs --key-file (or AMV_GCS_KEY_FILE)\n"
    loose = key_file(tmp_path / "loose.key", KEY)
    loose.chmod(0o644)
    rc, _, err = run(capsys, *conn, "--key-file", str(loose), "arm")
    assert rc == 2 and f"key file {loose} is readable by other users (mode 0644): chmod 600 {loose}" in err
    bad = tmp_path / "bad.key"
    bad.write_text("not a key\n")
    bad.chmod(0o600)
    with pytest.raises(KeyFileError, match="not a signing key"):
        load_key(bad)
    raw = tmp_path / "px4.bin"  # PX4's key record (key + timestamp) works as a ground key file
    raw.write_bytes(KEY + (123).to_bytes(8, "little"))
    raw.chmod(0o600)
    assert load_key(raw) == KEY
    with GroundVehicle(port) as v:
        v.vehicle.core.arm()
        rc, _, err = run(capsys, *conn, "--key-file", str(key_file(tmp_path / "k.key", KEY)), "signing", "setup")
        assert rc == 1 and "is armed: PX4 refuses signing changes while armed" in err
        assert not v.policy.active


def test_pymavlink_signing_talks_to_the_vehicle_both_ways(tmp_path):
    port = free_udp_port()
    with GroundVehicle(port, key_file=tmp_path / "vehicle.bin") as v:
        # pymavlink provisions the vehicle as MAVProxy's `signing setup` does (an unsigned SETUP_SIGNING),
        # then signs: its PARAM_SET is taken, and the vehicle's heartbeat and PARAM_VALUE pass its check
        r = peer("udp", str(port), "--provision", KEY.hex(), "--set", "POS_X_P", "7.5")
        assert v.policy.active and v.policy.state.secret_key == KEY
        assert r["heartbeat_before"] is False and r["heartbeat_signed"] is True
        assert r["param_value"] == 7.5 and r["param_value_signed"] is True and v.vehicle.params["POS_X_P"] == 7.5
        assert r["goodsig"] >= 2 and r["badsig"] == 0
        # pymavlink with another key: the vehicle refuses it, and it refuses the vehicle
        r = peer("udp", str(port), "--key", OTHER_KEY.hex(), "--set", "POS_X_P", "0.5", "--wait", "1.2")
        assert v.vehicle.params["POS_X_P"] == 7.5 and v.policy.rejected[REJECT_BAD_SIGNATURE] >= 1
        assert r["param_value"] is None and r["goodsig"] == 0 and r["badsig"] >= 1
        # pymavlink unsigned: refused
        r = peer("udp", str(port), "--set", "POS_X_P", "0.5", "--wait", "1.2")
        assert v.vehicle.params["POS_X_P"] == 7.5 and v.policy.rejected[REJECT_UNSIGNED] >= 1
        assert r["param_value"] is None


def test_a_signed_tlog_from_log_record_verifies_with_pymavlink(tmp_path, capsys):
    port = free_udp_port()
    vehicle_key = tmp_path / "vehicle.bin"
    vehicle_key.write_bytes(KEY + (0).to_bytes(8, "little"))
    k = key_file(tmp_path / "gcs.key", KEY)
    tlog = tmp_path / "signed.tlog"
    with GroundVehicle(port, key_file=vehicle_key):
        rc, out, err = run(capsys, "--connect", f"udpin:127.0.0.1:{port}", "--key-file", str(k), "log", "record",
                           str(tlog), "--duration", "2", "--rate", "0")
    assert rc == 0, err
    r = peer("tlog", str(tlog), "--key", KEY.hex())
    # Every frame, received and sent, passes pymavlink's signature check (key, streams, timestamps)
    assert r["messages"] >= 5 and r["goodsig"] == r["messages"] and r["badsig"] == 0 and r["bad_data"] == 0
    assert {"HEARTBEAT", "NAMED_VALUE_INT"} <= set(r["types"])
    # The check is real: another key fails every frame, a tampered frame (CRC fixed) fails its signature
    assert peer("tlog", str(tlog), "--key", OTHER_KEY.hex())["badsig"] == r["messages"]
    data = bytearray(tlog.read_bytes())
    frame = data[8:]  # the first record's frame
    size = 12 + frame[1] + 13
    frame[10] ^= 0x01
    end = size - 13
    frame[end - 2:end] = _crc16(bytes(frame[1:end - 2]),
                                M.mavlink_map[frame[7] | frame[8] << 8 | frame[9] << 16].crc_extra).to_bytes(2, "little")
    data[8:] = frame
    bad = tmp_path / "tampered.tlog"
    bad.write_bytes(bytes(data))
    t = peer("tlog", str(bad), "--key", KEY.hex())
    assert t["badsig"] == 1 and t["goodsig"] == r["messages"] - 1


def test_the_status_view_shows_signing_and_the_vehicles_rejection_count():
    from gcs.state import VehicleState, signing_text

    vehicle = Codec(1, 1)
    st = M.MAVLinkSigning()
    st.secret_key, st.timestamp = KEY, 1000
    vehicle.enable_signing(st, 0)
    rx = Codec(255, 190)
    rst = M.MAVLinkSigning()
    rst.secret_key = KEY
    rx.enable_signing(rst, 1)
    state = VehicleState(1)
    long_text = "Signing: rejected 1500 messages (total 1500 unsigned, 0 bad signature, 0 replayed); last PARAM_SET"
    frames = [vehicle.pack(M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)),
              vehicle.pack(M.MAVLink_named_value_int_message(5, b"SIGN_REJ", 1500))]
    frames += [vehicle.pack(m) for m in _chunks(statustext(M.MAV_SEVERITY_WARNING, long_text), 7)]
    for m in rx.parse(b"".join(frames)):
        state.update(m, 0.0)
    rows = {(sec, f): v for sec, f, v in state.summary(0.0)}
    n = 2 + len(_chunks(statustext(M.MAV_SEVERITY_WARNING, long_text), 7))
    assert rows[("link", "signing")] == f"signed, {n} verified"
    assert rows[("link", "rejected by vehicle")] == "1500 frames (failed its signing check)"
    assert state.statustexts[-1][2] == long_text  # MAVLink 2 chunks joined again
    assert signing_text(state, have_key=True) == "on, with this key"
    assert signing_text(state, have_key=False) == "on (its messages are signed; no --key-file to check them)"


def test_a_command_with_a_key_is_not_sent_to_a_vehicle_that_does_not_sign_with_it(tmp_path, capsys):
    # Its answers could not be checked: the vehicle would carry out an arm that amv-gcs reports as failed
    port = free_udp_port()
    conn = ["--connect", f"udpin:127.0.0.1:{port}", "--timeout", "3"]
    k = key_file(tmp_path / "k.key", KEY)
    with GroundVehicle(port) as v:
        rc, _, err = run(capsys, *conn, "--key-file", str(k), "params", "set", "POS_X_P", "3.0")
        assert rc == 1 and "vehicle 1 does not sign its messages (it has no key)" in err
        assert v.vehicle.params["POS_X_P"] != 3.0 and v.link.received <= 2  # heartbeats only
    vehicle_key = tmp_path / "v.bin"
    vehicle_key.write_bytes(OTHER_KEY + bytes(8))
    with GroundVehicle(port, key_file=vehicle_key) as v:
        rc, _, err = run(capsys, *conn, "--key-file", str(k), "params", "set", "POS_X_P", "3.0")
        assert rc == 1 and "vehicle 1 signs with another key than --key-file's" in err
