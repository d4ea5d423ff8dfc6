"""The README's failsafe table end to end: the plant process (`python -m sitl.main --lockstep-max
--scenario` with a `[[faults]]` timeline) and the autopilot process (`python -m autopilot.main`) in
lockstep over TCP, MAV_CMD_INJECT_FAILURE and the other commands from pymavlink on the API link,
and each reaction judged as a user would in Flight Review: from the autopilot's ULog (nav_state and
arming in vehicle_status, tilt of vehicle_attitude, actuator_motors, the logged messages) and the
plant's flight record (where the vehicle really went). Six flights cover the rows, each fault
checked in its own time window:

- rides through: rotor degradation, motion-capture delay, GPS glitch, wind gust, payload drop,
  motion-capture dropout (GPS takes over and hands back), baro/mag/GPS off on motion capture;
- a servo limp (warning, the hover holds), then a rotor lost (motors off);
- no position source (Descend, land, disarm); on the ground, an injected motor or accelerometer
  failure refuses arming, and once the estimate has converged again the vehicle re-arms and hovers
  level; a lost IMU (terminate);
- motion capture wrong (a jump: rejected, reset onto after 1 s, the vehicle stays), then garbage
  (never fused, GPS takes over), then no position and no height (open-loop Descend, the arm held);
- a servo jammed (seen once its joint is commanded), the geofence from POSCTL (hold), RC loss in
  POSCTL, offboard loss (hold), data-link loss (hold, return, regained), the battery drained
  through low, critical and emergency (land, no arming after).
"""

from __future__ import annotations

import time
from contextlib import contextmanager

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


@contextmanager
def flown(st: Stack, record_flight_time, name: str):
    """The body of a flight: the stack stopped however it ends; its wall time (from the stack's
    making) recorded when the body passes."""
    try:
        yield
    finally:
        st.stop()
    record_flight_time(name, time.perf_counter() - st.wall0, st.instance)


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
    st = flight(free_instance, tmp_path, faults=[dict(f, when=AIRBORNE) for _, f, *_ in RIDE_THROUGH],
                payload_kg=0.1, params={"SYS_FAILURE_EN": 1})
    g = st.gcs
    with flown(st, record_flight_time, "failsafe table: ride-through"):
        hover_s = g.arm_and_take_off()
        g.fly_until(hover_s + STANDBY_OFF_AT_S)
        for unit in (M.FAILURE_UNIT_SENSOR_BARO, M.FAILURE_UNIT_SENSOR_MAG, M.FAILURE_UNIT_SENSOR_GPS):
            g.inject(unit, INJECT_OFF)
        g.fly_until(hover_s + END_AT_S)
        assert g.armed and st.alive()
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
    faults = [{"kind": "servo_failure", "time_s": SERVO_LIMP_AT_S, "joint": 2, "mode": "limp", "when": AIRBORNE},
              {"kind": "rotor_loss", "time_s": ROTOR_LOSS_AT_S, "rotor": 2, "when": AIRBORNE}]
    st = flight(free_instance, tmp_path, faults=faults)
    g = st.gcs
    with flown(st, record_flight_time, "failsafe table: servos, rotor"):
        g.arm_and_take_off()
        g.until(lambda: not g.armed, 40, "the disarm after the rotor loss")
        g.fly_until(g.now_s + 1.0)
        assert st.alive()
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
    st = flight(free_instance, tmp_path, params={"SYS_FAILURE_EN": 1})
    g = st.gcs
    ack = {}
    with flown(st, record_flight_time, "failsafe table: no position"):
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
    path, path2 = st.ulogs()  # the landing without a position, the re-flight
    log, truth = FlightLog(path), st.truth()
    # Descend after EST_NOAID_TOUT, then landed and disarmed, level all the way, where it was
    off = clock_offset_s(st, log)
    d_at = log.status_t_s[np.argmax(log.nav_state == NAV["DESCEND"])]
    assert NAV["DESCEND"] in set(log.nav_state.tolist()) and d_at > nav_fail_at + off
    assert log.said("Navigation failure: position aid lost", nav_fail_at + off, d_at + 0.1), log.messages
    assert log.said("Landing detected", d_at) and log.said("Disarmed by landing", d_at)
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
    st = flight(free_instance, tmp_path, params={"SYS_FAILURE_EN": 1})
    g = st.gcs
    with flown(st, record_flight_time, "failsafe table: no IMU"):
        hover_s = g.arm_and_take_off()
        g.fly_until(hover_s + 1.0)
        lost_at = g.now_s
        g.inject(M.FAILURE_UNIT_SENSOR_GYRO, INJECT_OFF)
        g.until(lambda: not g.armed, 10, "the termination")
        g.fly_until(g.now_s + 1.0)
        assert st.alive()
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
    st = flight(free_instance, tmp_path, params={"SYS_FAILURE_EN": 1})
    g = st.gcs
    with flown(st, record_flight_time, "failsafe table: mocap, no height"):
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
    assert log.said("Landing detected", d_at) and log.said("Disarmed by landing", d_at)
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
    in_descend = (log.pos_t_s > d_at) & (log.pos_t_s < landed_at)
    assert in_descend.any() and not log.z_valid[in_descend].any()  # no height: open loop all the way down
    assert truth["pos_ned_m"][i, 2] > truth["pos_ned_m"][0, 2] - 0.1  # on the ground
    assert "Traceback" not in st.output("autopilot")


# -- flight 6: a jammed servo, then the links (RC with a geofence, offboard, data link), then the battery ---------

JAM_AT_S = 1.0  # after airborne: joint 1's servo locks where it is
LINK_PARAMS = {"NAV_RCL_ACT": 1, "NAV_DLL_ACT": 2, "COM_DL_LOSS_T": 5.0, "COM_FAIL_ACT_T": 1.0, "COM_LOW_BAT_ACT": 3,
               "SIM_BAT_MIN_PCT": 0.0, "GF_MAX_HOR_DIST": 1.5, "GF_ACTION": 2, "GF_PREDICT": 1}
POSCTL, OFFBOARD, LOITER = (3, 0), (6, 0), (4, 3)  # PX4's custom main / sub modes
POSITION_MASK = 0b0000_1111_1111_1000  # SET_POSITION_TARGET_LOCAL_NED: position only
DL_LOSS_S, OF_LOSS_S, RC_LOSS_S = 5.0, 2.0, 0.5  # COM_DL_LOSS_T (its minimum), COM_OF_LOSS_T, COM_RC_LOSS_T (default)


def manual(g, pitch: int):
    """MANUAL_CONTROL with the throttle centred (POSCTL holds the height) and pitch forward (north at yaw 0)."""
    return M.MAVLink_manual_control_message(g.sysid, pitch, 0, 500, 0, 0)


def test_a_jammed_servo_then_rc_geofence_offboard_data_link_and_battery(free_instance, record_flight_time,
                                                                         tmp_path):
    st = flight(free_instance, tmp_path, params=LINK_PARAMS,
                faults=[{"kind": "servo_failure", "time_s": JAM_AT_S, "joint": 1, "mode": "locked", "when": AIRBORNE}])
    g = st.gcs
    at = {}  # vehicle (ground-station) time of each step
    with flown(st, record_flight_time, "failsafe table: servo, links, battery"):
        hover_s = g.arm_and_take_off()
        # the loss timeouts in simulated seconds (the process scaled them by its --speed-factor at start)
        g.param_set("COM_DL_LOSS_T", DL_LOSS_S)
        g.param_set("COM_OF_LOSS_T", OF_LOSS_S)
        g.param_set("COM_RC_LOSS_T", RC_LOSS_S)  # this ground station streams its sticks on the vehicle's clock
        g.fly_until(hover_s + 1.0)
        at["actuator"] = g.now_s  # joint 1 commanded: its jammed servo does not follow
        assert g.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.5, float("nan"), 0, 0, 0, 0, 0) == M.MAV_RESULT_ACCEPTED
        g.fly_until(at["actuator"] + 3.0)
        # RC: the sticks in POSCTL push north into the fence (hold), then POSCTL again and the sticks stop
        g.streams["manual"] = manual(g, 0)
        g.fly_until(g.now_s + 0.3)
        assert g.set_mode(*POSCTL) == M.MAV_RESULT_ACCEPTED
        g.until(lambda: g.mode == POSCTL, 10, "POSCTL")
        at["posctl"] = g.now_s
        g.streams["manual"] = manual(g, 300)
        g.until(lambda: g.mode == LOITER, 30, "the geofence hold")
        at["fence"] = g.now_s
        g.streams["manual"] = manual(g, 0)
        g.fly_until(g.now_s + 2.0)
        assert g.set_mode(*POSCTL) == M.MAV_RESULT_ACCEPTED
        g.until(lambda: g.mode == POSCTL, 10, "POSCTL again")
        g.fly_until(g.now_s + 1.0)
        at["rc_stop"] = g.now_s
        del g.streams["manual"]
        g.until(lambda: g.mode == LOITER, 10, "the RC-loss hold")
        g.fly_until(g.now_s + 1.0)
        # offboard: a position setpoint stream back above home (inside the fence), then it stops
        p = g.last["LOCAL_POSITION_NED"]
        g.streams["offboard"] = M.MAVLink_set_position_target_local_ned_message(
            0, g.sysid, 1, M.MAV_FRAME_LOCAL_NED, POSITION_MASK, 0.0, 0.0, p.z, 0, 0, 0, 0, 0, 0, 0, 0)
        g.fly_until(g.now_s + 0.3)
        assert g.set_mode(*OFFBOARD) == M.MAV_RESULT_ACCEPTED
        g.until(lambda: g.mode == OFFBOARD, 10, "OFFBOARD")
        g.fly_until(g.now_s + 1.5)
        at["offboard_stop"] = g.now_s
        del g.streams["offboard"]
        g.until(lambda: g.mode == LOITER, 10, "the offboard-loss hold")
        # data link: the ground station goes silent (NAV_DLL_ACT 2: hold COM_FAIL_ACT_T, then return), comes back
        at["dl_stop"] = g.now_s
        g.heartbeats = False
        g.until(lambda: g.mode == (4, 5), 30, "the data-link-loss return")
        g.heartbeats = True
        g.until(lambda: any(x == "Data link regained" for _, x in g.texts), 10, "the data link regained")
        assert g.set_mode(*LOITER) == M.MAV_RESULT_ACCEPTED
        g.until(lambda: g.mode == LOITER, 10, "LOITER")
        g.fly_until(g.now_s + 1.0)
        # the battery: the simulated pack drained to 10 % at once (SIM_BAT_DRAIN), then on through critical and
        # emergency (COM_LOW_BAT_ACT 3: return at critical, land at emergency), landed; no arming after
        at["battery"] = g.now_s
        g.param_set("SIM_BAT_DRAIN", g.now_s / 0.9)
        g.until(lambda: not g.armed, 40, "the battery landing")
        g.fly_until(g.now_s + 0.5)
        mark = len(g.texts)
        arm_ack = g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        g.fly_until(g.now_s + 0.3)
        arm_texts = [x for _, x in g.texts[mark:]]
        at["end"] = g.now_s
        assert st.alive()
    (path,) = st.ulogs()
    log, truth = FlightLog(path), st.truth()
    off = clock_offset_s(st, log)
    u = {k: v + off for k, v in at.items()}  # in ULog time
    said = [(t, x) for t, x in log.messages]

    def first(prefix: str, t0_s: float, t1_s: float = np.inf) -> float:
        ts = log.said(prefix, t0_s, t1_s)
        assert ts, (prefix, t0_s, t1_s, said)
        return ts[0]

    def nav_at(t_s: float) -> int:
        return int(log.nav_state[max(np.searchsorted(log.status_t_s, t_s, side="right") - 1, 0)])  # the last <= t

    # the jammed servo: not seen until its joint is commanded, then as a limp one (COM_ACT_FAIL_ACT 0: a warning)
    assert not log.said("Arm servo failure", -np.inf, u["actuator"])
    jam = first("Arm servo failure: arm joint 1 servo not following", u["actuator"], u["actuator"] + 3.0)
    sel = (truth["t_s"] >= u["actuator"]) & (truth["t_s"] < u["actuator"] + 3.0)
    joint1_moved = float(np.ptp(truth["q_rad"][sel, 0]))
    dist, tilt = truth_window(truth, u["actuator"], u["actuator"] + 3.0)
    print(f"jammed servo: said {jam - u['actuator']:.2f} s after the command, joint 1 moved {joint1_moved:.3f} rad, "
          f"the body {dist:.3f} m, tilt {tilt:.1f} deg")
    assert joint1_moved < 0.02 and dist < 0.2 and log.nav_between(u["actuator"], u["actuator"] + 3.0) == {NAV["LOITER"]}
    # geofence (GF_ACTION 2): POSCTL pushed out, hold
    fence = first("Geofence violation: more than GF_MAX_HOR_DIST", u["posctl"])
    assert log.said("Failsafe (geofence): holding position", fence, fence + 0.1)
    assert nav_at(fence - 0.2) == NAV["POSCTL"] and nav_at(fence + 0.1) == NAV["LOITER"]
    sel = (log.pos_t_s > fence) & (log.pos_t_s < u["rc_stop"])
    stopped = np.hypot(*log.pos_ned_m[sel][-1, :2])
    print(f"geofence: hold at {np.hypot(*log.pos_ned_m[np.searchsorted(log.pos_t_s, fence), :2]):.2f} m from home, "
          f"stopped at {stopped:.2f} m (GF_MAX_HOR_DIST {LINK_PARAMS['GF_MAX_HOR_DIST']} m, GF_PREDICT 1)")
    assert stopped < LINK_PARAMS["GF_MAX_HOR_DIST"] + 0.5  # the predicted hold stops at the fence (0.5 m margin)
    # RC loss in POSCTL (NAV_RCL_ACT 1): hold, COM_RC_LOSS_T after the last MANUAL_CONTROL
    rc = first("Manual control lost", u["rc_stop"], u["offboard_stop"])
    assert log.said("Failsafe (manual control loss): holding position", rc, rc + 0.1)
    assert nav_at(rc - 0.1) == NAV["POSCTL"] and nav_at(rc + 0.1) == NAV["LOITER"] and rc - u["rc_stop"] < 2.0
    # offboard loss (COM_OBL_RC_ACT 0): hold, COM_OF_LOSS_T after the last setpoint
    ob = first("Offboard signal lost", u["offboard_stop"], u["dl_stop"] + 0.1)
    assert log.said("Failsafe (offboard loss): holding position", ob, ob + 0.1)
    assert nav_at(ob - 0.1) == NAV["OFFBOARD"] and nav_at(ob + 0.1) == NAV["LOITER"]
    # data-link loss (NAV_DLL_ACT 2): COM_DL_LOSS_T after the last heartbeat, hold COM_FAIL_ACT_T, return; regained
    dl = first("Data link lost", u["dl_stop"], u["battery"])
    assert log.said("Failsafe activated: entering Hold for 1 seconds", dl, dl + 0.1)
    ret = first("Failsafe (data link loss): returning", dl)
    assert first("Data link regained", ret) < u["battery"] and nav_at(ret + 0.1) == NAV["RTL"]
    print(f"losses: RC {rc - u['rc_stop']:.2f} s, offboard {ob - u['offboard_stop']:.2f} s, data link "
          f"{dl - u['dl_stop']:.2f} s after the stream stopped (COM_RC_LOSS_T {RC_LOSS_S}, COM_OF_LOSS_T {OF_LOSS_S}, "
          f"COM_DL_LOSS_T {DL_LOSS_S}); the return {ret - dl:.2f} s after the loss")
    assert OF_LOSS_S - 0.5 < ob - u["offboard_stop"] < OF_LOSS_S + 1.0
    assert DL_LOSS_S - 1.5 < dl - u["dl_stop"] < DL_LOSS_S + 1.5 and 0.9 < ret - dl < 1.2
    # the battery (COM_LOW_BAT_ACT 3): low (a warning), critical (hold, return), emergency (land); landed, no arming
    low = first("Battery low: ", u["battery"])
    crit = first("Battery critical: ", low)
    emer = first("Battery emergency: ", crit)
    assert log.said("Failsafe activated: entering Hold", crit, crit + 0.1)
    assert log.said("Failsafe (battery emergency): landing", emer) and NAV["LAND"] in log.nav_between(emer, u["end"])
    assert log.said("Landing detected", emer) and log.arming_state[-1] == 1
    assert arm_ack in (M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_DENIED), arm_ack
    assert any("battery emergency" in x for x in arm_texts), arm_texts
    i = np.argmin(np.abs(truth["t_s"] - log.t1_s))
    print(f"battery: low, critical {crit - low:.1f} s, emergency {emer - low:.1f} s later; landed; arming: {arm_texts}")
    assert truth["pos_ned_m"][i, 2] > truth["pos_ned_m"][0, 2] - 0.1  # on the ground
    _, tilt = truth_window(truth, u["actuator"], log.t1_s)
    assert tilt < 30.0, tilt
    assert "Traceback" not in st.output("autopilot")
