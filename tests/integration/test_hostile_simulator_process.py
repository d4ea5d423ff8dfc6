"""The real autopilot process (`python -m autopilot.main`) against a hostile simulator: a small fake
simulator in this test listens on the simulator port (TCP 4560 + I, as PX4's), takes the
autopilot's connection and sends it the plant's own HIL frames with every accelerometer x sample
NaN; a pymavlink ground station on the API link (UDP 14540 + I) sends ARM. The process must stay
up, answer COMMAND_ACK TEMPORARILY_REJECTED and say why ("Preflight Fail: ... accel not finite")."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from mavlink_dialect import Codec, mavlink as M, register_with_mavutil  # noqa: E402
from mavlink_dialect.statustext import StatustextJoiner  # noqa: E402

from test_lockstep_across_processes import free_instance, stop  # noqa: E402

pytestmark = pytest.mark.timeout(120)
REPO = Path(__file__).resolve().parents[2]


class HostileSimulator(threading.Thread):
    """The plant's own HIL frames (HIL_SENSOR / HIL_GPS / ODOMETRY) from the real MuJoCo model, every
    HIL_SENSOR's x acceleration NaN from `bad_from_s` of sensor time on.

    `lockstep=False` (on the ground): paced at about real time, the autopilot's replies read and
    dropped (no physics needed). `lockstep=True` (in flight): each sample waits for its reply and the
    autopilot's commands are applied before the plant steps, as the real plant does."""

    def __init__(self, port: int, keyframe: str = "ground", bad_from_s: float = 0.0, lockstep: bool = False):
        super().__init__(daemon=True)
        from sitl.hil import PlantLink
        from sitl.plant import Plant

        self.plant = Plant("realistic", seed=0)
        self.plant.reset(keyframe)
        self.hil = PlantLink(self.plant.servo_torque_max_nm, self.plant.step_us)
        self.server = socket.create_server(("127.0.0.1", port))
        self.server.settimeout(30.0)
        self.bad_from_us = int(bad_from_s * 1e6)
        self.lockstep = lockstep
        self.stopped = threading.Event()
        self.sent = 0
        self.armed_at_bad = None  # lockstep: the autopilot's armed flag in its reply to the first bad sample
        self.armed_last = None
        self.min_z_m = 0.0  # highest point reached (NED z, negative up)

    def run(self) -> None:
        conn, _ = self.server.accept()
        if self.lockstep:
            conn.settimeout(5.0)
        else:
            conn.setblocking(False)
        parser, codec = Codec(1, 200), Codec(1, 200)
        self.rotor, self.tau = tuple(self.plant.data.ctrl[:4]), tuple(self.plant.data.ctrl[4:6])
        try:
            while not self.stopped.is_set():
                s = self.plant.sample()
                data = self.hil.sample_bytes(s)
                bad = s.time_us >= self.bad_from_us
                if bad:
                    out = b""
                    for m in parser.parse(data, final=True):
                        if m.get_type() == "HIL_SENSOR":
                            m.xacc = math.nan
                        out += codec.pack(m)
                    data = out
                conn.sendall(data)
                self.sent += 1
                if self.lockstep:
                    if not self._await_reply(conn, bad):
                        return
                    self.plant.apply(self.rotor, self.tau)
                else:
                    try:
                        conn.recv(65536)
                    except BlockingIOError:
                        pass
                    time.sleep(0.002)
                self.min_z_m = min(self.min_z_m, s.truth.pos_ned_m[2])
                self.plant.advance()
        except OSError:
            pass
        finally:
            conn.close()
            self.server.close()

    def _await_reply(self, conn, bad: bool) -> bool:
        """Lockstep: read until the reply to the last sample; keeps its commands (False: disconnected)."""
        answered = False
        while not answered:
            chunk = conn.recv(65536)
            if not chunk:
                return False
            for cmd in self.hil.receive(chunk):
                self.rotor, self.tau = cmd.rotor_cmd, cmd.joint_tau_nm
                answered = answered or cmd.time_usec == self.hil.last_sample_time_usec
                self.armed_last = cmd.armed
                if bad and self.armed_at_bad is None:
                    self.armed_at_bad = cmd.armed
            acks = self.hil.take_outbox()
            if acks:
                conn.sendall(acks)
        return True


def test_the_autopilot_process_refuses_to_arm_on_nan_accelerometer_data_and_stays_up(tmp_path):
    instance = free_instance()
    sim = HostileSimulator(4560 + instance)
    sim.start()
    register_with_mavutil()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + instance}", dialect="aerial_manipulation",
                                     source_system=245, source_component=190)
    out = open(tmp_path / "autopilot.out", "w")
    proc = subprocess.Popen([sys.executable, "-m", "autopilot.main", "--instance", str(instance), "--gains", "tuned",
                             "--params-file", str(tmp_path / "params.txt")],
                            cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    joiner, texts, acks = StatustextJoiner(), [], []
    try:
        deadline = time.monotonic() + 60.0
        next_arm = time.monotonic() + 3.0  # the checks get their first seconds of data
        while time.monotonic() < deadline and not (acks and any(t.startswith("Arming denied") for t in texts)):
            m = gcs.recv_match(blocking=True, timeout=0.2)
            if time.monotonic() >= next_arm:
                next_arm = time.monotonic() + 1.0
                gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                gcs.mav.command_long_send(instance + 1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            if m is None or m.get_srcSystem() != instance + 1:
                continue
            if m.get_type() == "STATUSTEXT":
                t = joiner.feed(m)
                if t is not None:
                    texts.append(t)
            elif m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                acks.append(m.result)
        alive = proc.poll() is None
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0)
    finally:
        sim.stopped.set()
        stop(proc)
        gcs.close()
        out.close()
    output = (tmp_path / "autopilot.out").read_text()
    assert sim.sent > 500, output[-2000:]
    assert acks and set(acks) == {M.MAV_RESULT_TEMPORARILY_REJECTED}, (acks, texts[-5:], output[-2000:])
    assert any(t.startswith("Preflight Fail: ") and "accel not finite" in t for t in texts), texts
    assert any(t.startswith("Arming denied: ") and "accel not finite" in t for t in texts), texts
    assert alive and hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert "Traceback" not in output


# -- the same in flight: the process flying in lockstep with a fake simulator ----------------------


def test_nan_accelerometer_data_in_flight_terminates_the_process_s_flight_and_it_stays_up(tmp_path):
    """The README's "the same in flight" row against the real process: armed and hovering from the
    tuned_estimated scenario, then every accelerometer sample NaN: "Attitude invalid: IMU: bad data
    (accel not finite)", the failsafe terminates (the replies' armed flag drops), the process stays up."""
    instance = free_instance()
    sim = HostileSimulator(4560 + instance, keyframe="hover", bad_from_s=4.0, lockstep=True)
    sim.start()
    register_with_mavutil()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + instance}", dialect="aerial_manipulation",
                                     source_system=245, source_component=190)
    out = open(tmp_path / "autopilot.out", "w")
    proc = subprocess.Popen([sys.executable, "-m", "autopilot.main", "--instance", str(instance), "--scenario",
                             str(REPO / "missions" / "scenarios" / "tuned_estimated.toml"), "--speed-factor", "1",
                             "--params-file", str(tmp_path / "params.txt")],
                            cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    joiner, texts = StatustextJoiner(), []
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not any(t.startswith("Failsafe (attitude invalid)") for t in texts):
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == instance + 1:
                t = joiner.feed(m)
                if t is not None:
                    texts.append(t)
        time.sleep(0.5)
        alive = proc.poll() is None
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0)
    finally:
        sim.stopped.set()
        stop(proc)
        gcs.close()
        out.close()
    output = (tmp_path / "autopilot.out").read_text()
    assert sim.armed_at_bad is True, (sim.armed_at_bad, output[-2000:])  # it was flying when the data went bad
    assert sim.min_z_m < -1.0  # in the air (the hover keyframe is about 2 m up)
    assert any(t.startswith("Attitude invalid: IMU: bad data (accel not finite)") for t in texts), texts
    assert "Failsafe (attitude invalid): terminating" in texts, texts
    assert sim.armed_last is False, "the replies still say armed after the termination"
    assert alive and hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert "Traceback" not in output
