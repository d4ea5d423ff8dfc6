"""The plant against a small PX4-like client: the PX4 simulator MAVLink API as PX4 reads it.

A real `PlantServer` runs in a background thread on a free port (instance 3..9); the client in
this file talks to it over TCP the way PX4's simulator_mavlink does (TCP_NODELAY, one HEARTBEAT
with autopilot 12, one SET_MESSAGE_INTERVAL(115, 5000), one HIL_ACTUATOR_CONTROLS per id-0
HIL_SENSOR) and checks what comes back against reference/px4_simulator_protocol.md §§1-3, 6.

Every test runs over both transports: TCP (SITL) and a serial port (HITL, `amv-plant --serial`):
a pseudo-terminal pair whose slave the plant opens by a stable link (as /dev/serial/by-id/...),
and whose master is the flight controller's end. A serial "disconnect" is the device going away
(a flight controller rebooting on USB) and coming back under the same link.
"""

from __future__ import annotations

import math
import os
import random
import select
import socket
import tempfile
import threading
import time
import tty
from pathlib import Path

import numpy as np
import pytest

from mavlink_dialect import Codec, mavlink
from sitl.plant import Plant
from sitl.server import PlantServer, PortBusy, ServerConfig

pytestmark = pytest.mark.timeout(60)

STEP_US = 2000
ORIGIN_US = 1_000_000
HOME_LAT, HOME_LON = 47.397742, 8.545594
G = 9.80665

ACCEL, GYRO, MAG, BARO = 0x7, 0x38, 0x1C0, 0x1A00
HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR
HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS
ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY
HSQ = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
ARM_JOINT_STATE = 45000
SIM_GROUND_TRUTH = 45003


# -- a plant server in a thread -----------------------------------------------------------------


class SerialLine:
    """The flight controller's end of a serial line to the plant: a pty master; the plant opens the
    slave through `link` (re-pointed to a new pty by `replug`, as a USB device re-enumerating)."""

    def __init__(self):
        self.dir = tempfile.mkdtemp(prefix="amv-hitl-")
        self.link = Path(self.dir) / "ttyFC0"
        self.master = None
        self.replug()

    def replug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)  # raw from the start: bytes sent before the plant opens it are not cooked
        if self.link.is_symlink():
            self.link.unlink()
        self.link.symlink_to(os.ttyname(slave))
        self._slave = slave  # kept open until the plant has it (a pty without a slave reads EIO)
        self.master = master

    def unplug(self) -> None:
        os.close(self.master)
        os.close(self._slave)
        self.link.unlink()


class PtyConn:
    """The socket calls the client uses, on a pty master."""

    def __init__(self, line: SerialLine):
        self.fd = line.master
        self.line = line

    def fileno(self) -> int:
        return self.fd

    def sendall(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.fd, view):]
            except BlockingIOError:
                select.select([], [self.fd], [], 0.05)

    def recv(self, n: int) -> bytes:
        try:
            return os.read(self.fd, n)
        except OSError:
            return b""

    def close(self) -> None:
        self.line.unplug()


class ServerThread:
    def __init__(self, preset: str = "paper", seed: int = 0, transport: str = "tcp", **cfg):
        self.plant = Plant(preset, seed=seed)
        self.logs: list[str] = []
        self.error: BaseException | None = None
        self.transport = transport
        self.line = SerialLine() if transport == "serial" else None
        if self.line is not None:
            server = PlantServer(self.plant, ServerConfig(host="127.0.0.1", speed_factor=0, serial_device=str(
                self.line.link), serial_baud=921600, **cfg), log=self.logs.append)
            server.bind()
        else:
            instances = list(range(3, 10))
            random.shuffle(instances)
            for inst in instances:
                server = PlantServer(self.plant, ServerConfig(instance=inst, host="127.0.0.1", speed_factor=0, **cfg),
                                     log=self.logs.append)
                try:
                    server.bind()
                except PortBusy:
                    continue
                break
            else:
                pytest.skip("no free simulator port among instances 3..9")
        self.server = server
        self.port = server.cfg.port
        assert self.plant.step_us == STEP_US
        # The plant's own hover trim (what it holds while freewheeling), as normalized HIL controls.
        lim = self.plant.servo_torque_max_nm
        self.trim = [*server.held_rotor, server.held_tau[0] / lim, server.held_tau[1] / lim] + [0.0] * 10
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.server.serve()
        except BaseException as e:  # noqa: BLE001 - reported by the test
            self.error = e

    def wait(self, cond, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if cond():
                return True
            time.sleep(0.005)
        return cond()

    def close(self) -> None:
        alive = self.thread.is_alive()
        self.server.stop()
        self.thread.join(5)
        assert self.error is None, f"the plant server crashed: {self.error!r}"
        assert alive, "the plant server thread died during the test"
        assert not self.thread.is_alive(), "the plant server did not stop"


@pytest.fixture(params=["tcp", "serial"])
def make_server(request):
    made: list[ServerThread] = []

    def make(**kw) -> ServerThread:
        s = ServerThread(transport=request.param, **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def connect(srv: "ServerThread", sysid: int = 1) -> "Px4Client":
    """A PX4-like client on the server's transport (TCP, or the serial line: plugged in again if
    a previous client unplugged it)."""
    if srv.line is None:
        return Px4Client(srv.port, sysid)
    if not srv.line.link.is_symlink():
        srv.line.replug()
    return Px4Client(None, sysid, conn=PtyConn(srv.line))


# -- the PX4-like client -------------------------------------------------------------------------


class Px4Client:
    """What PX4's SimulatorMavlink does on the wire, plus a log of everything received."""

    def __init__(self, port: int | None, sysid: int = 1, conn=None):
        if conn is None:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.settimeout(5.0)
            s.connect(("127.0.0.1", port))
            conn = s
        self.sock = conn
        self.tx = Codec(sysid, 1)
        self.rx = Codec(255, 0)
        self.received: list = []  # every message, in arrival order
        self._pending: list = []  # not yet handed out by next_step()
        self.recv_walltimes: list[tuple[float, object]] = []

    def close(self) -> None:
        self.sock.close()

    def send(self, msg) -> None:
        self.sock.sendall(self.tx.pack(msg))

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def hello(self, request_hil_state: bool = True) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(type=0, autopilot=mavlink.MAV_AUTOPILOT_PX4, base_mode=0,
                                                    custom_mode=0, system_status=0, mavlink_version=3))
        if request_hil_state:
            self.request_interval(HSQ, 5000)

    def request_interval(self, msg_id: int, interval_us: float) -> None:
        self.send(mavlink.MAVLink_command_long_message(
            target_system=0, target_component=0, command=mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, confirmation=0,
            param1=msg_id, param2=interval_us, param3=0, param4=0, param5=0, param6=0, param7=0))

    def actuators(self, time_usec: int, controls, mode: int = 129, flags: int = 1):
        return mavlink.MAVLink_hil_actuator_controls_message(time_usec=time_usec, controls=list(controls),
                                                             mode=mode, flags=flags)

    def reply(self, sensor, controls, mode: int = 129, flags: int = 1) -> None:
        self.send(self.actuators(sensor.time_usec, controls, mode, flags))

    def poll(self, timeout_s: float) -> list:
        """Messages that arrive within timeout_s (returns as soon as some bytes came)."""
        r, _, _ = select.select([self.sock], [], [], timeout_s)
        if not r:
            return []
        data = self.sock.recv(65536)
        if not data:
            raise ConnectionError("the plant closed the connection")
        msgs = self.rx.parse(data)
        now = time.perf_counter()
        self.received += msgs
        self._pending += msgs
        self.recv_walltimes += [(now, m) for m in msgs]
        return msgs

    def next_step(self, timeout_s: float = 5.0) -> list:
        """The messages of the next step: everything up to and including its HIL_SENSOR."""
        deadline = time.monotonic() + timeout_s
        while True:
            for i, m in enumerate(self._pending):
                if m.get_msgId() == HIL_SENSOR:
                    step, self._pending = self._pending[: i + 1], self._pending[i + 1:]
                    return step
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no HIL_SENSOR from the plant")
            self.poll(left)

    def drain(self, quiet_s: float = 0.0) -> None:
        """Read what is buffered; keep the steps pending."""
        while self.poll(quiet_s):
            pass

    def latest_pending_sensor(self):
        """Drop every complete pending step except the last; return its HIL_SENSOR (or None)."""
        idx = [i for i, m in enumerate(self._pending) if m.get_msgId() == HIL_SENSOR]
        if not idx:
            return None
        last = idx[-1]
        sensor = self._pending[last]
        self._pending = self._pending[last + 1:]
        return sensor

    def lockstep(self, n_steps: int, controls, mode: int = 129, flags: int = 1) -> list[list]:
        """Answer n_steps HIL_SENSORs, each right after it arrives; `controls` may be a function of the
        step index. Returns the steps (lists of messages ending with their HIL_SENSOR)."""
        steps = []
        for k in range(n_steps):
            step = self.next_step()
            c = controls(k) if callable(controls) else controls
            self.reply(step[-1], c, mode, flags)
            steps.append(step)
        return steps

    def pending_steps(self) -> list[list]:
        """Every complete step already received (the rest stays pending)."""
        steps = []
        while any(m.get_msgId() == HIL_SENSOR for m in self._pending):
            steps.append(self.next_step())
        return steps

    def start_lockstep(self, controls) -> list[list]:
        """End the freewheel: answer the newest sample the plant sent (PX4's first reply).
        Returns the steps received up to it."""
        steps = [self.next_step()]
        self.drain()
        steps += self.pending_steps()
        self.reply(steps[-1][-1], controls)
        return steps


def of(steps, msg_id: int) -> list:
    return [m for step in steps for m in step if m.get_msgId() == msg_id]


def sensors(steps) -> list:
    return [step[-1] for step in steps]


def roll_pitch_yaw(q) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def isa_hpa(alt_m: float) -> float:
    """International Standard Atmosphere, hPa (the doc's formula, independent of sitl.sensors)."""
    return 1013.25 * (288.15 / (288.15 - 0.0065 * alt_m)) ** -5.256


# -- the stream at hover -------------------------------------------------------------------------


@pytest.fixture
def hover_stream(make_server):
    """2.2 s of sim time at the hover keyframe: freewheel, then lockstep with the plant's trim."""
    srv = make_server()
    c = connect(srv)
    try:
        c.hello()
        freewheel = [c.next_step() for _ in range(20)]
        freewheel += c.start_lockstep(srv.trim)
        steps = freewheel + c.lockstep(1100, srv.trim)
        yield srv, c, steps
    finally:
        c.close()


def test_hil_sensor_clock_is_id0_positive_and_steps_by_2ms(hover_stream):
    srv, c, steps = hover_stream
    hs = of(steps, HIL_SENSOR)
    assert len(hs) == len(steps) and len(hs) >= 1100
    assert all(m.id == 0 for m in hs)
    t = np.array([m.time_usec for m in hs], dtype=np.int64)
    assert t[0] > 0 and t[0] >= ORIGIN_US  # PX4 treats time 0 as "never"
    assert set(np.diff(t).tolist()) == {STEP_US}


def test_hil_sensor_fields_updated_sets_whole_groups_only(hover_stream):
    _, _, steps = hover_stream
    fields = [m.fields_updated for m in of(steps, HIL_SENSOR)]
    for f in fields:
        assert f & ACCEL == ACCEL and f & GYRO == GYRO
        assert f & MAG in (0, MAG), f"partial mag group {f:#x}"
        assert f & BARO in (0, BARO), f"partial baro group {f:#x} (PX4 needs bits 9, 11 and 12 together)"
        assert f & ~(ACCEL | GYRO | MAG | BARO) == 0, f"unexpected bits {f:#x} (no diff pressure is simulated)"
    n = len(fields)
    sim_s = n * STEP_US * 1e-6
    mag_hz = sum(1 for f in fields if f & MAG) / sim_s
    baro_hz = sum(1 for f in fields if f & BARO) / sim_s
    assert mag_hz == pytest.approx(100, rel=0.05)
    assert baro_hz == pytest.approx(50, rel=0.05)


def test_hil_sensor_units_and_ranges_at_hover(hover_stream):
    _, _, steps = hover_stream
    hs = of(steps, HIL_SENSOR)
    acc = np.array([(m.xacc, m.yacc, m.zacc) for m in hs])
    gyr = np.array([(m.xgyro, m.ygyro, m.zgyro) for m in hs])
    # FRD specific force, level and at rest: (0, 0, -g); noise 0.02 and bias 0.02 m/s^2 (1 sigma).
    assert np.allclose(acc.mean(axis=0), (0.0, 0.0, -G), atol=0.1)
    assert np.all(np.abs(acc - (0.0, 0.0, -G)) < 0.3)
    assert np.all(np.abs(gyr.mean(axis=0)) < 0.015)
    assert np.all(np.abs(acc) <= 16 * G)
    assert np.all(np.abs(gyr) <= math.radians(2000))
    mags = np.array([(m.xmag, m.ymag, m.zmag) for m in hs if m.fields_updated & MAG == MAG])
    strength = np.linalg.norm(mags, axis=1)
    assert np.all((strength > 0.2) & (strength < 0.6)), "magnetometer must be in gauss"
    assert np.all(mags[:, 2] > 0), "NED field points down in the northern hemisphere (FRD body, level)"
    assert np.all(mags[:, 0] > 0), "north component positive, nose north"
    baro = [m for m in hs if m.fields_updated & BARO == BARO]
    p = np.array([m.abs_pressure for m in baro])
    assert np.allclose(p, isa_hpa(490.0), atol=0.5), "abs_pressure in hPa at 490 m AMSL (~955 hPa)"
    temp = np.array([m.temperature for m in baro])
    assert np.allclose(temp, 15.0 - 0.0065 * 490.0, atol=0.5)
    assert np.all(np.isfinite(temp))
    alt = np.array([m.pressure_alt for m in baro])
    assert np.allclose(alt, 490.0, atol=2.0)


def test_hil_gps_fix_accuracy_position_and_rate(hover_stream):
    _, _, steps = hover_stream
    gps = of(steps, HIL_GPS)
    sim_s = len(steps) * STEP_US * 1e-6
    assert len(gps) / sim_s == pytest.approx(10, rel=0.1)
    for g in gps:
        assert g.fix_type >= 3 and g.satellites_visible >= 6
        assert g.eph <= 300 and g.epv <= 500, "accuracy in cm as PX4 reads eph/epv"
        assert abs(g.lat - HOME_LAT * 1e7) < 100 and abs(g.lon - HOME_LON * 1e7) < 150  # about 1 m
        assert abs(g.alt - 490_000) < 1000  # mm AMSL, up positive
        assert max(abs(g.vn), abs(g.ve), abs(g.vd)) <= 20  # cm/s
        assert g.cog == 65535 or 0 <= g.cog <= 35999
        assert g.id == 0
    # time_usec is UTC epoch microseconds (after 2020), advancing with sim time.
    assert all(g.time_usec > 1_577_836_800_000_000 for g in gps)
    assert set(np.diff([g.time_usec for g in gps]).tolist()) == {100_000}
    # Stationary: the random walk over 2 s stays far below EKF2's 0.1 m/s drift gate.
    last2 = gps[-20:]
    t = np.arange(len(last2)) * 0.1
    n = np.array([(g.lat * 1e-7 - HOME_LAT) for g in last2]) * math.pi / 180 * 6_371_000
    e = np.array([(g.lon * 1e-7 - HOME_LON) for g in last2]) * math.pi / 180 * 6_371_000 * math.cos(
        math.radians(HOME_LAT))
    drift = math.hypot(np.polyfit(t, n, 1)[0], np.polyfit(t, e, 1)[0])
    assert drift < 0.1, f"stationary GPS drifts {drift:.3f} m/s"
    vel = np.array([(g.vn, g.ve) for g in last2]) * 0.01
    assert np.linalg.norm(vel.mean(axis=0)) < 0.1


def test_odometry_is_mocap_ned_frd_at_100hz(hover_stream):
    _, _, steps = hover_stream
    od = of(steps, ODOMETRY)
    sim_s = len(steps) * STEP_US * 1e-6
    assert len(od) / sim_s == pytest.approx(100, rel=0.05)
    for m in od:
        assert m.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_MOCAP
        assert m.frame_id == mavlink.MAV_FRAME_LOCAL_NED and m.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
        assert m.z == pytest.approx(-2.0, abs=0.02) and abs(m.x) < 0.02 and abs(m.y) < 0.02
        assert math.sqrt(sum(v * v for v in m.q)) == pytest.approx(1.0, abs=1e-5)
        assert m.q[0] > 0.99  # level, nose north


def test_ground_truth_streams_and_arm_joint_state(hover_stream):
    _, c, steps = hover_stream
    assert not of(steps, SIM_GROUND_TRUTH), "SIM_GROUND_TRUTH was never requested"
    acks = [m for m in c.received if m.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_ACK]
    assert [(a.command, a.result) for a in acks] == [(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                      mavlink.MAV_RESULT_ACCEPTED)]
    hsq = of(steps, HSQ)
    assert len(hsq) > 0
    for m in hsq:
        q = m.attitude_quaternion
        assert math.sqrt(sum(v * v for v in q)) == pytest.approx(1.0, abs=1e-5)
        assert abs(m.lat - HOME_LAT * 1e7) < 10 and abs(m.lon - HOME_LON * 1e7) < 10
        assert m.alt == pytest.approx(490_000, abs=20)
        assert max(abs(m.vx), abs(m.vy), abs(m.vz)) <= 2  # cm/s NED, at rest
    joints = of(steps, ARM_JOINT_STATE)
    sim_s = len(steps) * STEP_US * 1e-6
    assert len(joints) / sim_s == pytest.approx(500, rel=0.02)  # the joint rate: every step
    for j in joints:
        assert j.joint_count == 2
        assert all(math.isfinite(v) for v in (*j.position[:2], *j.velocity[:2]))
        assert abs(j.position[0]) < 0.01 and abs(j.position[1]) < 0.01  # arm stretched forward at hover


def test_every_message_of_a_step_comes_before_its_hil_sensor(hover_stream):
    _, _, steps = hover_stream
    gps_offsets = set()
    for step in steps:
        sensor = step[-1]
        assert [m.get_msgId() for m in step].count(HIL_SENSOR) == 1
        for m in step[:-1]:
            mid = m.get_msgId()
            if mid in (ODOMETRY, ARM_JOINT_STATE, HSQ, SIM_GROUND_TRUTH):
                assert m.time_usec == sensor.time_usec, f"{m.get_type()} of another step before HIL_SENSOR"
            elif mid == HIL_GPS:
                gps_offsets.add(m.time_usec - sensor.time_usec)
            else:
                assert mid == mavlink.MAVLINK_MSG_ID_COMMAND_ACK
    assert len(gps_offsets) == 1, "every HIL_GPS goes out in the step it was sampled"


def test_hil_state_quaternion_acceleration_is_ned_kinematic_as_px4_reads_it(hover_stream):
    _, _, steps = hover_stream
    for m in of(steps, HSQ):
        assert max(abs(m.xacc), abs(m.yacc), abs(m.zacc)) < 100, (m.xacc, m.yacc, m.zacc)  # < 0.1 m/s^2


# -- requested streams ---------------------------------------------------------------------------


def test_ground_truth_is_sent_only_after_it_is_requested(make_server):
    srv = make_server()
    c = connect(srv)
    try:
        c.hello(request_hil_state=False)
        c.start_lockstep(srv.trim)
        before = c.lockstep(300, srv.trim)
        assert not of(before, HSQ) and not of(before, SIM_GROUND_TRUTH)
        c.request_interval(HSQ, 5000)
        after = c.lockstep(300, srv.trim)
        assert len(of(after[20:], HSQ)) > 50
        assert not of(after, SIM_GROUND_TRUTH), "SIM_GROUND_TRUTH must not follow a HIL_STATE_QUATERNION request"
        c.request_interval(SIM_GROUND_TRUTH, STEP_US)
        truth = c.lockstep(200, srv.trim)
        gt = of(truth[20:], SIM_GROUND_TRUTH)
        assert len(gt) == 180  # every step, as asked
        assert gt[0].position[2] == pytest.approx(-2.0, abs=0.01)
    finally:
        c.close()


def test_hil_state_quaternion_rate_honours_the_requested_interval(hover_stream):
    _, _, steps = hover_stream
    hsq = of(steps[50:], HSQ)
    dt = np.diff([m.time_usec for m in hsq])
    assert dt.mean() >= 5000 * 0.98, f"HIL_STATE_QUATERNION at {1e6 / dt.mean():.0f} Hz, 200 Hz requested"
    assert len(hsq) / (len(steps[50:]) * STEP_US * 1e-6) == pytest.approx(200, rel=0.05)


# -- freewheel and lockstep ----------------------------------------------------------------------


def test_freewheel_until_the_first_reply_then_lockstep_with_timeout(make_server):
    srv = make_server(lockstep_timeout_s=0.05)
    c = connect(srv)
    st = srv.server.stats
    try:
        c.hello()
        # Freewheel: the plant streams without waiting for anything.
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            c.poll(0.05)
        free = [m for m in c.received if m.get_msgId() == HIL_SENSOR]
        assert len(free) >= 50, f"only {len(free)} samples in 0.3 s of freewheel"
        assert st.freewheel_steps >= 50 and st.lockstep_misses == 0
        # The first reply switches lockstep on: from then on one sample per reply.
        c.start_lockstep(srv.trim)
        t0 = time.perf_counter()
        c.lockstep(300, srv.trim)
        fast_s = time.perf_counter() - t0
        assert fast_s < 300 * 0.05 / 3, "lockstep must step as soon as the reply arrives"
        assert st.lockstep_misses == 0
        # Stop replying: each step now waits the lockstep timeout, then goes on with the last commands.
        c.drain()
        c._pending.clear()
        n0 = len(c.recv_walltimes)
        misses0 = st.lockstep_misses
        t_end = time.monotonic() + 0.6
        while time.monotonic() < t_end:
            c.poll(0.05)
        stalled = [w for w, m in c.recv_walltimes[n0:] if m.get_msgId() == HIL_SENSOR]
        assert 5 <= len(stalled) <= 16, f"{len(stalled)} samples in 0.6 s with a 0.05 s lockstep timeout"
        gaps = np.diff(stalled)
        # Receive times: a loaded machine may hand two samples to one read (a pseudo-terminal
        # delivers in bursts), so judge every pair of consecutive gaps, each pair > 2 x 35 ms.
        assert np.all(gaps[:-1] + gaps[1:] > 0.07), f"the plant did not wait for the reply: gaps {gaps}"
        assert st.lockstep_misses - misses0 >= len(stalled) - 1
        # Resume: it continues at full speed, without further misses.
        sensor = c.latest_pending_sensor()
        c.reply(sensor, srv.trim)
        misses1 = st.lockstep_misses
        resumed = c.lockstep(300, srv.trim)
        assert st.lockstep_misses - misses1 <= 1  # a miss costs the 0.05 s timeout: no waiting again
        t = [m.time_usec for m in sensors(resumed)]
        assert set(np.diff(t).tolist()) == {STEP_US}
        assert t[0] > sensor.time_usec
    finally:
        c.close()


# -- actuators -----------------------------------------------------------------------------------


def _z(steps) -> float:
    return of(steps, ODOMETRY)[-1].z


def test_full_thrust_climbs(make_server):
    # wait_first_actuator: no freewheel samples to race the first reply on a loaded machine
    srv = make_server(wait_first_actuator=True)
    c = connect(srv)
    try:
        c.hello()
        c.start_lockstep(srv.trim)
        z0 = _z(c.lockstep(50, srv.trim))
        climb = c.lockstep(100, [1.0] * 4 + [srv.trim[4], srv.trim[5]] + [0.0] * 10)  # 0.2 s
        z1 = _z(climb)
        # 41.4 N on 2.11 kg: ~9.8 m/s^2 up, ~0.2 m in 0.2 s.
        assert z1 - z0 < -0.12, f"full thrust for 0.2 s moved z by {z1 - z0:+.3f} m"
        acc_z = np.mean([m.zacc for m in sensors(climb)[20:]])
        assert acc_z == pytest.approx(-4 * 10.35 / srv.plant.total_mass_kg, abs=0.5)
        assert srv.server.link.stats.stale_actuator_msgs <= 1
        # the reply-wait figures count the lockstep waits, not the wait for the first reply
        st = srv.server.stats
        assert st.in_flight_waits > 100 and st.steps - st.in_flight_waits <= 1
    finally:
        c.close()


def test_disarmed_controls_give_no_thrust(make_server):
    srv = make_server()
    c = connect(srv)
    try:
        c.hello()
        c.start_lockstep(srv.trim)
        z0 = _z(c.lockstep(50, srv.trim))
        fall = c.lockstep(100, [1.0] * 4 + [srv.trim[4], srv.trim[5]] + [0.0] * 10, mode=1)  # disarmed: mode 1
        z1 = _z(fall)
        assert z1 - z0 > 0.12, f"disarmed full controls for 0.2 s moved z by {z1 - z0:+.3f} m (free fall ~ +0.2)"
        acc = np.array([(m.xacc, m.yacc, m.zacc) for m in sensors(fall)[10:]])
        assert np.all(np.abs(acc.mean(axis=0)) < 0.2), "free fall: zero specific force"
    finally:
        c.close()


# (rotor deltas on top of the trim, expected body rate axis and sign in FRD)
MOTOR_CASES = {
    "right rotors 0+3 up -> roll left": ((+1, -1, -1, +1), 0, -1),
    "front rotors 0+2 up -> pitch up": ((+1, -1, +1, -1), 1, +1),
    "ccw rotors 0+1 up -> yaw right": ((+1, +1, -1, -1), 2, +1),
}


@pytest.mark.parametrize("case", list(MOTOR_CASES))
def test_motor_order_and_directions(make_server, case):
    signs, axis, sign = MOTOR_CASES[case]
    srv = make_server(preset="realistic")
    c = connect(srv)
    try:
        c.hello()
        c.start_lockstep(srv.trim)
        c.lockstep(20, srv.trim)
        d, n = (0.15, 150) if axis == 2 else (0.05, 75)  # yaw: the weak drag torque, for longer
        ctrl = [srv.trim[i] + d * signs[i] for i in range(4)] + srv.trim[4:]
        steps = c.lockstep(n, ctrl)
        hs = sensors(steps)
        assert all(max(abs(m.xacc), abs(m.yacc), abs(m.zacc)) <= 16 * G for m in hs)  # PX4's int16 FIFO range
        assert all(max(abs(m.xgyro), abs(m.ygyro), abs(m.zgyro)) <= math.radians(2000) for m in hs)
        rates = np.array([(m.xgyro, m.ygyro, m.zgyro) for m in hs[-10:]]).mean(axis=0)
        assert sign * rates[axis] > 0.1, f"{case}: body rates {rates}"
        others = [i for i in range(3) if i != axis]
        assert np.all(np.abs(rates[others]) < 0.3 * abs(rates[axis])), f"{case}: cross-coupled rates {rates}"
        # The same sign in the mocap attitude (averaged: 0.5 deg noise) and in the ground truth.
        angles = np.array([roll_pitch_yaw(m.q) for m in of(steps, ODOMETRY)[-5:]]).mean(axis=0)
        assert sign * angles[axis] > 0.01, f"{case}: mocap roll/pitch/yaw {angles}"
        truth = roll_pitch_yaw(of(steps, HSQ)[-1].attitude_quaternion)
        assert sign * truth[axis] > 0.01, f"{case}: true roll/pitch/yaw {truth}"
        hsq = of(steps, HSQ)[-1]
        assert sign * (hsq.rollspeed, hsq.pitchspeed, hsq.yawspeed)[axis] > 0.1
    finally:
        c.close()


@pytest.mark.parametrize("joint", [0, 1])
def test_joint_torque_channels_move_the_joints(make_server, joint):
    srv = make_server()
    lim = srv.plant.servo_torque_max_nm
    c = connect(srv)
    try:
        c.hello()
        c.start_lockstep(srv.trim)
        c.lockstep(10, srv.trim)
        ch = 4 + joint
        du = 0.1  # of the servo limit: 0.25 N m on top of the gravity trim

        def ctrl(delta):
            u = list(srv.trim)
            u[ch] += delta
            return u

        up = c.lockstep(50, ctrl(+du))
        q_up = of(up, ARM_JOINT_STATE)[-1].position[joint]
        assert q_up > 0.02, f"positive torque on channel {ch} must increase q{joint + 1}: {q_up}"
        down = c.lockstep(120, ctrl(-du))
        q_down = of(down, ARM_JOINT_STATE)[-1].position[joint]
        assert q_down < -0.02, f"negative torque on channel {ch} must decrease q{joint + 1}: {q_down}"
        other = of(down, ARM_JOINT_STATE)[-1].position[1 - joint]
        assert abs(other) < abs(q_down), "the other joint is driven by its own channel"
        assert lim == pytest.approx(2.5)
    finally:
        c.close()


# -- robustness ----------------------------------------------------------------------------------


def _garbage(n: int, seed: int = 1) -> bytes:
    rng = random.Random(seed)
    return bytes(b for b in (rng.randrange(256) for _ in range(n * 2)) if b not in (0xFD, 0xFE))[:n]


def test_garbage_truncated_and_bad_crc_frames_are_counted_and_skipped(make_server):
    srv = make_server()
    link, st = srv.server.link, srv.server.stats
    c = connect(srv)
    full = [1.0] * 4 + [0.0] * 12
    try:
        c.hello()
        c.start_lockstep(srv.trim)
        z0 = _z(c.lockstep(50, srv.trim))
        bad0 = link.bad_frames
        heartbeat = mavlink.MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3)
        for k in range(30):
            sensor = c.next_step()[-1]
            climb = c.tx.pack(c.actuators(sensor.time_usec, full))
            corrupt = bytearray(climb)
            corrupt[-1] ^= 0x5A  # flipped CRC byte
            c.send_raw(_garbage(40 + k) + c.tx.pack(heartbeat)          # garbage
                       + climb[: len(climb) // 2] + c.tx.pack(heartbeat)  # truncated full-thrust frame
                       + bytes(corrupt)                                    # full thrust, bad CRC
                       + c.tx.pack(c.actuators(sensor.time_usec, srv.trim)))  # the valid reply
        z1 = _z(c.lockstep(20, srv.trim))
        assert link.bad_frames - bad0 >= 3 * 30, f"{link.bad_frames - bad0} bad frames counted"
        assert st.lockstep_misses == 0, "the valid reply behind the bad frames was not matched"
        assert abs(z1 - z0) < 0.02, "a corrupt full-thrust frame was applied"
        # A valid command right after more junk is applied.
        sensor = c.next_step()[-1]
        c.send_raw(_garbage(100) + c.tx.pack(c.actuators(sensor.time_usec, full)))
        z2 = _z(c.lockstep(100, full))
        assert z2 - z1 < -0.1
        assert srv.thread.is_alive()
    finally:
        c.close()


def test_disconnect_keeps_the_vehicle_state_and_accepts_a_new_client(make_server):
    srv = make_server()
    st = srv.server.stats
    full = [1.0] * 4 + srv.trim[4:]
    c1 = connect(srv)
    try:
        c1.hello()
        c1.start_lockstep(srv.trim)
        steps = c1.lockstep(150, full)
        last_t = steps[-1][-1].time_usec
        last_z = _z(steps)
        assert last_z < -2.1
    finally:
        c1.close()
    assert srv.wait(lambda: st.disconnects == 1)
    c2 = connect(srv, sysid=2)
    try:
        c2.hello()
        first = c2.next_step()
        assert first[-1].time_usec >= last_t, "the plant's clock went back on a new connection"
        assert first[-1].time_usec - last_t <= 2 * STEP_US, "the plant stepped while no client was connected"
        # After a reconnection the plant does not freewheel on the old stack's commands: it waits
        # for the new stack's first reply.
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            c2.poll(0.05)
        assert not c2.pending_steps(), "the plant stepped before the new flight stack answered"
        c2.reply(first[-1], srv.trim)
        more = c2.lockstep(10, srv.trim)
        # Until the new client's first reply the plant freewheels on the held (full-thrust) commands,
        # longer on a loaded machine: a few centimetres, while a reset would be back at -2.0 m.
        assert _z(more) == pytest.approx(last_z, abs=0.2), "the vehicle state was reset"
        assert _z(more) < -2.1
        assert st.connections == 2
        assert any("disconnected" in line for line in srv.logs)
    finally:
        c2.close()
