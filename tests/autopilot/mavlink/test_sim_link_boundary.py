"""The simulator link as the boundary: a fake simulator (the real plant's HIL stream, with chosen
samples made hostile) against the vehicle behind a SimLink, on the fake sensor clock.

Checked: a bad value is dropped before anything uses it, counted, reported (STATUSTEXT, SYS_STATUS
health and error counts) and marks its sensor unhealthy while it lasts; the estimate does not move;
a handler that raises anyway is contained and reported (and raises again in strict mode, which the
suite runs in); the clock takes neither a stray time stamp nor a duplicate, and a clock that starts
again elsewhere (a restarted plant) re-initialises the vehicle.
"""

from __future__ import annotations

import math

import pytest

from mavlink_dialect import Codec, mavlink as M
from mavlink_dialect.statustext import StatustextJoiner

from autopilot.incidents import REPORT_INTERVAL_US
from autopilot.mavlink.sim_link import CONFIRM_SAMPLES, SimLink
from autopilot.params import ParamStore
from autopilot.vehicle import Vehicle
from sitl.hil import PlantLink, decode_actuators
from sitl.plant import Plant

NAN, INF = math.nan, math.inf
S = M


class FakeSimulator:
    """The plant's own HIL bytes, with `mutate(msg)` applied to each message before it is sent."""

    def __init__(self, keyframe: str = "ground"):
        self.plant = Plant("realistic", seed=0)
        self.plant.reset(keyframe)
        self.hil = PlantLink(self.plant.servo_torque_max_nm, self.plant.step_us)
        self.codec = Codec(1, 200)
        self.parser = Codec(250, 0)
        self.vehicle = Vehicle(ParamStore("tuned"), "estimated", system_id=1)
        self.core = self.vehicle.core
        self.link = SimLink(self.core, before_step=self.vehicle.before_step, on_gps=self.vehicle.on_gps,
                            failures=self.vehicle.failures, on_discontinuity=self.vehicle.reinitialize)
        self.api = self.vehicle.ground.add_link("api", "onboard")
        self.rx = Codec(245, 190)
        self.got: list = []
        self.time_offset_us = 0  # added to every time_usec (a plant with another clock)

    def step(self, n: int = 1, mutate=None) -> None:
        for _ in range(n):
            s = self.plant.sample()
            msgs = self.parser.parse(self.hil.sample_bytes(s), final=True)
            data = b""
            for m in msgs:
                if hasattr(m, "time_usec") and m.get_type() != "HIL_GPS":
                    m.time_usec += self.time_offset_us
                if mutate is not None:
                    mutate(m)
                data += self.codec.pack(m)
            for r in self.rx.parse(self.link.receive(data)):
                if r.get_msgId() == M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                    cmd = decode_actuators(r, self.plant.servo_torque_max_nm)
                    self.plant.apply(cmd.rotor_cmd, cmd.joint_tau_nm)
            self.plant.advance()
            if self.plant._tick % 5 == 0:
                self.got += self.rx.parse(self.vehicle.ground.poll(self.link.time_us).get(self.api, b""), final=True)

    def texts(self, since: int = 0) -> list[str]:
        """The STATUSTEXTs, long ones joined from their chunks (same id, ended by a short one)."""
        joiner = StatustextJoiner()
        texts = (joiner.feed(m) for m in self.got[since:] if m.get_type() == "STATUSTEXT")
        return [t for t in texts if t is not None]

    def last(self, type_: str):
        return next((m for m in reversed(self.got) if m.get_type() == type_), None)

    def sys_status(self):
        """SYS_STATUS as the links would send it now (the stream itself is 1 Hz)."""
        return self.vehicle.ground.telemetry.sys_status(self.link.time_us)


def setter(msg_type: str, field: str, value):
    def mutate(m):
        if m.get_type() == msg_type:
            setattr(m, field, value)
    return mutate


IMU = S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL


@pytest.mark.parametrize("msg_type, field, value, monitor, bit, reason", [
    ("HIL_SENSOR", "xacc", NAN, "imu", IMU, "accel not finite"),
    ("HIL_SENSOR", "zgyro", INF, "imu", IMU, "gyro not finite"),
    ("HIL_SENSOR", "zacc", 3e38, "imu", IMU, "accel 3e+38 beyond"),
    ("HIL_SENSOR", "xmag", -3e38, "mag", S.MAV_SYS_STATUS_SENSOR_3D_MAG, "mag -3e+38 beyond"),
    ("HIL_SENSOR", "abs_pressure", -955.0, "baro", S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, "abs_pressure -955"),
    ("HIL_SENSOR", "temperature", NAN, "baro", S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, "temperature not finite"),
    ("ODOMETRY", "x", NAN, "mocap", S.MAV_SYS_STATUS_SENSOR_VISION_POSITION, "position not finite"),
    ("ODOMETRY", "x", 1e5, "mocap", S.MAV_SYS_STATUS_SENSOR_VISION_POSITION, "position 100000 beyond"),
    ("ODOMETRY", "q", [0.0, 0.0, 0.0, 0.0], "mocap", S.MAV_SYS_STATUS_SENSOR_VISION_POSITION, "q norm 0"),
    ("HIL_GPS", "lat", 2**31 - 1, "gps", S.MAV_SYS_STATUS_SENSOR_GPS, "lat 214.748"),
    ("ARM_JOINT_STATE", "position", [NAN, 0.0, NAN, NAN], "joints", 0, "joint position not finite"),
])
def test_a_bad_sample_is_dropped_counted_reported_and_its_sensor_marked_unhealthy(msg_type, field, value, monitor,
                                                                                  bit, reason):
    # Given a vehicle on the ground with a valid estimate
    sim = FakeSimulator()
    sim.step(500)
    mon = getattr(sim.core.sensors, monitor)
    before_value, before_pos = mon.value, sim.core.bus.state.pos_ned_m
    mark = len(sim.got)
    # When every sample of one kind is hostile for 0.2 s
    sim.step(100, mutate=setter(msg_type, field, value))
    # Then each was dropped before the core saw it, counted and reported once, and the sensor is unhealthy
    assert sim.core.incidents.rejected[msg_type] >= 1
    assert mon.value == before_value or math.isfinite(sum(math.fsum(v) if isinstance(v, tuple) else v
                                                          for v in mon.value))
    assert reason in mon.problem(sim.link.time_us)
    texts = [t for t in sim.texts(mark) if t.startswith(f"{msg_type}: ")]
    assert len(texts) == 1 and "bad sample" in texts[0] and reason.split()[0] in texts[0], sim.texts(mark)
    status = sim.sys_status()
    assert status.errors_count1 == sim.core.incidents.rejected_total > 0
    if bit:
        assert status.onboard_control_sensors_present & bit and not status.onboard_control_sensors_health & bit
    st = sim.core.bus.state
    assert all(math.isfinite(x) for x in (*st.pos_ned_m, *st.vel_ned_m_s, *st.q_wxyz))
    assert math.dist(st.pos_ned_m, before_pos) < 0.05, "the estimate moved"
    # When the samples are good again the sensor recovers (health back within its timeout)
    sim.step(300)
    assert mon.problem(sim.link.time_us) is None
    if bit:
        assert sim.sys_status().onboard_control_sensors_health & bit


def test_a_stream_of_bad_samples_is_one_statustext_per_kind_every_10_s():
    sim = FakeSimulator()
    sim.step(100)
    mark = len(sim.got)
    n = int(12e6 // sim.plant.step_us)  # 12 s of NaN accelerometer
    sim.step(n, mutate=setter("HIL_SENSOR", "xacc", NAN))
    texts = [t for t in sim.texts(mark) if t.startswith("HIL_SENSOR")]
    assert len(texts) == 2 == 1 + 12e6 // REPORT_INTERVAL_US
    assert sim.core.incidents.rejected["HIL_SENSOR"] == n
    assert texts[1].startswith(f"HIL_SENSOR: {int(REPORT_INTERVAL_US // sim.plant.step_us)} bad samples")


def test_non_finite_commands_never_leave_the_link():
    sim = FakeSimulator("hover")
    sim.core.arm()
    sim.step(10)
    sim.core.bus.rotor_cmd = (NAN, INF, 0.5, -INF)
    sim.core.bus.joint_tau_nm = (NAN, 1.0)
    out = sim.link._actuators(sim.link.time_us, sim.core.step(sim.link.time_us))
    m = Codec(1, 1).parse(out)[0]
    assert m.controls[:6] == pytest.approx([0.0, 0.0, 0.5, 0.0, 0.0, 1.0 / 2.5], abs=1e-6)


# -- telemetry packing ---------------------------------------------------------------------------


@pytest.mark.parametrize("value", [NAN, INF, -INF, 3e38, 1e300, -1e12])
def test_telemetry_of_a_diverged_state_saturates_instead_of_failing(value):
    """Every stream of both links built from a state, joints and GPS fix full of `value`."""
    from autopilot.mavlink.telemetry import GpsFix
    from autopilot.topics import VehicleState

    sim = FakeSimulator("hover")
    gcs = sim.vehicle.ground.add_link("gcs", "normal")
    sim.step(300)
    core = sim.core
    core.arm()
    v3 = (value, -value, value)
    st = core.bus.state
    core.bus.state = VehicleState(st.time_us, v3, v3, v3, st.q_wxyz, value, value, value, v3)
    sim.vehicle.last_gps = GpsFix(value, value, value, v3, value, value, 3, 10)
    sim.vehicle.commander.home = v3
    t = sim.link.time_us
    for link in sim.vehicle.ground.links:
        for mid in list(link.streams.intervals_us):
            link.streams.set_interval(mid, 1000)  # everything due
    out = sim.vehicle.ground.poll(t + 10_000)
    msgs = [m for lk in (sim.api, gcs) for m in Codec(245, 190).parse(out.get(lk, b""), final=True)]
    types = {m.get_type() for m in msgs}
    assert {"HEARTBEAT", "SYS_STATUS", "LOCAL_POSITION_NED", "GPS_RAW_INT", "VFR_HUD", "ODOMETRY"} <= types
    assert sim.core.incidents.contained_count == 0
    gpi = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    if math.isfinite(value):
        big = abs(value) * 100 > 32767
        assert gpi and (not big or gpi[-1].vx in (32767, -32768))
    else:
        assert not gpi or gpi[-1].hdg == 65535
    raw = [m for m in msgs if m.get_type() == "GPS_RAW_INT"][-1]
    if not math.isfinite(value):
        assert raw.cog == 65535  # MAVLink's "unknown"
    if not value >= 0:
        assert raw.eph == raw.epv == 65535


# -- contained exceptions ------------------------------------------------------------------------


def _broken_builder(now_us):
    raise ZeroDivisionError("a builder bug")


def test_a_handler_that_raises_is_contained_and_reported(contained_exceptions_allowed):
    sim = FakeSimulator()
    sim.step(100)
    sim.vehicle.ground.telemetry.builders[M.MAVLINK_MSG_ID_ALTITUDE] = _broken_builder
    sim.api.streams.set_interval(M.MAVLINK_MSG_ID_ALTITUDE, 100_000)
    seen = []
    sim.core.incidents.on_contained = lambda where, e: seen.append((where, type(e).__name__))
    mark = len(sim.got)
    sim.step(100)
    assert seen and seen[0] == ("telemetry ALTITUDE", "ZeroDivisionError")
    assert any(t.startswith("Internal error in telemetry ALTITUDE: ZeroDivisionError") for t in sim.texts(mark))
    assert sim.sys_status().errors_count2 == sim.core.incidents.contained_count > 0
    assert sim.last("HEARTBEAT") is not None  # the link goes on


def test_in_strict_mode_a_contained_exception_fails_loudly():
    """The suite runs strict (tests/conftest.py): the same bug raises instead of being swallowed."""
    sim = FakeSimulator()
    sim.step(10)
    sim.vehicle.ground.telemetry.builders[M.MAVLINK_MSG_ID_ALTITUDE] = _broken_builder
    sim.api.streams.set_interval(M.MAVLINK_MSG_ID_ALTITUDE, 100_000)
    with pytest.raises(ZeroDivisionError):
        sim.step(100)


# -- the clock -----------------------------------------------------------------------------------


def test_a_stray_time_stamp_or_a_duplicate_does_not_move_the_clock():
    sim = FakeSimulator()
    sim.step(200)
    t = sim.link.time_us
    c = sim.codec
    hs = M.MAVLink_hil_sensor_message(t + 10**12, 0, 0, -9.8, 0, 0, 0, 0.21, 0.01, 0.43, 955.0, 0, 490, 12, 0x1FFF, 0)
    replies = Codec(1, 1).parse(sim.link.receive(c.pack(hs)))
    assert [r.time_usec for r in replies] == [t + 10**12] and replies[0].mode & 128 == 0  # answered, safely
    hs.time_usec = t  # a duplicate
    sim.link.receive(c.pack(hs))
    hs.time_usec = 0  # not a time at all
    sim.link.receive(c.pack(hs))
    assert sim.link.time_us == t
    sim.step(100)  # and the plant's clock goes on as if nothing happened
    assert sim.link.time_us == t + 100 * sim.plant.step_us
    assert sim.link.stats.discontinuities == 0 and sim.vehicle.reinitializations == 0


def test_a_clock_that_starts_again_elsewhere_reinitialises_the_vehicle():
    # Given a vehicle armed in the air (the in-air start) with a home and an origin
    sim = FakeSimulator("hover")
    sim.vehicle.commander.arm_in_air()
    sim.step(1500)
    assert sim.vehicle.commander.home is not None and sim.core.armed
    old = sim.link.time_us
    mark = len(sim.got)
    # When the sensor clock jumps back by 2.5 s (a restarted plant's) and runs on from there
    sim.time_offset_us = -2_500_000
    sim.step(CONFIRM_SAMPLES - 1)
    assert sim.core.armed and sim.link.time_us == old, "adopted before it was confirmed"
    sim.step(1)
    # Then the vehicle starts again on the new clock: disarmed, a new estimator, home taken anew
    assert sim.link.stats.discontinuities == 1 and sim.vehicle.reinitializations == 1
    assert not sim.core.armed and sim.vehicle.commander.home is None
    assert sim.link.time_us == old + CONFIRM_SAMPLES * sim.plant.step_us - 2_500_000
    sim.step(500)
    assert sim.core.state_valid and sim.vehicle.commander.home is not None
    texts = sim.texts(mark)
    assert any("Sensor time jumped" in t and "re-initialised (armed before" in t for t in texts), texts
    assert sim.last("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED == 0
    assert sim.last("LOCAL_POSITION_NED") is not None  # the streams run on the new clock


# -- hostile streams from boot: the vehicle stays up and refuses to arm, naming the problem ---------


def _frozen(m):
    """Every sensor value the same, sample after sample (a stuck IMU), the clock still running."""
    if m.get_type() == "HIL_SENSOR":
        m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro = 0.0, 0.0, -9.80665, 0.001, 0.0, 0.0


def _contradictory(m):
    """The accelerometer says 10 deg of roll, the motion capture says level."""
    if m.get_type() == "HIL_SENSOR":
        m.yacc += 9.80665 * math.sin(math.radians(10.0))


def _no_odometry(m):
    if m.get_type() == "ODOMETRY":
        m.estimator_type = M.MAV_ESTIMATOR_TYPE_NAIVE  # not motion capture: not used


def _climbing_mocap():
    """Motion capture says the vehicle climbs at 1 m/s; the accelerometer says it sits still."""
    t0 = []

    def mutate(m):
        if m.get_type() == "ODOMETRY":
            t0.append(m.time_usec) if not t0 else None
            m.z -= (m.time_usec - t0[0]) * 1e-6
    return mutate


def _frozen_mocap_accelerating_imu():
    """Motion capture repeats its first pose while the accelerometer says 1 m/s^2 forward."""
    first = {}

    def mutate(m):
        if m.get_type() == "ODOMETRY":
            first.setdefault("xyz", (m.x, m.y, m.z))
            m.x, m.y, m.z = first["xyz"]
        elif m.get_type() == "HIL_SENSOR":
            m.xacc += 1.0
    return mutate


@pytest.mark.parametrize("mutate, why", [
    (setter("HIL_SENSOR", "xacc", NAN), "no valid data from Accel/Gyro 0 (HIL_SENSOR): bad data (accel not finite)"),
    (setter("ODOMETRY", "x", NAN), "motion capture (ODOMETRY): bad data (position not finite)"),
    (setter("ODOMETRY", "z", INF), "motion capture (ODOMETRY): bad data (position not finite)"),
    (setter("ODOMETRY", "y", 3e38), "motion capture (ODOMETRY): bad data (position 3e+38 beyond"),
    (_climbing_mocap(), "estimate not converged: ev_pos"),  # rejected, reset onto, rejected again...
    (_frozen_mocap_accelerating_imu(), "High Accelerometer Bias: 0.9"),
    (setter("HIL_SENSOR", "ygyro", INF), "bad data (gyro not finite)"),
    (setter("HIL_SENSOR", "zacc", 3e38), "bad data (accel 3e+38 beyond"),
    (setter("ODOMETRY", "x", 1e5), "motion capture (ODOMETRY): bad data (position 100000 beyond"),
    (_frozen, "no valid data from Accel/Gyro 0 (HIL_SENSOR): stale"),
    (_contradictory, "High Accelerometer Bias: 1."),
    (_no_odometry, "no motion capture (ODOMETRY) received: use --aid gps or send ODOMETRY"),
    (_no_odometry, "motion capture (ODOMETRY): no data for 2.0 s"),
], ids=["nan", "odometry nan", "odometry inf", "odometry 3e38", "climbing mocap", "frozen mocap", "inf", "3e38",
        "1e5 m jump", "frozen", "contradictory", "no odometry", "odometry stops"])
def test_a_hostile_stream_is_refused_arming_with_a_reason_that_names_it(mutate, why):
    sim = FakeSimulator()
    if "received" not in why:
        sim.step(100)  # 0.2 s of good samples first (the estimate starts), then only hostile ones
    sim.step(1000, mutate=mutate)
    cmd = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    mark = len(sim.got)
    sim.vehicle.ground.receive(sim.api, sim.rx.pack(cmd), sim.link.time_us)
    sim.step(5, mutate=mutate)
    ack = next(m for m in sim.got[mark:] if m.get_type() == "COMMAND_ACK")
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED and not sim.core.armed
    texts = sim.texts(mark)
    assert any(t.startswith("Arming denied: ") and why in t for t in texts), (why, texts)
    assert any(t.startswith("Preflight Fail: ") for t in sim.texts()), "the failing check was not reported"
    assert sim.core.incidents.contained_count == 0


# -- hostile streams in flight: dropped at the boundary, and the failsafe the README documents -------


def _fly_up(sim) -> None:
    """Arm and take off through the ground link, hovering 2 m up (real plant, HIL lockstep)."""
    sim.step(500)
    for cmd, p in ((M.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)),
                   (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, NAN, NAN, NAN, NAN))):
        msg = M.MAVLink_command_long_message(1, 1, cmd, 0, *p)
        sim.vehicle.ground.receive(sim.api, sim.rx.pack(msg), sim.link.time_us)
        sim.step(500)
    sim.step(2500)
    assert sim.core.armed and not sim.vehicle.commander.landed


@pytest.mark.parametrize("mutate, said, terminated", [
    (setter("HIL_SENSOR", "xacc", NAN), "Attitude invalid: IMU: bad data (accel not finite)", True),
    (setter("HIL_SENSOR", "zgyro", INF), "Attitude invalid: IMU: bad data (gyro not finite)", True),
    (setter("HIL_SENSOR", "zacc", 3e38), "Attitude invalid: IMU: bad data (accel 3e+38 beyond", True),
    (_frozen, "Attitude invalid: IMU: stale", True),
    (setter("ODOMETRY", "x", 1e5), "EKF gnss_pos fusion started", False),
], ids=["nan", "inf", "3e38", "frozen", "1e5 m jump"])
def test_a_hostile_stream_in_flight_fails_safe_as_documented(mutate, said, terminated):
    sim = FakeSimulator()
    _fly_up(sim)
    mark = len(sim.got)
    sim.step(1500, mutate=mutate)  # 3 s
    texts = sim.texts(mark)
    assert any(t.startswith(said) for t in texts), texts
    assert sim.core.armed is not terminated
    if terminated:
        assert "Failsafe (attitude invalid): terminating" in texts
    else:  # motion capture dropped at the boundary, GPS and the barometer hold the hover
        assert sim.vehicle.commander.nav == "LOITER" and abs(sim.plant.sample().truth.pos_ned_m[0]) < 0.5
    assert sim.core.incidents.contained_count == 0
