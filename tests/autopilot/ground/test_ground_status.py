"""Honest status through the ground links: SYS_STATUS bits from what the sensors really do,
ESTIMATOR_STATUS from the estimator's own flags, accuracies and innovation test ratios, attitude
without position aiding, and the missing aid named (in-process vehicle, fake sensor clock)."""

from __future__ import annotations

import math

import pytest

from mavlink_dialect import mavlink as M

from autopilot.kinematics import quat_to_euler_zyx
from sitl.sensors import SensorConfig

GPS, VISION = M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
AHRS, PREARM = M.MAV_SYS_STATUS_AHRS, M.MAV_SYS_STATUS_PREARM_CHECK
IMU = M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
MISSING = "no motion capture (ODOMETRY) received: use --aid gps or send ODOMETRY"


def bits(s, bit) -> tuple[bool, bool, bool]:
    return (bool(s.onboard_control_sensors_present & bit), bool(s.onboard_control_sensors_enabled & bit),
            bool(s.onboard_control_sensors_health & bit))


def test_without_motion_capture_attitude_is_published_and_the_missing_aid_named(make_sim):
    # Given the default aid (motion capture) and a plant that sends none (PX4's jMAVSim, say)
    sim = make_sim("ground", sensors=SensorConfig(mocap_enabled=False))
    mark = sim.mark()
    sim.fly(2.0)
    # Then the attitude from IMU + magnetometer is published, level and on the true heading
    att = sim.replies("ATTITUDE", mark)
    assert len(att) > 100
    yaw, pitch, roll = quat_to_euler_zyx(sim.truth.q_wxyz)
    a = att[-1]
    assert abs(a.roll - roll) < math.radians(1) and abs(a.pitch - pitch) < math.radians(1)
    assert abs(math.remainder(a.yaw - yaw, 2 * math.pi)) < math.radians(3)
    # but no position
    assert not sim.replies("LOCAL_POSITION_NED", mark) and not sim.replies("GLOBAL_POSITION_INT", mark)
    # And SYS_STATUS says: IMU and GPS present and healthy (a 3D fix), no vision, attitude fine, not armable
    s = sim.last("SYS_STATUS")
    assert bits(s, IMU) == (True, True, True) and bits(s, GPS) == (True, True, True)
    assert bits(s, VISION) == (False, False, False)
    assert bits(s, AHRS) == (True, True, True) and bits(s, PREARM) == (True, True, False)
    # And ESTIMATOR_STATUS: attitude only, in constant-position mode
    e = sim.last("ESTIMATOR_STATUS")
    assert e.flags == M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_CONST_POS_MODE
    # And a STATUSTEXT names the missing aid, and arming is refused with the same reason
    assert f"Preflight Fail: {MISSING}" in [t for t in sim.texts(mark)]
    ack = sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    sim.fly(0.05)
    assert f"Arming denied: {MISSING}" in sim.texts(mark)


def test_with_motion_capture_vision_is_healthy_and_estimator_status_is_the_estimators(ground_sim):
    sim = ground_sim
    sim.fly(1.1)
    s = sim.last("SYS_STATUS")
    assert bits(s, VISION) == (True, True, True) and bits(s, PREARM) == (True, True, True)
    e = sim.last("ESTIMATOR_STATUS")
    want = (M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_HORIZ | M.ESTIMATOR_VELOCITY_VERT | M.ESTIMATOR_POS_HORIZ_REL
            | M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_POS_VERT_ABS | M.ESTIMATOR_PRED_POS_HORIZ_REL
            | M.ESTIMATOR_PRED_POS_HORIZ_ABS)
    assert e.flags == want
    h = sim.core.estimator_health()
    # accuracies are the covariance's, not constants: motion capture gives sub-millimetre
    assert e.pos_horiz_accuracy == pytest.approx(h.pos_horiz_accuracy_m, rel=0.2) and e.pos_horiz_accuracy < 0.002
    assert 0 < e.pos_horiz_ratio < 1 and 0 < e.mag_ratio < 1  # innovations inside their gates


def test_a_wrong_then_lost_motion_capture_shows_in_ratios_flags_and_health(ground_sim):
    sim = ground_sim
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS, 10_000)  # every 10 ms
    before = sim.pos
    # When motion capture reports 0.5 m off (a wrong marker)
    ack = sim.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_WRONG, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    mark = sim.mark()
    sim.fly(0.9)
    # Then the position test ratio leaves its gate and the jump is not fused: the estimate stays put
    ratios = [m.pos_horiz_ratio for m in sim.replies("ESTIMATOR_STATUS", mark)]
    assert ratios[5] > 100 and min(ratios[5:]) > 1  # (falling as the unaided covariance grows)
    assert math.dist(sim.pos, before) < 0.05  # dead reckoning, far from the 0.5 m jump
    assert "ev_pos" in sim.core.estimator_health().rejected
    # ... until the rejected samples have agreed with each other for EKF2's 1 s: then it is a consistent
    # new source, and the estimate is reset onto it (said so), the ratio back inside the gate
    sim.fly(0.4)
    assert sim.pos[0] - before[0] == pytest.approx(0.5, abs=0.02)
    assert any(t.startswith("EKF ev_pos: position reset") for t in sim.texts(mark))
    assert sim.last("ESTIMATOR_STATUS").pos_horiz_ratio < 1
    assert sim.core.estimator_health().pos_reset_counter == 1
    # And when it stops altogether, vision goes unhealthy within 0.6 s and GPS takes over the position
    mark = sim.mark()
    sim.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_OFF, 0)
    sim.fly(0.8)
    assert bits(sim.last("SYS_STATUS"), VISION) == (True, True, False)
    h = sim.core.estimator_health()
    assert "gnss_pos" in h.aiding and "ev_pos" not in h.aiding and h.position_valid
    assert "EKF gnss_pos fusion started" in sim.texts(mark)
    # ... and with GPS gone as well, after PX4's 5 s without aiding the position is no longer valid
    acc_before = sim.core.estimator_health().pos_horiz_accuracy_m
    sim.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF, 0)
    sim.fly(6.0)
    e = sim.last("ESTIMATOR_STATUS")
    assert not e.flags & M.ESTIMATOR_POS_HORIZ_REL and e.flags & M.ESTIMATOR_ATTITUDE
    print(f"\nhorizontal accuracy {acc_before:.3f} m with GPS, {e.pos_horiz_accuracy:.3f} m 6 s after it went")
    assert e.pos_horiz_accuracy > 3 * acc_before
    assert bits(sim.last("SYS_STATUS"), PREARM)[2] is False
    assert "position aid lost" in sim.core.estimator_health().problem


def test_gps_health_follows_the_fix_not_the_estimate(ground_sim):
    sim = ground_sim
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    assert bits(sim.last("SYS_STATUS"), GPS) == (True, True, True)
    sim.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF, 0)
    sim.fly(1.0)
    assert bits(sim.last("SYS_STATUS"), GPS) == (True, True, False)
    assert sim.core.state_valid  # motion capture keeps the estimate
    sim.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OK, 0)
    sim.fly(0.5)
    assert bits(sim.last("SYS_STATUS"), GPS) == (True, True, True)


def test_gps_aiding_reports_gps_ratios_and_decimetre_accuracy(make_sim):
    sim = make_sim("ground", overrides={"EST_AID": 1})
    sim.fly(3.0)
    e = sim.last("ESTIMATOR_STATUS")
    assert e.flags & M.ESTIMATOR_POS_HORIZ_REL and e.flags & M.ESTIMATOR_POS_VERT_ABS
    assert 0 < e.vel_ratio < 1 and 0 < e.pos_horiz_ratio < 1 and 0 < e.pos_vert_ratio < 1
    assert 0.05 < e.pos_horiz_accuracy < 1.0  # GPS: decimetres, not mocap's millimetres
