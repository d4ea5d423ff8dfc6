"""The README's failsafe table end to end: the plant process (`python -m sitl.main --lockstep-max
--scenario` with a `[[faults]]` timeline) and the autopilot process (`python -m autopilot.main`) in
lockstep over TCP, MAV_CMD_INJECT_FAILURE and the other commands from pymavlink on the API link,
and each reaction judged as a user would in Flight Review: from the autopilot's ULog (nav_state and
arming in vehicle_status, tilt of vehicle_attitude, actuator_motors, the logged messages) and the
plant's flight record (where the vehicle really went). Three flights cover the rows, each fault
checked in its own time window:

- rides through: rotor degradation, motion-capture delay, GPS glitch, wind gust, payload drop,
  motion-capture dropout (GPS takes over and hands back), baro/mag/GPS off on motion capture;
- a servo jammed then one limp (warning, the hover holds), then a rotor lost (motors off);
- no position source (Descend, land, disarm); on the ground, an injected motor or accelerometer
  failure refuses arming, and once the estimate has converged again the vehicle re-arms and hovers
  level; no position and no height (open-loop Descend); a lost IMU (terminate).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from failsafe_stack import NAV, M, FlightLog, Stack

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]
pyulog = pytest.importorskip("pyulog")

AIRBORNE = "airborne"
FAILSAFE_TEXTS = ("Failsafe", "Attitude", "Navigation failure", "Arm servo")
INJECT_OK, INJECT_OFF = M.FAILURE_TYPE_OK, M.FAILURE_TYPE_OFF


def flight(free_instance, tmp_path, **kw) -> Stack:
    st = Stack(free_instance(), tmp_path, **kw)
    st.start()
    return st


def airborne_s(truth) -> float:
    """The plant's airborne clock (sitl/faults.py): first 0.3 m above where the vehicle started."""
    d = truth["pos_ned_m"][:, 2]
    return float(truth["t_s"][np.argmax(d < d[0] - 0.3)])


def truth_window(truth, t0_s: float, t1_s: float, axes: slice = slice(0, 3)) -> tuple[float, float]:
    """Largest distance from the position at t0 (m; `axes` of NED) and largest tilt (deg) in [t0, t1), truth."""
    sel = (truth["t_s"] >= t0_s) & (truth["t_s"] < t1_s)
    p = truth["pos_ned_m"][sel][:, axes]
    return float(np.linalg.norm(p - p[0], axis=1).max()), float(truth["tilt_deg"][sel].max())


def clock_offset_s(st: Stack, log: FlightLog) -> float:
    """ULog (sensor) time minus the ground station's time_boot_ms clock, from the arming text."""
    gcs_t = next(t for t, x in st.gcs.texts if x == "Armed by external command" and t >= log.t0_s - 2.0)
    return log.said("Armed by external command")[0] - gcs_t


# -- flight 1: the faults the vehicle rides through -----------------------------------------------------------

RIDE_THROUGH = [  # (row, fault, window after airborne (s), worst distance (m), worst tilt (deg))
    ("rotor_degradation", {"kind": "rotor_degradation", "time_s": 4.0, "duration_s": 3.0, "rotor": 2,
                           "efficiency": 0.8}, (4.0, 8.0), 0.3, 5.0),
    # the window takes in the end of the delay (the stream jumps 0.3 s ahead): the table documents no
    # bound for it; today the estimator rejects the jump for 1 s and resets (0.2 m, ~12 deg to recover)
    ("mocap_delay", {"kind": "mocap_delay", "time_s": 8.0, "duration_s": 3.0, "delay_s": 0.3}, (8.0, 14.0), 0.5, 15.0),
    ("gps_glitch", {"kind": "gps_glitch", "time_s": 14.0, "duration_s": 3.0, "offset_ned_m": [10.0, 0.0, 0.0]},
     (14.0, 18.0), 0.1, 3.0),
    ("wind_gust", {"kind": "wind_gust", "time_s": 18.0, "duration_s": 1.0, "force_ned_n": [5.0, 0.0, 0.0]},
     (18.0, 22.0), 1.0, 30.0),
    ("payload_drop", {"kind": "payload_drop", "time_s": 22.0}, (22.0, 26.0), 0.5, 5.0),
    ("mocap_dropout", {"kind": "mocap_dropout", "time_s": 26.0, "duration_s": 3.0}, (26.0, 33.0), 0.3, 5.0),
]
STANDBY_OFF_AT_S = 33.5  # after airborne: baro, mag, GPS off (MAV_CMD_INJECT_FAILURE), on motion capture
END_AT_S = 38.0


def test_faults_the_vehicle_rides_through_one_after_the_other(free_instance, record_flight_time, tmp_path):
    wall0 = time.perf_counter()
    st = flight(free_instance, tmp_path, faults=[dict(f, when=AIRBORNE) for _, f, *_ in RIDE_THROUGH],
                payload_kg=0.1, params={"SYS_FAILURE_EN": 1})
    g = st.gcs
    try:
        hover_s = g.arm_and_take_off()
        g.fly_until(hover_s + STANDBY_OFF_AT_S)
        for unit in (M.FAILURE_UNIT_SENSOR_BARO, M.FAILURE_UNIT_SENSOR_MAG, M.FAILURE_UNIT_SENSOR_GPS):
            g.inject(unit, INJECT_OFF)
        g.fly_until(hover_s + END_AT_S)
        assert g.armed and st.alive()
    finally:
        st.stop()
    record_flight_time("failsafe table: ride-through", time.perf_counter() - wall0, st.instance)
    (path,) = st.ulogs()
    log, truth = FlightLog(path), st.truth()
    air = airborne_s(truth)
    assert air < log.t0_s + 3.0
    plant = st.output("plant")
    bad = []
    for row, fault, (a, b), max_dist_m, max_tilt_deg in RIDE_THROUGH:
        # the plant applied the fault, and in its window the vehicle held LOITER with no failsafe, near its hover
        assert "fault on: " in plant
        t0, t1 = air + a, air + b
        assert log.nav_between(t0, t1) == {NAV["LOITER"]}, row
        said = [x for t, x in log.messages if t0 <= t < t1]
        assert not [x for x in said if x.startswith(FAILSAFE_TEXTS)], (row, said)
        dist, tilt = truth_window(truth, t0, t1)
        print(f"{row:18s} worst distance {dist:.3f} m, tilt {tilt:.1f} deg (estimate "
              f"{log.max_tilt_deg(t0, t1):.1f} deg)")
        bad.append((row, dist, tilt)) if not (dist < max_dist_m and tilt < max_tilt_deg) else None
        if row == "mocap_dropout":  # GPS + barometer take over, and hand back when motion capture returns
            assert "EKF gnss_pos fusion started" in said, said
            assert "EKF gnss_pos fusion stopped: motion capture is back" in said, said
    assert not bad, bad
    for n in ("rotor 2 at 80% for 3 s", "motion capture 0.3 s late", "GPS glitch", "wind gust", "payload dropped",
              "motion capture dropout"):
        assert f"fault on: {n}" in plant, n
    # baro, mag and GPS lost while on motion capture: standby sensors, nothing changes
    t0 = air + STANDBY_OFF_AT_S
    assert [x for x in log.messages if x[0] >= t0 - 1.0 and x[1].startswith("Failure injected")]
    t1 = log.t1_s
    assert log.nav_between(t0, t1) == {NAV["LOITER"]}
    assert not [x for t, x in log.messages if t >= t0 and x.startswith(FAILSAFE_TEXTS)], log.messages[-6:]
    dist, tilt = truth_window(truth, t0, t1)
    assert dist < 0.15 and tilt < 3.0, (dist, tilt)
    assert "Traceback" not in st.output("autopilot")


# -- flight 2: the arm's servos, then a rotor -------------------------------------------------------------------

SERVO_LIMP_AT_S, ROTOR_LOSS_AT_S = 3.0, 8.0


def test_a_limp_servo_warns_and_holds_then_a_lost_rotor_stops_the_motors(free_instance, record_flight_time, tmp_path):
    wall0 = time.perf_counter()
    faults = [{"kind": "servo_failure", "time_s": SERVO_LIMP_AT_S, "joint": 2, "mode": "limp", "when": AIRBORNE},
              {"kind": "rotor_loss", "time_s": ROTOR_LOSS_AT_S, "rotor": 2, "when": AIRBORNE}]
    st = flight(free_instance, tmp_path, faults=faults)
    g = st.gcs
    try:
        g.arm_and_take_off()
        g.until(lambda: not g.armed, 40, "the disarm after the rotor loss")
        g.fly_until(g.now_s + 1.0)
        assert st.alive()
    finally:
        st.stop()
    record_flight_time("failsafe table: servos, rotor", time.perf_counter() - wall0, st.instance)
    (path,) = st.ulogs()
    log, truth = FlightLog(path), st.truth()
    air = airborne_s(truth)
    # the limp joint 2 is seen; COM_ACT_FAIL_ACT 0: a warning, and the body holds its hover
    limp = log.said("Arm servo failure: arm joint 2 servo not following")
    assert limp and air + SERVO_LIMP_AT_S <= limp[0] < air + ROTOR_LOSS_AT_S, (limp, log.messages)
    t0, t1 = air + SERVO_LIMP_AT_S, air + ROTOR_LOSS_AT_S
    assert log.nav_between(t0, t1) == {NAV["LOITER"]}
    assert not log.said("Failsafe", t0, t1)
    dist, tilt = truth_window(truth, t0, t1)
    print(f"limp servo: worst distance {dist:.3f} m, tilt {tilt:.1f} deg")
    assert dist < 0.3 and tilt < 5.0, (dist, tilt)
    # the lost rotor: the vehicle tips, the failure detector stops the motors within about a second
    fd = log.said("Attitude failure detected: motors off")
    assert fd and air + ROTOR_LOSS_AT_S < fd[0] < air + ROTOR_LOSS_AT_S + 1.5, (fd, log.messages)
    assert log.max_tilt_deg(air + ROTOR_LOSS_AT_S, fd[0] + 0.1) > 20.0
    assert log.arming_state[-1] == 1  # the log shows the disarm
    after = log.motor_t_s > fd[0] + 0.05
    assert after.any() and np.all(np.isnan(log.motors[after]) | (log.motors[after] == 0.0))
    assert "fault on: rotor 2 lost" in st.output("plant")


# -- flight 3: no position source, then the ground checks; flight 4: no IMU ------------------------------------


REFLIGHT_HOVER_S = 3.0


def test_no_position_source_descends_lands_and_ground_failures_refuse_arming(free_instance, record_flight_time,
                                                                            tmp_path):
    wall0 = time.perf_counter()
    st = flight(free_instance, tmp_path, params={"SYS_FAILURE_EN": 1})
    g = st.gcs
    ack = {}
    try:
        # no position source in flight: navigation failure, Descend (height only), lands, disarms
        hover_s = g.arm_and_take_off()
        g.fly_until(hover_s + 1.0)
        nav_fail_at = g.now_s
        g.inject(M.FAILURE_UNIT_SENSOR_VIO, INJECT_OFF)
        g.inject(M.FAILURE_UNIT_SENSOR_GPS, INJECT_OFF)
        g.until(lambda: not g.armed, 60, "the landing and disarm without a position source")
        # on the ground, the position sources back: an injected motor failure, then a wrong accelerometer,
        # refuse arming with the reason
        g.inject(M.FAILURE_UNIT_SENSOR_VIO, INJECT_OK)
        g.inject(M.FAILURE_UNIT_SENSOR_GPS, INJECT_OK)
        g.fly_until(g.now_s + 2.0)
        for name, unit, kind, in (("motor", M.FAILURE_UNIT_SYSTEM_MOTOR, INJECT_OFF),
                                  ("accel", M.FAILURE_UNIT_SENSOR_ACCEL, M.FAILURE_TYPE_WRONG)):
            g.inject(unit, kind, 1)
            g.fly_until(g.now_s + 1.0)
            mark = len(g.texts)
            ack[name] = g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0 if name == "motor" else 1)
            g.fly_until(g.now_s + 0.2)
            ack[name + " texts"] = [x for _, x in g.texts[mark:]]
            g.inject(unit, INJECT_OK, 1)
        # all back: arming waits until the estimate agrees with its sources again, then a short level hover
        mark = len(g.texts)
        g.until(lambda: g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED, 30, "arming again")
        ack["rearm texts"] = [x for _, x in g.texts[mark:]]
        rearm_at = g.now_s
        assert g.command(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
        g.until(lambda: g.last["LOCAL_POSITION_NED"].z < -1.9 and g.mode == (4, 3), 60, "the hover after re-arming")
        g.fly_until(g.now_s + REFLIGHT_HOVER_S)
        reflight_end = g.now_s
        assert g.armed and st.alive()
    finally:
        st.stop()
    record_flight_time("failsafe table: no position", time.perf_counter() - wall0, st.instance)
    path, path2 = st.ulogs()  # the landing without a position, the re-flight
    log, truth = FlightLog(path), st.truth()
    # Descend after EST_NOAID_TOUT, then landed and disarmed, level all the way, where it was
    off = clock_offset_s(st, log)
    d_at = log.status_t_s[np.argmax(log.nav_state == NAV["DESCEND"])]
    assert NAV["DESCEND"] in set(log.nav_state.tolist()) and d_at > nav_fail_at + off
    assert log.said("Navigation failure: position aid lost", nav_fail_at + off, d_at + 0.1), log.messages
    assert log.said("Landing detected", d_at) and log.said("Disarmed after landing", d_at)
    assert log.arming_state[-1] == 1
    dist, tilt = truth_window(truth, d_at, log.t1_s, axes=slice(0, 2))  # horizontal drift
    i = np.argmin(np.abs(truth["t_s"] - log.t1_s))
    print(f"descend: worst tilt {tilt:.1f} deg, drift {dist:.2f} m")
    assert log.max_tilt_deg(d_at, log.t1_s) < 5.0 and tilt < 5.0 and dist < 1.5
    assert truth["pos_ned_m"][i, 2] > truth["pos_ned_m"][0, 2] - 0.1  # on the ground
    # arming refused on the ground, with the reason
    assert ack["motor"] == M.MAV_RESULT_TEMPORARILY_REJECTED, ack
    assert any("motor 1 failure (injected)" in x for x in ack["motor texts"]), ack
    assert ack["accel"] == M.MAV_RESULT_TEMPORARILY_REJECTED, ack
    assert any("High Accelerometer Bias" in x for x in ack["accel texts"]), ack
    # re-armed once the estimate had converged (a refusal on the way names the accelerometer's last samples
    # or the estimator), and the
    # re-flight hovers level on its sources, without the estimator resetting
    refusals = [x for x in ack["rearm texts"] if x.startswith("Arming denied")]
    assert all("estimate not converged" in x or "High Accelerometer Bias" in x for x in refusals), refusals
    log2 = FlightLog(path2)
    t0, t1 = rearm_at + clock_offset_s(st, log2), reflight_end + clock_offset_s(st, log2)
    _, tilt2 = truth_window(truth, t0, t1)
    print(f"re-flight: worst tilt {tilt2:.1f} deg (estimate {log2.max_tilt_deg(t0, t1):.1f} deg); refusals {refusals}")
    assert tilt2 < 10.0 and log2.max_tilt_deg(t0, t1) < 10.0, tilt2
    assert not [x for t, x in log2.messages if t0 <= t and "reset" in x], log2.messages
    assert log2.nav_between(t0, t1) <= {NAV["LOITER"], NAV["TAKEOFF"]}
    assert "Traceback" not in st.output("autopilot")


def test_a_lost_imu_in_flight_terminates(free_instance, record_flight_time, tmp_path):
    wall0 = time.perf_counter()
    st = flight(free_instance, tmp_path, params={"SYS_FAILURE_EN": 1})
    g = st.gcs
    try:
        hover_s = g.arm_and_take_off()
        g.fly_until(hover_s + 1.0)
        lost_at = g.now_s
        g.inject(M.FAILURE_UNIT_SENSOR_GYRO, INJECT_OFF)
        g.until(lambda: not g.armed, 10, "the termination")
        g.fly_until(g.now_s + 1.0)
        assert st.alive()
    finally:
        st.stop()
    record_flight_time("failsafe table: no IMU", time.perf_counter() - wall0, st.instance)
    (path,) = st.ulogs()
    log = FlightLog(path)
    off = clock_offset_s(st, log)
    said = log.said("Attitude invalid: IMU: no data for", lost_at + off)
    assert said and said[0] < lost_at + off + 1.0, log.messages
    assert log.said("Failsafe (attitude invalid): terminating", lost_at + off), log.messages
    assert log.arming_state[-1] == 1
    after = log.motor_t_s > said[0] + 0.05
    assert after.any() and np.all(np.isnan(log.motors[after]) | (log.motors[after] == 0.0))
    assert "Traceback" not in st.output("autopilot")


# -- flight 5: motion capture wrong, then garbage, then no position and no height -----------------------------

VIO = M.FAILURE_UNIT_SENSOR_VIO
WRONG_AT_S, VIO_OK_AT_S, GARBAGE_AT_S, ALL_OFF_AT_S = 1.0, 4.0, 7.0, 12.0  # after the hover (vehicle time)


def test_motion_capture_wrong_then_garbage_then_no_position_and_no_height(free_instance, record_flight_time,
                                                                         tmp_path):
    wall0 = time.perf_counter()
    st = flight(free_instance, tmp_path, params={"SYS_FAILURE_EN": 1})
    g = st.gcs
    try:
        hover_s = g.arm_and_take_off()
        for at_s, unit, kind in ((WRONG_AT_S, VIO, M.FAILURE_TYPE_WRONG), (VIO_OK_AT_S, VIO, INJECT_OK),
                                 (GARBAGE_AT_S, VIO, M.FAILURE_TYPE_GARBAGE)):
            g.fly_until(hover_s + at_s)
            g.inject(unit, kind)
        g.fly_until(hover_s + ALL_OFF_AT_S)
        for unit in (VIO, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_UNIT_SENSOR_BARO):
            g.inject(unit, INJECT_OFF)
        g.until(lambda: not g.armed, 60, "the open-loop landing and disarm")
        g.fly_until(g.now_s + 0.5)
        assert st.alive()
    finally:
        st.stop()
    record_flight_time("failsafe table: mocap, no height", time.perf_counter() - wall0, st.instance)
    (path,) = st.ulogs()
    log, truth = FlightLog(path), st.truth()
    off = clock_offset_s(st, log)
    h = hover_s + off  # the hover, in ULog time
    # motion capture jumps 0.5 m north: rejected by the gate, reset onto after 1 s; the estimate moves, the vehicle not
    t0, t1 = h + WRONG_AT_S, h + VIO_OK_AT_S
    reset = log.said("EKF ev_pos: position reset", t0, t1)
    assert reset and reset[0] - t0 > 0.8, (reset, log.messages)
    before = log.pos_ned_m[np.searchsorted(log.pos_t_s, t0 - 0.1)]
    after = log.pos_ned_m[np.searchsorted(log.pos_t_s, t1 - 0.1)]
    dist, tilt = truth_window(truth, t0, t1)
    print(f"mocap wrong: reset {reset[0] - t0:.2f} s after the jump, estimate moved {after[0] - before[0]:.3f} m "
          f"north, the vehicle {dist:.3f} m, tilt {tilt:.1f} deg")
    assert after[0] - before[0] > 0.45 and dist < 0.1 and tilt < 3.0
    assert log.nav_between(t0, h + GARBAGE_AT_S) == {NAV["LOITER"]}
    # motion capture garbage: never fused, fusion stops after 1 s, GPS takes over, the hover holds
    t0, t1 = h + GARBAGE_AT_S, h + ALL_OFF_AT_S
    said = [x for t, x in log.messages if t0 <= t < t1]
    assert "EKF ev_pos fusion stopped: fusion failing: innovation rejected for 1.0 s" in said, said
    assert "EKF gnss_pos fusion started" in said and not [x for x in said if "reset" in x], said
    assert not [x for x in said if x.startswith(FAILSAFE_TEXTS)], said
    dist, tilt = truth_window(truth, t0, t1)
    print(f"mocap garbage: worst distance {dist:.3f} m, tilt {tilt:.1f} deg")
    assert log.nav_between(t0, t1) == {NAV["LOITER"]} and dist < 0.3 and tilt < 5.0
    # no position and no height: Descend open loop (level, thrust below the hover's), landed from the IMU,
    # the arm held where it was
    t0 = h + ALL_OFF_AT_S
    d_at = log.status_t_s[np.argmax(log.nav_state == NAV["DESCEND"])]
    assert NAV["DESCEND"] in set(log.nav_state.tolist()) and d_at > t0, log.messages[-8:]
    assert log.said("Navigation failure: ", t0, d_at + 0.1), log.messages
    assert log.said("Landing detected", d_at) and log.said("Disarmed after landing", d_at)
    assert log.arming_state[-1] == 1
    hover_thrust = np.nanmean(log.motors[(log.motor_t_s > t0 - 3.0) & (log.motor_t_s < t0)])
    landed_at = log.said("Landing detected", d_at)[0]
    descend_thrust = np.nanmean(log.motors[(log.motor_t_s > d_at + 0.5) & (log.motor_t_s < landed_at - 0.5)])
    _, tilt = truth_window(truth, d_at, log.t1_s)
    sel = (truth["t_s"] >= d_at) & (truth["t_s"] < log.t1_s)
    joint_moved = float(np.abs(truth["q_rad"][sel] - truth["q_rad"][sel][0]).max())
    i = np.argmin(np.abs(truth["t_s"] - log.t1_s))
    print(f"open-loop descend: mean motor command {descend_thrust:.3f} (hover {hover_thrust:.3f}), worst tilt "
          f"{tilt:.1f} deg, joints moved {joint_moved:.3f} rad, landed {landed_at - d_at:.1f} s after")
    assert descend_thrust < hover_thrust and tilt < 5.0 and log.max_tilt_deg(d_at, log.t1_s) < 5.0
    assert joint_moved < 0.1
    assert truth["pos_ned_m"][i, 2] > truth["pos_ned_m"][0, 2] - 0.1  # on the ground
    assert "Traceback" not in st.output("autopilot")
