"""Our autopilot against a small jMAVSim-like simulator: no arm, GPS + baro + mag, 250 Hz.

The simulator here behaves as reference/px4_simulator_protocol.md describes jMAVSim: it listens
on TCP, sends nothing until the autopilot's HEARTBEAT arrives, adopts the autopilot's sysid,
uses component 51, starts its clock at the wall-clock Unix time (ms resolution) and advances it
4 ms per HIL_ACTUATOR_CONTROLS, sends every sensor group in every HIL_SENSOR (fields 0x1BFF),
HIL_GPS at 10 Hz and SYSTEM_TIME now and then, and reads controls[0..7] only. Its physics is
`sitl.plant.Plant` with the arm servos holding the arm rigid (the autopilot gets no joint
readings and no motion capture: it must fly the quadrotor alone on GPS, baro and mag).

Checked: the `amv-autopilot` process (connect with retries, one HEARTBEAT first, one reply per
id-0 HIL_SENSOR with its time_usec, flags 1, mode bit 128 = armed, 16 controls, unused 0; it
holds position when started armed), and the sans-IO `SimLink` + `FlightCore` (sensor groups used
only when complete, id != 0 does not move the clock, position hold for 5 s of sim time).
"""

from __future__ import annotations

import math
import random
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from autopilot.core import FlightCore
from autopilot.mavlink.sim_link import SimLink
from autopilot.params import ParamStore
from autopilot.topics import PositionTarget
from mavlink_dialect import Codec, mavlink
from sitl.plant import Plant
from sitl.sensors import SensorConfig, SensorRates

pytestmark = pytest.mark.timeout(90)

REPO = Path(__file__).resolve().parents[2]
STEP_US = 4000  # jMAVSim: 250 Hz
HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR
HIL_ACTUATOR_CONTROLS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
ALL_FIELDS = 0x1BFF  # accel, gyro, mag, baro (bits 9, 11, 12): what jMAVSim sets every step
ARM_JOINT_STATE = 45000


class JMavSimLike:
    """Sans-IO simulator: `step_bytes()` is one sensor step; `receive()` takes the autopilot's bytes."""

    def __init__(self, preset: str = "paper", seed: int = 3):
        rates = SensorRates(imu_hz=250, mag_hz=50, baro_hz=50, gps_hz=10, mocap_hz=50, joints_hz=250)
        self.plant = Plant(preset, seed=seed, sensors=SensorConfig(rates=rates, mocap_enabled=False))
        assert self.plant.step_us == STEP_US
        self.rigid_arm_tau = tuple(self.plant.data.ctrl[4:6].tolist())  # the servos hold the arm (no arm channels)
        self.codec = Codec(1, 51)
        self.rx = Codec(255, 0)
        self.t0_us = int(time.time() * 1000) * 1000  # jMAVSim: wall-clock Unix time, ms resolution
        self.from_autopilot: list = []
        self.heartbeat = None
        self.updates = 0
        self.last_mag = (0.2137, 0.0112, 0.4295)
        self.last_baro = None
        self.sent_sensor_times: list[int] = []
        self.rotor_cmd = (0.0, 0.0, 0.0, 0.0)
        self.positions: list[tuple[float, float, float]] = []

    @property
    def time_usec(self) -> int:
        return self.t0_us + self.plant.time_us

    def receive(self, data: bytes) -> list:
        """Actuator replies in `data` (heartbeats are noted; the first one starts the simulation)."""
        replies = []
        for m in self.rx.parse(data):
            self.from_autopilot.append(m)
            mid = m.get_msgId()
            if mid == HEARTBEAT:
                if self.heartbeat is None:
                    self.codec.mav.srcSystem = m.get_srcSystem()  # adopt the autopilot's sysid
                self.heartbeat = m
                if not m.base_mode & 128:
                    self.rotor_cmd = (0.0, 0.0, 0.0, 0.0)
            elif mid == HIL_ACTUATOR_CONTROLS:
                replies.append(m)
        return replies

    def step_bytes(self, fields: int = ALL_FIELDS, sensor_id: int = 0) -> bytes:
        s = self.plant.sample()
        self.positions.append(s.truth.pos_ned_m)
        pack = self.codec.pack
        out = []
        t = self.time_usec
        if s.gps is not None:
            g = s.gps
            vn, ve, vd = g.vel_ned_m_s
            out.append(pack(mavlink.MAVLink_hil_gps_message(
                time_usec=t, fix_type=3, lat=int(round(g.lat_deg * 1e7)), lon=int(round(g.lon_deg * 1e7)),
                alt=int(round(g.alt_msl_m * 1000)), eph=int(round(g.eph_m * 100)), epv=int(round(g.epv_m * 100)),
                vel=int(round(math.hypot(vn, ve) * 100)), vn=int(round(vn * 100)), ve=int(round(ve * 100)),
                vd=int(round(vd * 100)), cog=65535, satellites_visible=10, id=0, yaw=0)))
        if s.mag is not None:
            self.last_mag = s.mag.mag_frd_gauss
        if s.baro is not None:
            self.last_baro = s.baro
        b = self.last_baro
        a, w = s.imu
        m = self.last_mag
        out.append(pack(mavlink.MAVLink_hil_sensor_message(
            time_usec=t, xacc=a[0], yacc=a[1], zacc=a[2], xgyro=w[0], ygyro=w[1], zgyro=w[2],
            xmag=m[0], ymag=m[1], zmag=m[2], abs_pressure=b.pressure_hpa, diff_pressure=0.0,
            pressure_alt=b.pressure_alt_m, temperature=b.temperature_degc, fields_updated=fields, id=sensor_id)))
        self.updates += 1
        if self.updates % 1000 == 0:
            out.append(pack(mavlink.MAVLink_system_time_message(time_unix_usec=t, time_boot_ms=self.plant.time_us // 1000)))
        if sensor_id == 0:
            self.sent_sensor_times.append(t)
        return b"".join(out)

    def apply_and_advance(self, reply) -> None:
        armed = bool(reply.mode & 128)
        self.rotor_cmd = tuple(reply.controls[:4]) if armed else (0.0, 0.0, 0.0, 0.0)
        self.plant.apply(self.rotor_cmd, self.rigid_arm_tau)
        self.plant.advance()


def check_reply(reply, sensor_time: int, armed: bool) -> None:
    assert reply.time_usec == sensor_time
    assert reply.flags == 1
    assert bool(reply.mode & 128) == armed and reply.mode & 1
    assert len(reply.controls) == 16
    assert all(c == 0.0 for c in reply.controls[4:]), "no arm on this plant: channels 4..15 stay 0"
    if not armed:
        assert all(c == 0.0 for c in reply.controls), "disarmed: all outputs zero"
    else:
        assert all(0.0 <= c <= 1.0 for c in reply.controls[:4])


# -- the amv-autopilot process against the TCP simulator ------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _bindable(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
            return True
        except OSError:
            return False


def free_instance() -> int:
    """An instance 3..9 whose PX4-style ports (sim TCP 4560+I, ground UDP 14580+I, 18570+I) are free,
    so the autopilot process does not collide with another vehicle on this machine."""
    inst = list(range(3, 10))
    random.shuffle(inst)
    for i in inst:
        if _bindable(socket.SOCK_STREAM, 4560 + i) and all(
                _bindable(socket.SOCK_DGRAM, p) for p in (14580 + i, 18570 + i)):
            return i
    pytest.skip("no free vehicle instance among 3..9")


def wait_for_text(path: Path, text: str, proc: subprocess.Popen, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return True
        if proc.poll() is not None:
            return path.exists() and text in path.read_text(errors="replace")
        time.sleep(0.02)
    return False


def recv_until(conn: socket.socket, sim: JMavSimLike, cond, timeout_s: float = 10.0) -> list:
    deadline = time.monotonic() + timeout_s
    got = []
    while not cond(got):
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("the autopilot did not answer")
        r, _, _ = select.select([conn], [], [], left)
        if r:
            try:
                data = conn.recv(65536)
            except ConnectionResetError:  # closed with our next sample unread (the end of --duration)
                data = b""
            if not data:
                return got
            got += sim.receive(data)
    return got


@pytest.fixture
def autopilot_process(tmp_path):
    procs = []

    def start(port: int, instance: int, *extra: str) -> tuple[subprocess.Popen, Path]:
        out = tmp_path / f"autopilot{len(procs)}.out"
        f = open(out, "w")
        p = subprocess.Popen([sys.executable, "-m", "autopilot.main", "--sim", f"tcp:127.0.0.1:{port}",
                              "--instance", str(instance), "--aid", "gps", "--state", "estimated", *extra],
                             stdout=f, stderr=subprocess.STDOUT, cwd=REPO)
        f.close()
        procs.append(p)
        return p, out

    yield start
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.parametrize("armed", [False, True], ids=["disarmed", "armed-from-scenario"])
def test_autopilot_process_connects_and_answers_like_px4(autopilot_process, tmp_path, armed):
    port = free_port()
    extra = ["--duration", "5" if armed else "2"]
    if armed:
        sc = tmp_path / "hold.toml"
        sc.write_text('name = "hold"\n[vehicle]\npreset = "paper"\n[autopilot]\ngains = "paper"\n'
                      'state = "estimated"\n')
        extra += ["--scenario", str(sc)]
    instance = free_instance()
    proc, out = autopilot_process(port, instance, *extra)
    # The simulator is not listening yet: the autopilot must wait and retry, as PX4 does.
    assert wait_for_text(out, "waiting for the simulator", proc), out.read_text()
    time.sleep(0.5)
    assert proc.poll() is None
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", port))
    srv.listen(1)
    srv.settimeout(10)
    sim = JMavSimLike("paper")
    try:
        conn, _ = srv.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        # jMAVSim sends nothing before the autopilot's HEARTBEAT.
        recv_until(conn, sim, lambda _: sim.heartbeat is not None)
        first = sim.from_autopilot[0]
        assert first.get_msgId() == HEARTBEAT, f"first message {first.get_type()}, not HEARTBEAT"
        assert first.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert bool(first.base_mode & 128) == armed
        assert sim.codec.mav.srcSystem == first.get_srcSystem() == instance + 1  # MAV_SYS_ID = I + 1
        steps = 0
        while True:
            data = sim.step_bytes()
            if steps % 50 == 7:  # a second IMU instance, same time (Gazebo sends one per id): never answered
                data = sim.step_bytes(sensor_id=1) + data
            try:
                conn.sendall(data)
            except (BrokenPipeError, ConnectionResetError):
                break  # the autopilot ended the run (--duration) and closed the connection
            t = sim.sent_sensor_times[-1]
            replies = recv_until(conn, sim, lambda got: len(got) >= 1)
            if not replies:
                break  # the autopilot ended the run (--duration) and closed the connection
            assert len(replies) == 1, "exactly one HIL_ACTUATOR_CONTROLS per id-0 HIL_SENSOR"
            check_reply(replies[0], t, armed)
            sim.apply_and_advance(replies[0])
            steps += 1
            assert steps < 3000, "the autopilot did not stop after --duration"
        conn.close()
    finally:
        srv.close()
    rc = proc.wait(10)
    text = out.read_text()
    assert rc == 0, text
    assert "simulator connected" in text and "flight done" in text
    hb = [m for m in sim.from_autopilot if m.get_msgId() == HEARTBEAT]
    assert len(hb) == 1, "PX4 sends exactly one HEARTBEAT on the simulator link"
    acts = [m for m in sim.from_autopilot if m.get_msgId() == HIL_ACTUATOR_CONTROLS]
    duration_steps = (5 if armed else 2) * 250
    assert duration_steps <= len(acts) <= duration_steps + 2
    assert not [m for m in sim.from_autopilot if m.get_msgId() not in (HEARTBEAT, HIL_ACTUATOR_CONTROLS)]
    assert sim.rx.bad_frames == 0
    if armed:
        worst = max(math.dist(p, sim.positions[0]) for p in sim.positions)
        print(f"amv-autopilot on GPS/baro/mag against the jMAVSim-like plant: worst deviation {worst:.3f} m in 5 s")
        assert worst < 0.5


# -- the sans-IO link and core --------------------------------------------------------------------


class SpyCore(FlightCore):
    """The flight core, recording which sensor groups reached it."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.calls: list[tuple[str, int]] = []

    def on_imu(self, time_us, accel, gyro):
        self.calls.append(("imu", time_us))
        super().on_imu(time_us, accel, gyro)

    def on_mag(self, time_us, mag):
        self.calls.append(("mag", time_us))
        super().on_mag(time_us, mag)

    def on_baro(self, time_us, p, *temperature):
        self.calls.append(("baro", time_us))
        super().on_baro(time_us, p, *temperature)

    def on_joints(self, time_us, q, qd):
        self.calls.append(("joints", time_us))
        super().on_joints(time_us, q, qd)


def _link(gains: str = "paper") -> tuple[SpyCore, SimLink, Codec]:
    core = SpyCore(ParamStore(gains, {"EST_AID": 1}), "estimated")
    return core, SimLink(core, system_id=1, component_id=1), Codec(255, 0)


@pytest.mark.parametrize("fields, groups", [
    (0x3F | 0x200, {"imu"}),  # baro bit 9 alone: PX4 never sees a baro
    (0x3F | 0x200 | 0x800, {"imu"}),  # still no temperature bit
    (0x3F | 0x1A00, {"imu", "baro"}),
    (0x3F | 0x0C0, {"imu"}),  # two of three mag axes
    (0x3F | 0x1C0, {"imu", "mag"}),
    (0x3B, set()),  # accel z bit missing: no IMU sample at all
    (0x07, set()),  # accel without gyro
    (0x1BFF, {"imu", "mag", "baro"}),
    (0x80000000, set()),  # RESET alone (jMAVSim after a reset)
])
def test_sensor_groups_are_used_only_when_all_their_bits_are_set(fields, groups):
    core, link, rx = _link()
    sim = JMavSimLike()
    out = rx.parse(link.receive(sim.step_bytes(fields=fields)))
    assert {name for name, _ in core.calls} == groups
    replies = [m for m in out if m.get_msgId() == HIL_ACTUATOR_CONTROLS]
    assert len(replies) == 1 and replies[0].time_usec == sim.sent_sensor_times[-1], "answered even so"
    if "baro" not in groups:
        assert core.estimator._baro_alt_m is None


def test_hil_sensor_with_id_other_than_0_does_not_drive_the_clock():
    core, link, rx = _link()
    sim = JMavSimLike()
    out = rx.parse(link.receive(sim.step_bytes()))
    t0 = sim.sent_sensor_times[-1]
    assert [m.time_usec for m in out if m.get_msgId() == HIL_ACTUATOR_CONTROLS] == [t0]
    sim.apply_and_advance(out[-1])
    sim.plant.advance()  # the second IMU's sample lies 10 steps ahead
    for _ in range(9):
        sim.plant.advance()
    ahead = sim.step_bytes(sensor_id=1)
    assert rx.parse(link.receive(ahead)) == [], "no reply to a non-primary IMU sample"
    assert link.time_us == t0 and link.stats.nonprimary_imu == 1
    runs = core.scheduler.loops[0].runs
    # The next id-0 sample is earlier than the id-1 one: still a normal step (not out of order).
    t1 = t0 + STEP_US
    msg = mavlink.MAVLink_hil_sensor_message(t1, 0, 0, -9.8, 0, 0, 0, 0.21, 0.01, 0.43, 955.0, 0, 490, 12,
                                             ALL_FIELDS, 0)
    out = rx.parse(link.receive(sim.codec.pack(msg)))
    assert [m.time_usec for m in out] == [t1]
    assert link.time_us == t1 and link.stats.out_of_order == 0
    assert core.scheduler.loops[0].runs == runs + 1


def test_other_simulator_messages_are_ignored():
    core, link, rx = _link()
    sim = JMavSimLike()
    c = sim.codec
    junk = [mavlink.MAVLink_system_time_message(1_700_000_000_000_000, 5),
            mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
            mavlink.MAVLink_statustext_message(6, b"jMAVSim"),
            mavlink.MAVLink_hil_state_quaternion_message(1, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)]
    assert rx.parse(link.receive(b"".join(c.pack(m) for m in junk))) == []
    assert link.time_us is None and core.calls == []


def test_mode_bit_follows_the_armed_state():
    core, link, rx = _link()
    sim = JMavSimLike()

    def one():
        r = [m for m in rx.parse(link.receive(sim.step_bytes())) if m.get_msgId() == HIL_ACTUATOR_CONTROLS]
        assert len(r) == 1
        sim.apply_and_advance(r[0])
        return r[0]

    check_reply(one(), sim.sent_sensor_times[-1], armed=False)
    core.arm()
    core.set_position_target(PositionTarget((0.0, 0.0, 0.0), 0.0))
    for _ in range(5):
        r = one()
        check_reply(r, sim.sent_sensor_times[-1], armed=True)
    assert r.mode == 129 and sum(r.controls[:4]) > 0.5
    core.disarm()
    r = one()
    check_reply(r, sim.sent_sensor_times[-1], armed=False)
    assert r.mode == 1


@pytest.mark.parametrize("preset, gains", [("paper", "paper"), ("realistic", "tuned")])
def test_quadrotor_alone_holds_position_on_gps_baro_mag_for_5s(preset, gains):
    core, link, rx = _link(gains)
    sim = JMavSimLike(preset)
    assert link.connected()  # the HEARTBEAT (nothing is requested with an estimated state)
    core.arm()
    core.set_position_target(PositionTarget((0.0, 0.0, 0.0), 0.0))  # where it starts: the GPS origin
    n = 5 * 250
    for _ in range(n):
        replies = [m for m in rx.parse(link.receive(sim.step_bytes())) if m.get_msgId() == HIL_ACTUATOR_CONTROLS]
        assert len(replies) == 1
        check_reply(replies[0], sim.sent_sensor_times[-1], armed=True)
        sim.apply_and_advance(replies[0])
    start = sim.positions[0]
    worst = max(math.dist(p, start) for p in sim.positions)
    print(f"{preset}/{gains} on GPS/baro/mag, no joints: worst deviation {worst:.3f} m over 5 s")
    assert worst < 0.5
    assert core.bus.joints is None and not [c for c in core.calls if c[0] == "joints"]
    assert link.stats.joints == 0 and link.stats.mocap == 0 and link.stats.gps >= 49
    assert link.stats.sensor_samples == link.stats.actuator_replies == n
    st = core.bus.state
    assert math.dist(st.pos_ned_m, (0.0, 0.0, 0.0)) < 0.5  # the estimate agrees it held


def test_with_the_default_aid_the_autopilot_publishes_attitude_and_says_why_it_cannot_arm():
    """PX4's jMAVSim as the plant and the default aid (motion capture, which jMAVSim never sends):
    the vehicle behind the sim link and ground links (sans-IO, as amv-autopilot wires them)
    publishes the IMU + magnetometer attitude, names the missing aid and refuses to arm for it."""
    from autopilot.kinematics import quat_to_euler_zyx
    from autopilot.vehicle import Vehicle

    vehicle = Vehicle(ParamStore("tuned"), "estimated", system_id=1)
    link = SimLink(vehicle.core, system_id=1, component_id=1, before_step=vehicle.before_step,
                   on_gps=vehicle.on_gps, failures=vehicle.failures)
    gcs = vehicle.ground.add_link("api", "onboard")
    rx = Codec(245, 190)
    sim = JMavSimLike("realistic")
    sim.plant.reset("ground")
    got = []
    for k in range(500):  # 2 s at 250 Hz
        replies = [m for m in rx.parse(link.receive(sim.step_bytes())) if m.get_msgId() == HIL_ACTUATOR_CONTROLS]
        sim.apply_and_advance(replies[0])
        if k % 3 == 0:
            got += rx.parse(vehicle.ground.poll(link.time_us).get(gcs, b""), final=True)
    att = [m for m in got if m.get_type() == "ATTITUDE"]
    assert len(att) > 100, "attitude is published without position aiding"
    yaw, pitch, roll = quat_to_euler_zyx(sim.plant.truth().q_wxyz)
    a = att[-1]
    assert abs(a.roll - roll) < math.radians(1) and abs(a.pitch - pitch) < math.radians(1)
    assert abs(math.remainder(a.yaw - yaw, 2 * math.pi)) < math.radians(3)
    assert not [m for m in got if m.get_type() == "LOCAL_POSITION_NED"]
    why = "no motion capture (ODOMETRY) received: use --aid gps or send ODOMETRY"
    texts = "".join(m.text for m in got if m.get_type() == "STATUSTEXT")
    assert f"Preflight Fail: {why}" in texts
    cmd = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    vehicle.ground.receive(gcs, rx.pack(cmd), link.time_us)
    out = rx.parse(vehicle.ground.poll(link.time_us).get(gcs, b""), final=True)
    ack = [m for m in out if m.get_type() == "COMMAND_ACK"][0]
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert f"Arming denied: {why}" in "".join(m.text for m in out if m.get_type() == "STATUSTEXT")
    assert link.simulator() == "SITL_JMAVSIM"  # the ULog's ver_hw
