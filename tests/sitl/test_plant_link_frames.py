"""`PlantLink.sample_bytes` frame for frame against pymavlink: every message of a sensor step built
here by field name from the `PlantSample` (the mapping hil.py's docstring gives), packed by the
Codec (pymavlink's own packing), must be the plant's bytes exactly. The plant packs positionally
through SimFrames for speed; this pins every field to its name."""

from __future__ import annotations

import math

from mavlink_dialect import Codec, mavlink
from sitl.hil import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    HIL_TIME_ORIGIN_US,
    SIM_COMPONENT_ID,
    PlantLink,
)
from sitl.plant import Plant
from sitl.sensors import ned_to_lat_lon

M = mavlink
NAN = math.nan
GPS_EPOCH_US = 1_700_000_000_000_000


def _reference_frames(ref: Codec, s, home) -> bytes:
    """The step's frames as pymavlink builds them from keyword fields, in the plant's order."""
    t = s.time_us + HIL_TIME_ORIGIN_US
    out = []
    if s.mocap is not None:
        p, q = s.mocap.pos_ned_m, s.mocap.q_wxyz
        cov = [1e-6 if i in (0, 6, 11) else (7.6e-5 if i in (15, 18, 20) else 0.0) for i in range(21)]
        out.append(M.MAVLink_odometry_message(
            time_usec=t, frame_id=M.MAV_FRAME_LOCAL_NED, child_frame_id=M.MAV_FRAME_BODY_FRD, x=p[0], y=p[1], z=p[2],
            q=q, vx=NAN, vy=NAN, vz=NAN, rollspeed=NAN, pitchspeed=NAN, yawspeed=NAN, pose_covariance=cov,
            velocity_covariance=[NAN] + [0.0] * 20, reset_counter=0, estimator_type=M.MAV_ESTIMATOR_TYPE_MOCAP,
            quality=100))
    if s.gps is not None:
        g = s.gps
        vn, ve, vd = g.vel_ned_m_s
        speed = math.hypot(vn, ve)
        out.append(M.MAVLink_hil_gps_message(
            time_usec=GPS_EPOCH_US + s.time_us, fix_type=3, lat=round(g.lat_deg * 1e7), lon=round(g.lon_deg * 1e7),
            alt=round(g.alt_msl_m * 1000), eph=100, epv=150, vel=round(speed * 100), vn=round(vn * 100),
            ve=round(ve * 100), vd=round(vd * 100),
            cog=round(math.degrees(math.atan2(ve, vn)) * 100) % 36000 if speed > 0.05 else 65535,
            satellites_visible=10, id=0, yaw=0))
    if s.joints is not None:
        out.append(M.MAVLink_arm_joint_state_message(
            time_usec=t, joint_count=2, position=[*s.joints.q_rad, NAN, NAN],
            velocity=[*s.joints.qdot_rad_s, NAN, NAN], effort=[NAN] * 4))
    tr = s.truth
    lat, lon = ned_to_lat_lon(tr.pos_ned_m[0], tr.pos_ned_m[1], home[0], home[1])
    v = tr.vel_ned_m_s
    speed = round(math.sqrt(sum(x * x for x in v)) * 100)
    out.append(M.MAVLink_hil_state_quaternion_message(
        time_usec=t, attitude_quaternion=tr.q_wxyz, rollspeed=tr.omega_frd_rad_s[0],
        pitchspeed=tr.omega_frd_rad_s[1], yawspeed=tr.omega_frd_rad_s[2], lat=round(lat * 1e7), lon=round(lon * 1e7),
        alt=round((home[2] - tr.pos_ned_m[2]) * 1000), vx=round(v[0] * 100), vy=round(v[1] * 100),
        vz=round(v[2] * 100), ind_airspeed=speed, true_airspeed=speed, xacc=round(tr.accel_ned_m_s2[0] * 1000),
        yacc=round(tr.accel_ned_m_s2[1] * 1000), zacc=round(tr.accel_ned_m_s2[2] * 1000)))
    out.append(M.MAVLink_sim_ground_truth_message(
        time_usec=t, position=tr.pos_ned_m, velocity=tr.vel_ned_m_s, acceleration=tr.accel_ned_m_s2, q=tr.q_wxyz,
        angular_velocity=tr.omega_frd_rad_s, joint_position=[*tr.q_rad, NAN, NAN],
        joint_velocity=[*tr.qdot_rad_s, NAN, NAN]))
    mag = s.mag.mag_frd_gauss if s.mag is not None else (0.0, 0.0, 0.0)
    baro = s.baro
    out.append(M.MAVLink_hil_sensor_message(
        time_usec=t, xacc=s.imu.accel_frd_m_s2[0], yacc=s.imu.accel_frd_m_s2[1], zacc=s.imu.accel_frd_m_s2[2],
        xgyro=s.imu.gyro_frd_rad_s[0], ygyro=s.imu.gyro_frd_rad_s[1], zgyro=s.imu.gyro_frd_rad_s[2],
        xmag=mag[0], ymag=mag[1], zmag=mag[2], abs_pressure=baro.pressure_hpa if baro else 0.0, diff_pressure=0.0,
        pressure_alt=baro.pressure_alt_m if baro else 0.0, temperature=baro.temperature_degc if baro else 0.0,
        fields_updated=FIELDS_ACCEL | FIELDS_GYRO | (FIELDS_MAG if s.mag else 0) | (FIELDS_BARO if baro else 0), id=0))
    return b"".join(ref.pack(m) for m in out)


def test_every_frame_of_every_stream_is_pymavlinks_byte_for_byte():
    plant = Plant("realistic", seed=3)
    link = PlantLink(plant.servo_torque_max_nm, plant.step_us, gps_epoch_us=GPS_EPOCH_US)
    link.intervals_us[M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION] = 1  # both ground-truth streams every step
    link.intervals_us[M.MAVLINK_MSG_ID_SIM_GROUND_TRUTH] = 1
    ref = Codec(1, SIM_COMPONENT_ID)
    home = (plant.sensor_config.home_lat_deg, plant.sensor_config.home_lon_deg, plant.sensor_config.home_alt_m)
    rx, seen = Codec(2, 0), set()
    for k in range(120):  # every sensor's tick, GPS's (10 Hz) twice
        plant.apply((0.3 + 0.002 * k, 0.5, 0.4, 0.6), (0.2, -0.1))  # a tumbling vehicle: no value stays at zero
        s = plant.sample()
        data = link.sample_bytes(s)
        assert data == _reference_frames(ref, s, home), f"step {k}"
        seen |= {m.get_msgId() for m in rx.parse(data)}
        plant.advance()
    assert seen == {M.MAVLINK_MSG_ID_ODOMETRY, M.MAVLINK_MSG_ID_HIL_GPS, M.MAVLINK_MSG_ID_ARM_JOINT_STATE,
                    M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, M.MAVLINK_MSG_ID_SIM_GROUND_TRUTH,
                    M.MAVLINK_MSG_ID_HIL_SENSOR}
    assert link.codec.stats()["packets_sent"] == ref.stats()["packets_sent"]


def test_hil_state_quaternion_saturates_an_acceleration_beyond_int16():
    """A crash's impact (over 3.3 g) does not fit HIL_STATE_QUATERNION's int16 mm/s^2-like fields:
    it is sent at the field's limit, with the sign kept, and the step goes on."""
    plant = Plant("paper", seed=0)
    link = PlantLink(plant.servo_torque_max_nm, plant.step_us)
    link.intervals_us[M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION] = 1
    s = plant.sample()
    s = s._replace(truth=s.truth._replace(accel_ned_m_s2=(-80.0, 12.5, 400.0)))
    (hsq,) = [m for m in Codec(2, 0).parse(link.sample_bytes(s))
              if m.get_msgId() == M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION]
    assert (hsq.xacc, hsq.yacc, hsq.zacc) == (-32768, 12500, 32767)
