"""Behaviour of the estimation laws (AttitudeFilter, AxisKalman) and the estimator shells.

Pinned: the attitude filter learns a constant gyro bias and filters mocap noise; the error angle
convention (body axes, estimate -> reference); the per-axis position filter tracks a constant
acceleration from noisy positions; EST_AID = 0 (mocap) converges on a static hover; EST_AID = 1
(GPS + baro + mag) initialises from the first fix (local origin), gravity and the magnetometer
(true heading, declination included); TruthSource passes ground truth through.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation.estimator import G_M_S2, MAG_NED_REF_GAUSS, Estimator, TruthSource
from autopilot.estimation.filters import AttitudeFilter, AxisKalman, quat_mul, quat_normalize, rotate, rotate_inv
from autopilot.kinematics import quat_to_euler_zyx
from autopilot.params import ParamStore

P = ParamStore("paper")
EST_DT = 1.0 / P["SCH_EST_HZ"]  # 250 Hz
IMU_HZ, MOCAP_HZ, GPS_HZ, BARO_HZ, MAG_HZ = 500, 100, 10, 50, 100  # sitl/sensors.py defaults
HOME = (47.397742, 8.545594, 488.0)


def quat_from_ypr(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def small_rotation(v) -> tuple[float, float, float, float]:
    return quat_normalize((1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]))


def angle_between(q1, q2) -> float:
    d = abs(sum(a * b for a, b in zip(q1, q2)))
    return 2.0 * math.acos(min(1.0, d))


# -- AttitudeFilter ---------------------------------------------------------------------------

def test_error_from_reference_is_body_axes_small_angle_towards_reference():
    """error_from_reference: the body-axes rotation taking the estimate onto the reference."""
    f = AttitudeFilter(1e-4, 1e-5)
    f.q = quat_from_ypr(0.7, 0.0, 0.0)
    q_ref = quat_mul(f.q, small_rotation((0.01, -0.02, 0.005)))  # rotated in body axes
    assert f.error_from_reference(q_ref) == pytest.approx((0.01, -0.02, 0.005), abs=1e-5)
    # And correcting with it moves the estimate towards the reference
    before = angle_between(f.q, q_ref)
    f.correct(f.error_from_reference(q_ref), 1e-4)
    assert angle_between(f.q, q_ref) < before


def test_gyro_integration_direction():
    """predict integrates the body rate: +r (FRD) for 1 s at 0.1 rad/s turns the yaw by +0.1 rad."""
    f = AttitudeFilter(1e-4, 1e-5)
    for _ in range(250):
        f.predict((0.0, 0.0, 0.1), 0.004)
    yaw, pitch, roll = quat_to_euler_zyx(f.q)
    assert yaw == pytest.approx(0.1, abs=1e-6)
    assert pitch == pytest.approx(0.0, abs=1e-9) and roll == pytest.approx(0.0, abs=1e-9)


def test_attitude_filter_learns_gyro_bias_and_filters_mocap_noise():
    """Constant gyro bias + noisy 100 Hz mocap attitude: bias within 10 % in 10 s, error below mocap noise."""
    rng = np.random.default_rng(0)
    bias = (0.01, -0.02, 0.015)
    gyro_sd = P["EST_GYR_NOISE"] * math.sqrt(1.0 / EST_DT)
    mocap_sd = P["EST_MOCAP_ATT"]
    q_true = quat_from_ypr(0.6, -0.1, 0.2)
    # Given a filter started on the true attitude with no bias knowledge
    f = AttitudeFilter(P["EST_GYR_NOISE"], P["EST_GB_RW"], att_var0_rad2=mocap_sd ** 2,
                       bias_var0=P["EST_GB_INIT"] ** 2)
    f.q = q_true
    errors = []
    # When 10 s of gyro samples (250 Hz) and mocap samples (100 Hz: 2 in every 5 steps) are fused
    for k in range(int(10.0 / EST_DT)):
        f.predict(tuple(b + rng.normal(0.0, gyro_sd) for b in bias), EST_DT)
        if k % 5 in (0, 2):
            q_meas = quat_mul(q_true, small_rotation(rng.normal(0.0, mocap_sd, 3)))
            f.correct(f.error_from_reference(q_meas), mocap_sd ** 2)
        errors.append(f.error_from_reference(q_true))
    # Then the bias estimate is within 10 % of the true bias on every axis
    for b_hat, b in zip(f.bias, bias):
        assert b_hat == pytest.approx(b, rel=0.10)
    # And the attitude error over the last 5 s is well below the mocap noise
    e = np.array(errors[len(errors) // 2:])
    assert np.all(e.std(axis=0) < mocap_sd)
    assert np.all(np.abs(e.mean(axis=0)) < mocap_sd)


def test_attitude_filter_without_correction_drifts_with_bias():
    """Without aiding the uncorrected bias integrates: the estimate drifts by bias * t."""
    f = AttitudeFilter(1e-4, 1e-5)
    for _ in range(250):
        f.predict((0.0, 0.0, 0.02), 0.004)  # a pure bias on a static vehicle
    assert quat_to_euler_zyx(f.q)[0] == pytest.approx(0.02, rel=1e-6)


# -- AxisKalman -------------------------------------------------------------------------------

def test_axis_kalman_tracks_constant_acceleration_from_noisy_positions():
    """[p, v] filter with acceleration input tracks p = p0 + v0 t + a t^2 / 2 from noisy positions."""
    rng = np.random.default_rng(1)
    a, p0, v0 = 0.4, 1.0, -0.5
    r_sd = 0.01
    kf = AxisKalman(P["EST_ACC_NOISE"])
    kf.reset(0.0, 0.0, var_p=1.0, var_v=1.0)  # started wrong
    dt = EST_DT
    pos_err, vel_err = [], []
    for k in range(1, int(6.0 / dt) + 1):
        t = k * dt
        kf.predict(a + rng.normal(0.0, 0.02), dt)
        p, v = p0 + v0 * t + 0.5 * a * t * t, v0 + a * t
        if k % 2 == 0:  # 125 Hz position fixes
            kf.correct_position(p + rng.normal(0.0, r_sd), r_sd ** 2)
        if t > 3.0:
            pos_err.append(kf.p - p)
            vel_err.append(kf.v - v)
    # Then after convergence the position error is below the fix noise and the velocity is accurate
    assert float(np.sqrt(np.mean(np.square(pos_err)))) < r_sd
    assert float(np.sqrt(np.mean(np.square(vel_err)))) < 0.05
    assert abs(float(np.mean(pos_err))) < 0.3 * r_sd


def test_axis_kalman_velocity_fix_pulls_velocity():
    """correct_velocity moves v towards the measured velocity and shrinks its variance."""
    kf = AxisKalman(0.35)
    kf.reset(0.0, 0.0, var_p=1e-2, var_v=1.0)
    kf.correct_velocity(1.0, 0.01)
    assert 0.9 < kf.v <= 1.0
    assert kf.P11 < 0.02


# -- Estimator shell ----------------------------------------------------------------------------

def _run_static(est: Estimator, seconds: float, q_true, pos_ned, rng, *, gyro_bias=(0.0, 0.0, 0.0),
                mocap=False, gps=False, mag=False, baro=False):
    """Feed a static vehicle's sensors at the SITL rates; estimator updates at 250 Hz."""
    f_body = rotate_inv(q_true, (0.0, 0.0, -G_M_S2))  # specific force of a static vehicle
    mag_body = rotate_inv(q_true, MAG_NED_REF_GAUSS)
    p_hpa = 1013.25 * (1.0 - HOME[2] / 44330.0) ** (1.0 / 0.190284)
    states = []
    step_us = 1_000_000 // IMU_HZ
    for k in range(int(seconds * IMU_HZ)):
        t_us = k * step_us
        est.on_imu(tuple(f + rng.normal(0.0, 0.02) for f in f_body),
                   tuple(b + rng.normal(0.0, 0.003) for b in gyro_bias))
        if mocap and k % (IMU_HZ // MOCAP_HZ) == 0:
            q_m = quat_mul(q_true, small_rotation(rng.normal(0.0, math.radians(0.5), 3)))
            est.on_mocap(tuple(p + rng.normal(0.0, 0.001) for p in pos_ned), q_m)
        if gps and k % (IMU_HZ // GPS_HZ) == 0:
            dn, de = rng.normal(0.0, 0.05, 2)
            lat = HOME[0] + math.degrees(dn / 6_371_000.0)
            lon = HOME[1] + math.degrees(de / (6_371_000.0 * math.cos(math.radians(HOME[0]))))
            est.on_gps(lat, lon, HOME[2] + rng.normal(0.0, 0.1), tuple(rng.normal(0.0, 0.02, 3)))
        if baro and k % (IMU_HZ // BARO_HZ) == 0:
            est.on_baro(p_hpa + rng.normal(0.0, 0.012))
        if mag and k % (IMU_HZ // MAG_HZ) == 0:
            est.on_mag(tuple(m + rng.normal(0.0, 0.002) for m in mag_body))
        if k % 2 == 0:
            st = est.update(t_us, EST_DT)
            states.append(st)
    return states


def test_estimator_publishes_nothing_before_aiding_arrives():
    """No mocap yet (EST_AID = 0): update returns None, never a made-up state."""
    est = Estimator(P)
    est.on_imu((0.0, 0.0, -G_M_S2), (0.0, 0.0, 0.0))
    assert est.update(0, EST_DT) is None
    assert not est.initialized


def test_mocap_estimator_converges_on_static_hover():
    """EST_AID = 0: IMU + 100 Hz mocap on a static hover converge to the true pose, zero velocity."""
    rng = np.random.default_rng(2)
    q_true = quat_from_ypr(math.radians(30.0), 0.0, 0.0)
    pos = (1.0, 2.0, -3.0)
    bias = (0.005, -0.004, 0.003)
    est = Estimator(P)
    assert est.aid == 0
    states = _run_static(est, 10.0, q_true, pos, rng, gyro_bias=bias, mocap=True)
    st = states[-1]
    assert st is not None and est.initialized
    # Position, velocity, acceleration
    assert st.pos_ned_m == pytest.approx(pos, abs=5e-3)
    assert st.vel_ned_m_s == pytest.approx((0.0, 0.0, 0.0), abs=0.02)
    assert st.acc_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0), abs=0.1)
    # Attitude and the Euler angles published with it
    assert angle_between(st.q_wxyz, q_true) < math.radians(0.5)
    assert st.yaw_rad == pytest.approx(math.radians(30.0), abs=math.radians(0.5))
    # The published body rate is bias-corrected: its mean over the last second is near zero
    tail = np.array([s.omega_frd_rad_s for s in states[-250:]])
    assert np.all(np.abs(tail.mean(axis=0)) < 1e-3)
    assert est.att.bias == pytest.approx(bias, abs=1e-3)


def test_gps_estimator_initialises_on_static_vehicle():
    """EST_AID = 1: GPS + baro + mag initialise; position within 0.5 m of the first fix, yaw within 2 deg."""
    rng = np.random.default_rng(3)
    yaw, pitch, roll = math.radians(30.0), math.radians(-2.0), math.radians(3.0)
    q_true = quat_from_ypr(yaw, pitch, roll)
    est = Estimator(ParamStore(overrides={"EST_AID": 1}))
    assert est.aid == 1
    states = _run_static(est, 5.0, q_true, (0.0, 0.0, 0.0), rng, gps=True, mag=True, baro=True)
    assert est.initialized
    # The very first published heading already includes the declination of the reference field
    # (about 3 deg at the PX4 default home): initialising from magnetic north would be 3 deg off
    first = next(s for s in states if s is not None)
    declination = math.atan2(MAG_NED_REF_GAUSS[1], MAG_NED_REF_GAUSS[0])
    assert math.degrees(declination) == pytest.approx(3.0, abs=0.1)
    assert abs(math.remainder(first.yaw_rad - yaw, 2 * math.pi)) < math.radians(1.5)
    assert math.dist(first.pos_ned_m, (0.0, 0.0, 0.0)) < 0.01  # the first fix is the local origin
    st = states[-1]
    # The local origin is the first GPS fix: a static vehicle stays near (0, 0, 0)
    assert math.dist(st.pos_ned_m, (0.0, 0.0, 0.0)) < 0.5
    assert st.vel_ned_m_s == pytest.approx((0.0, 0.0, 0.0), abs=0.1)
    # The heading is true heading (the reference field's declination is accounted for)
    assert abs(math.remainder(st.yaw_rad - yaw, 2 * math.pi)) < math.radians(2.0)
    assert st.pitch_rad == pytest.approx(pitch, abs=math.radians(1.0))
    assert st.roll_rad == pytest.approx(roll, abs=math.radians(1.0))


def test_gps_estimator_waits_for_all_three_sources():
    """EST_AID = 1 needs GPS, baro and mag before it publishes: with the magnetometer missing, None."""
    rng = np.random.default_rng(4)
    est = Estimator(ParamStore(overrides={"EST_AID": 1}))
    states = _run_static(est, 0.5, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), rng, gps=True, baro=True)
    assert all(s is None for s in states)
    assert not est.initialized


# -- TruthSource ------------------------------------------------------------------------------

def test_truth_source_passes_ground_truth_through():
    """TruthSource publishes exactly the true state (simulation only), with Euler angles from q."""
    src = TruthSource()
    assert src.update(0, EST_DT) is None
    q = quat_from_ypr(0.4, -0.1, 0.05)
    src.on_truth((1.0, 2.0, -3.0), (0.1, 0.2, 0.3), (0.0, -0.1, 0.2), q, (0.01, 0.02, 0.03))
    st = src.update(1234, EST_DT)
    assert st.time_us == 1234
    assert st.pos_ned_m == (1.0, 2.0, -3.0)
    assert st.vel_ned_m_s == (0.1, 0.2, 0.3)
    assert st.acc_ned_m_s2 == (0.0, -0.1, 0.2)
    assert st.q_wxyz == q
    assert st.omega_frd_rad_s == (0.01, 0.02, 0.03)
    assert (st.yaw_rad, st.pitch_rad, st.roll_rad) == pytest.approx((0.4, -0.1, 0.05))


def test_rotate_and_rotate_inv_are_inverse():
    """rotate is body -> world, rotate_inv world -> body: a yaw of 90 deg maps body x to east."""
    q = quat_from_ypr(math.pi / 2, 0.0, 0.0)
    assert rotate(q, (1.0, 0.0, 0.0)) == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    v = (0.3, -0.2, 0.9)
    assert rotate_inv(q, rotate(q, v)) == pytest.approx(v)
