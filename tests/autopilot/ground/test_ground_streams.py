"""Streams as PX4 sends them, per link, and data requests answered every time, through the ground
links of the in-process vehicle (fake sensor clock)."""

from __future__ import annotations

import pytest

from mavlink_dialect import mavlink as M


def test_set_message_interval_applies_to_the_link_it_came_on(ground_sim):
    sim = ground_sim
    # When MAVSDK's set_rate_imu(200) asks the API link for HIGHRES_IMU every 5 ms
    ack = sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU, 5000)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    # and QGC slows ATTITUDE on the GCS link to 2 Hz
    ack = sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 500_000, link="gcs")
    assert ack.result == M.MAV_RESULT_ACCEPTED
    t0 = sim.now_us + 100_000
    sim.fly(2.1)
    t1 = sim.now_us
    # Then the API link gets HIGHRES_IMU at 200 Hz (the links are serviced often enough) and ATTITUDE
    # still at PX4's onboard 100 Hz; the GCS link no HIGHRES_IMU and ATTITUDE at 2 Hz
    assert sim.rate_hz("HIGHRES_IMU", "api", t0, t1) == pytest.approx(200, rel=0.03)
    assert sim.rate_hz("ATTITUDE", "api", t0, t1) == pytest.approx(100, rel=0.03)
    assert sim.rate_hz("HIGHRES_IMU", "gcs", t0, t1) == 0
    assert sim.rate_hz("ATTITUDE", "gcs", t0, t1) == pytest.approx(2, abs=0.5)
    # And each HIGHRES_IMU is a new IMU sample with the accel and gyro fields marked updated
    imu = sim.replies("HIGHRES_IMU")[-20:]
    assert len({m.time_usec for m in imu}) == 20 and all(m.fields_updated & 0x3F == 0x3F for m in imu)
    assert imu[-1].zacc == pytest.approx(-9.8, abs=0.3) and imu[-1].abs_pressure > 900  # on the ground, 488 m AMSL
    # And GET_MESSAGE_INTERVAL reports what each link does
    mark = sim.send(sim.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU))
    sim.fly(0.03)
    assert sim.replies("MESSAGE_INTERVAL", mark)[0].interval_us == 5000
    mark = sim.send(sim.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU), "gcs")
    sim.fly(0.03)
    assert sim.replies("MESSAGE_INTERVAL", mark, "gcs")[0].interval_us == -1


def test_a_repeated_request_message_is_answered_every_time(ground_sim):
    sim = ground_sim
    # When the same client asks for AUTOPILOT_VERSION 10 times within a second (firmware_version.py
    # run 10 times in a row from the same system/component)
    mark = sim.mark()
    for _ in range(10):
        sim.send(sim.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        sim.fly(0.05)
    # Then each gets the message and an ACCEPTED ack
    assert len(sim.replies("AUTOPILOT_VERSION", mark)) == 10
    acks = [a for a in sim.replies("COMMAND_ACK", mark) if a.command == M.MAV_CMD_REQUEST_MESSAGE]
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED] * 10
    # And a message the link does not stream is sent on request too
    mark = sim.send(sim.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HIGHRES_IMU), "gcs")
    sim.fly(0.03)
    assert len(sim.replies("HIGHRES_IMU", mark, "gcs")) == 1


def test_onboard_link_streams_px4s_onboard_messages(ground_sim):
    sim = ground_sim
    t0 = sim.now_us
    sim.fly(2.0)
    t1 = sim.now_us
    expected = {"ODOMETRY": 30, "ATTITUDE_QUATERNION": 50, "GLOBAL_POSITION_INT": 50, "LOCAL_POSITION_NED": 30,
                "ALTITUDE": 10, "VFR_HUD": 10, "ATTITUDE_TARGET": 10, "POSITION_TARGET_LOCAL_NED": 10,
                "SERVO_OUTPUT_RAW": 10, "TIMESYNC": 10, "EXTENDED_SYS_STATE": 5, "SYS_STATUS": 5,
                "ESTIMATOR_STATUS": 1, "SCALED_PRESSURE": 1, "GPS_GLOBAL_ORIGIN": 1, "SYSTEM_TIME": 1}
    for name, hz in expected.items():
        assert sim.rate_hz(name, "api", t0, t1) == pytest.approx(hz, rel=0.1, abs=0.5), name
    assert sim.rate_hz("GPS_RAW_INT", "api", t0, t1) == pytest.approx(10, abs=1)  # unlimited: each 10 Hz fix once
    odo = sim.last("ODOMETRY")
    assert odo.frame_id == M.MAV_FRAME_LOCAL_NED and odo.child_frame_id == M.MAV_FRAME_BODY_FRD
    assert odo.pose_covariance[0] < 1e-4  # motion capture: millimetres
    assert sim.last("SERVO_OUTPUT_RAW").servo1_raw == 1000  # disarmed: rotors at zero
