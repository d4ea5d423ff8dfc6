"""The README's failsafe table, row by row: each fault of the plant's fault timeline and each
MAV_CMD_INJECT_FAILURE unit, injected into a vehicle hovering 2 m up on motion capture (in-process
vehicle, real plant, fake sensor clock), and the reaction the table documents, judged from the
plant's truth (where the vehicle went, how it tilted) and what the ground station was told. Rows
already pinned elsewhere are named in the README next to their test."""

from __future__ import annotations

import math

import pytest
from mavlink_dialect import mavlink as M

from sitl.faults import Fault

AIRBORNE = {"when": "airborne"}
INJECT = M.MAV_CMD_INJECT_FAILURE


class Track:
    """Worst distance from the start (truth) and worst tilt (estimate) while flying."""

    def __init__(self, sim):
        self.start = sim.truth_pos
        self.dist = self.tilt_deg = 0.0

    def __call__(self, sim) -> None:
        self.dist = max(self.dist, math.dist(sim.truth_pos, self.start))
        st = sim.state
        if st is not None:
            self.tilt_deg = max(self.tilt_deg, math.degrees(max(abs(st.roll_rad), abs(st.pitch_rad))))


def hover_with(make_sim, faults=(), payload_kg: float = 0.0):
    sim = make_sim("ground", faults=list(faults), payload_kg=payload_kg)
    sim.fly(0.5)
    sim.takeoff()
    return sim, Track(sim), sim.mark()


def failsafe_texts(texts):
    return [t for t in texts if t.startswith(("Failsafe", "Attitude", "Navigation failure", "Arm servo"))]


# -- faults that the vehicle rides through: no failsafe, the hover holds ---------------------------


@pytest.mark.parametrize("fault, payload_kg, max_dist_m, max_tilt_deg", [
    (Fault("rotor_degradation", 3.0, rotor=2, efficiency=0.8, **AIRBORNE), 0.0, 0.3, 5.0),
    (Fault("mocap_delay", 3.0, delay_s=0.3, **AIRBORNE), 0.0, 0.3, 3.0),
    (Fault("gps_glitch", 3.0, offset_ned_m=(10.0, 0.0, 0.0), **AIRBORNE), 0.0, 0.1, 3.0),
    (Fault("wind_gust", 3.0, duration_s=1.0, force_ned_n=(5.0, 0.0, 0.0), **AIRBORNE), 0.0, 1.0, 30.0),
    (Fault("payload_drop", 3.0, **AIRBORNE), 0.1, 0.5, 5.0),
], ids=["rotor_degradation", "mocap_delay", "gps_glitch", "wind_gust", "payload_drop"])
def test_faults_the_vehicle_rides_through_raise_no_failsafe(make_sim, fault, payload_kg, max_dist_m, max_tilt_deg):
    sim, track, mark = hover_with(make_sim, [fault], payload_kg)
    sim.fly(5.0, hook=track)
    assert sim.armed and sim.nav == "LOITER"
    assert failsafe_texts(sim.texts(mark)) == []
    assert track.dist < max_dist_m and track.tilt_deg < max_tilt_deg, (track.dist, track.tilt_deg)


@pytest.mark.parametrize("unit", [M.FAILURE_UNIT_SENSOR_BARO, M.FAILURE_UNIT_SENSOR_MAG, M.FAILURE_UNIT_SENSOR_GPS],
                         ids=["baro", "mag", "gps"])
def test_a_standby_sensor_lost_on_motion_capture_changes_nothing(make_sim, unit):
    sim, track, mark = hover_with(make_sim)
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    assert sim.command(INJECT, unit, M.FAILURE_TYPE_OFF, 0).result == M.MAV_RESULT_ACCEPTED
    sim.fly(4.0, hook=track)
    assert sim.armed and sim.nav == "LOITER" and failsafe_texts(sim.texts(mark)) == []
    assert track.dist < 0.1


def test_a_motion_capture_dropout_hands_over_to_gps_and_back(make_sim):
    sim, track, mark = hover_with(make_sim, [Fault("mocap_dropout", 3.0, duration_s=3.0, **AIRBORNE)])
    sim.fly(10.0, hook=track)
    texts = sim.texts(mark)
    assert "EKF gnss_pos fusion started" in texts and "EKF gnss_pos fusion stopped: motion capture is back" in texts
    assert sim.armed and sim.nav == "LOITER" and failsafe_texts(texts) == []
    assert track.dist < 0.3


# -- faults that end the flight or the task ----------------------------------------------------------


def test_a_lost_rotor_tips_the_vehicle_and_the_failure_detector_stops_the_motors(make_sim):
    sim, track, mark = hover_with(make_sim, [Fault("rotor_loss", 3.0, rotor=2, **AIRBORNE)])
    sim.fly(5.0, hook=track)
    texts = sim.texts(mark)
    assert "Attitude failure detected: motors off" in texts and not sim.armed
    assert sim.core.step(sim.now_us).rotor_cmd == (0.0, 0.0, 0.0, 0.0)


def test_a_jammed_servo_is_found_when_its_joint_is_commanded(make_sim):
    sim, track, mark = hover_with(make_sim, [Fault("servo_failure", 3.0, joint=1, mode="locked", **AIRBORNE)])
    sim.fly(4.0)
    assert failsafe_texts(sim.texts(mark)) == []  # a jammed joint that is not asked to move is not seen
    assert sim.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.5, math.nan, 0, 0, 0, 0, 0).result == M.MAV_RESULT_ACCEPTED
    sim.fly(3.0, hook=track)
    texts = sim.texts(mark)
    assert any(t.startswith("Arm servo failure: arm joint 1 servo not following") for t in texts), texts
    assert sim.armed and sim.nav == "LOITER" and track.dist < 0.2  # COM_ACT_FAIL_ACT 0: a warning


def test_a_second_servo_failing_is_named_too_each_once(make_sim):
    # Given the elbow servo limp (reported), then the shoulder servo jammed while it is commanded
    sim, track, mark = hover_with(make_sim, [Fault("servo_failure", 2.0, joint=2, **AIRBORNE),
                                             Fault("servo_failure", 4.0, joint=1, mode="locked", **AIRBORNE)])
    sim.fly(4.0)
    assert sim.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.5, math.nan, 0, 0, 0, 0, 0).result == M.MAV_RESULT_ACCEPTED
    sim.fly(4.0, hook=track)
    # Then each servo is named once (the report kept only the first reason, and the failsafe said it once)
    said = [t for t in sim.texts(mark) if t.startswith("Arm servo failure: ")]
    assert [t.split(":")[1].strip() for t in said] == ["arm joint 2 servo not following",
                                                       "arm joint 1 servo not following"], said
    assert sim.armed and sim.nav == "LOITER" and track.dist < 0.3  # COM_ACT_FAIL_ACT 0: warnings


def test_com_act_fail_act_chooses_the_reaction_to_a_servo_failure(make_sim):
    sim = make_sim("ground", faults=[Fault("servo_failure", 3.0, joint=2, **AIRBORNE)],
                   overrides={"COM_ACT_FAIL_ACT": 2})
    sim.fly(0.5)
    sim.takeoff()
    mark = sim.mark()
    sim.fly(4.0)
    texts = sim.texts(mark)
    assert any(t.startswith("Arm servo failure: arm joint 2") for t in texts)
    assert "Failsafe activated: entering Hold for 5 seconds" in texts  # COM_FAIL_ACT_T, then land
    assert sim.fly(12.0, until=lambda: sim.nav == "LAND")


@pytest.mark.parametrize("unit", [M.FAILURE_UNIT_SENSOR_GYRO, M.FAILURE_UNIT_SENSOR_ACCEL], ids=["gyro", "accel"])
def test_a_lost_imu_in_flight_terminates(make_sim, unit):
    sim, track, mark = hover_with(make_sim)
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    sim.command(INJECT, unit, M.FAILURE_TYPE_OFF, 0)
    assert sim.fly(1.0, until=lambda: not sim.armed)
    texts = sim.texts(mark)
    assert any(t.startswith("Attitude invalid: IMU: no data for") for t in texts), texts
    assert "Failsafe (attitude invalid): terminating" in texts


# -- the battery (PX4 SITL's simulated pack, drained fast here) ---------------------------------------


def test_a_critical_battery_returns_with_com_low_bat_act_3(make_sim):
    sim = make_sim("ground", overrides={"SIM_BAT_DRAIN": 20.0, "SIM_BAT_MIN_PCT": 6.0, "COM_LOW_BAT_ACT": 3})
    sim.fly(0.5)
    sim.takeoff()
    mark = sim.mark()
    assert sim.fly(20.0, until=lambda: sim.nav == "RTL")
    texts = sim.texts(mark)
    low = next(i for i, t in enumerate(texts) if t.startswith("Battery low: "))
    crit = next(i for i, t in enumerate(texts) if t.startswith("Battery critical: "))
    assert low < crit and "Failsafe activated: entering Hold for 5 seconds" in texts[crit:]
    assert not any(t.startswith("Battery emergency") for t in texts)  # 6 % stays above BAT_EMERGEN_THR


def test_an_empty_battery_lands_and_refuses_arming(make_sim):
    sim = make_sim("ground", overrides={"SIM_BAT_DRAIN": 30.0, "SIM_BAT_MIN_PCT": 0.0, "COM_LOW_BAT_ACT": 3,
                                        "COM_FAIL_ACT_T": 0.0})
    sim.fly(0.5)
    sim.takeoff()
    mark = sim.mark()
    assert sim.fly(30.0, until=lambda: sim.nav == "LAND")  # critical: return; emergency: land, the worse
    texts = sim.texts(mark)
    assert any(t.startswith("Battery emergency: ") for t in texts), texts
    assert sim.fly(20.0, until=lambda: not sim.armed)
    ack = sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED and not sim.armed
    assert any(t.startswith("Arming denied: battery emergency: 0 % remaining") for t in sim.texts(mark))


def test_no_position_and_no_height_descends_open_loop_level_with_the_arm_held(make_sim):
    # Given a hover, when motion capture, GPS and the barometer all stop
    sim, track, mark = hover_with(make_sim)
    ground_d = sim.home[2]
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    for unit in (M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_UNIT_SENSOR_BARO):
        sim.command(INJECT, unit, M.FAILURE_TYPE_OFF, 0)
    assert sim.fly(8.0, until=lambda: sim.nav == "DESCEND")
    # Then PX4's Descend without a height: level, a thrust below the weight, landed from the IMU alone;
    # the arm servos hold the stowed pose all the way (an attitude setpoint has no body reference)
    assert sim.commander.modes["DESCEND"].open_loop
    worst_joint = [0.0]

    def hook(s):
        track(s)
        worst_joint[0] = max(worst_joint[0], *(abs(q) for q in s.core.bus.joints.q_rad))

    assert sim.fly(20.0, until=lambda: not sim.armed, hook=hook)
    texts = sim.texts(mark)
    assert "Landing detected" in texts and "Disarmed by landing" in texts
    assert abs(sim.truth_pos[2] - ground_d) < 0.1 and track.tilt_deg < 3.0
    assert worst_joint[0] < 0.1 and not any(t.startswith("Arm servo failure") for t in texts), (worst_joint, texts)
