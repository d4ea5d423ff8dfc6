"""The shaping layer (autopilot/control/shaping.py): any setpoint becomes a reference within the limits;
a feasible stream is followed exactly; PX4's per-axis NaN reading; yaw the short way; attitude within the
tilt limit. Pure, fake time (one update per 20 ms position-loop period)."""

from __future__ import annotations

import math

import pytest

from autopilot.control.shaping import AttitudeLimits, AttitudeShaper, TranslationShaper, YawShaper, limit_tilt
from autopilot.topics import AttitudeTarget, MotionLimits, TrajectorySetpoint

NAN = math.nan
DT = 0.02
DT_US = 20_000
LIM = MotionLimits(vel_xy_m_s=12.0, vel_up_m_s=3.0, vel_down_m_s=1.5, acc_xy_m_s2=5.0, acc_up_m_s2=4.0,
                   acc_down_m_s2=3.0, jerk_m_s3=8.0, yaw_rate_rad_s=math.radians(60), yaw_acc_rad_s2=math.radians(20))


def run(shaper, sp_of_k, steps, lim=LIM):
    out = []
    for k in range(1, steps + 1):
        out.append(shaper.update(k * DT_US, sp_of_k(k), lim))
    return out


def norm_xy(v):
    return math.hypot(v[0], v[1])


def test_a_position_step_is_a_straight_jerk_limited_motion_within_the_limits():
    # Given the reference at rest at the origin and a step to (30, 15, -6) (an offboard position step)
    s = TranslationShaper(DT)
    s.reset((0.0, 0.0, 0.0))
    target = (30.0, 15.0, -6.0)
    out = run(s, lambda k: TrajectorySetpoint(0, target), 800)
    # Then it ends exactly there, at rest, locked onto the setpoint
    assert out[-1].pos_ned_m == pytest.approx(target, abs=1e-6) and s.locked
    assert out[-1].vel_ned_m_s == pytest.approx((0, 0, 0), abs=1e-9)
    # And on the way it stays within every limit: horizontal speed and acceleration (norms), climb rate,
    # vertical acceleration, jerk; and it stays on the straight line (horizontal part), never overshooting
    acc_prev = (0.0, 0.0, 0.0)
    for m in out:
        assert norm_xy(m.vel_ned_m_s) <= LIM.vel_xy_m_s * 1.001
        assert -LIM.vel_up_m_s * 1.001 <= m.vel_ned_m_s[2] <= LIM.vel_down_m_s * 1.001
        assert norm_xy(m.acc_ned_m_s2) <= LIM.acc_xy_m_s2 * 1.001
        assert -LIM.acc_up_m_s2 * 1.001 <= m.acc_ned_m_s2[2] <= LIM.acc_down_m_s2 * 1.001
        assert max(abs(a - b) for a, b in zip(m.acc_ned_m_s2, acc_prev)) <= LIM.jerk_m_s3 * DT * 1.01
        acc_prev = m.acc_ned_m_s2
        p = m.pos_ned_m
        assert abs(p[0] * 15.0 - p[1] * 30.0) / math.hypot(30, 15) < 0.05  # distance from the line
        assert 0.0 <= p[0] <= 30.0 + 1e-6 and -6.0 - 1e-6 <= p[2] <= 0.0


def test_a_feasible_position_velocity_acceleration_stream_is_followed_without_lag():
    # Given a circle (radius 5 m, 2 m/s) streamed at 50 Hz with position, velocity and acceleration, as a
    # companion computer sends it, the reference starting on it
    r, w = 5.0, 2.0 / 5.0

    def sample(k):
        t = k * DT
        return TrajectorySetpoint(k * DT_US, (r * math.cos(w * t), r * math.sin(w * t), -2.0),
                                  (-r * w * math.sin(w * t), r * w * math.cos(w * t), 0.0),
                                  (-r * w * w * math.cos(w * t), -r * w * w * math.sin(w * t), 0.0))
    s = TranslationShaper(DT)
    s.reset((r, 0.0, -2.0))
    out = run(s, sample, 1500)
    # Then after the catch-up from rest the reference is locked and equals the stream sample by sample
    assert s.locked
    for k in range(500, 1500):
        sp, m = sample(k + 1), out[k]
        assert m.pos_ned_m == pytest.approx(sp.pos_ned_m, abs=1e-9)
        assert m.vel_ned_m_s == pytest.approx(sp.vel_ned_m_s, abs=1e-9)
        assert m.acc_ned_m_s2 == pytest.approx(sp.acc_ned_m_s2, abs=1e-9)


def test_a_stream_whose_acceleration_changes_faster_than_the_jerk_limit_is_taken_as_it_is():
    # Given the reference on its way (0.2 m/s) and a stream made in a closed loop with the vehicle: 4 cm
    # off the reference, a slow swing in position and velocity, and an acceleration that jumps by
    # 0.3 m/s^2 from one 20 ms sample to the next (15 m/s^3, above MPC_JERK_MAX 8)
    s = TranslationShaper(DT)
    s.reset((0.0, 0.0, -2.0), (0.2, 0.0, 0.0))

    def sample(k):
        t = k * DT
        return TrajectorySetpoint(k * DT_US, (0.04 + 0.2 * t + 0.03 * math.sin(3 * t), 0.0, -2.0),
                                  (0.2 + 0.09 * math.cos(3 * t), 0.0, 0.0),
                                  (0.15 * (-1) ** k, 0.0, 0.0))
    out = run(s, sample, 300)
    # Then the reference locks onto it at the first sample and is the stream, sample by sample (no plan
    # lag inside the loop that makes the stream)
    assert s.locked
    for k in range(300):
        sp, m = sample(k + 1), out[k]
        assert m.pos_ned_m == pytest.approx(sp.pos_ned_m, abs=1e-9)
        assert m.vel_ned_m_s == pytest.approx(sp.vel_ned_m_s, abs=1e-9)
        assert m.acc_ned_m_s2 == pytest.approx(sp.acc_ned_m_s2, abs=1e-9)


def test_a_stream_locks_at_once_and_its_acceleration_is_ramped_in_at_the_jerk_limit():
    # Given the reference accelerating at 2 m/s^2 and a stream 5 cm off it, moving at 0.1 m/s with no
    # acceleration feed-forward (a companion's: position and velocity only)
    s = TranslationShaper(DT)
    s.reset((0.0, 0.0, -2.0), (0.1, 0.0, 0.0), (2.0, 0.0, 0.0))

    def sample(k):
        return TrajectorySetpoint(k * DT_US, (0.05 + 0.1 * k * DT, 0.0, -2.0), (0.1, 0.0, 0.0))
    out = run(s, sample, 40)
    # Then it is locked from the first sample: position and velocity are the stream's, and the
    # acceleration comes down to 0 at MPC_JERK_MAX, then stays there
    assert s.locked
    for k, m in enumerate(out):
        assert m.pos_ned_m == pytest.approx(sample(k + 1).pos_ned_m, abs=1e-9)
        assert m.vel_ned_m_s == pytest.approx((0.1, 0.0, 0.0), abs=1e-9)
        assert m.acc_ned_m_s2[0] == pytest.approx(max(0.0, 2.0 - LIM.jerk_m_s3 * DT * (k + 1)), abs=1e-9)


def test_a_sample_beyond_the_lock_band_unlocks_and_is_flown_to():
    # Given the reference locked at rest and a sample 0.15 m away (beyond LOCK_POS_M), still streamed
    s = TranslationShaper(DT)
    s.reset((0.0, 0.0, -2.0))
    run(s, lambda k: TrajectorySetpoint(k * DT_US, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0)), 5)
    assert s.locked
    out = run(s, lambda k: TrajectorySetpoint(k * DT_US, (0.15, 0.0, -2.0), (0.0, 0.0, 0.0)), 200)
    # Then the reference does not jump: it moves there within the jerk limit and locks again at the end
    assert out[0].pos_ned_m[0] < 0.001
    acc_prev = 0.0
    for m in out:
        assert abs(m.acc_ned_m_s2[0] - acc_prev) <= LIM.jerk_m_s3 * DT * 1.01
        acc_prev = m.acc_ned_m_s2[0]
    assert out[-1].pos_ned_m[0] == pytest.approx(0.15, abs=1e-6) and s.locked


def test_a_stream_sent_at_a_lower_rate_is_extrapolated_with_its_own_velocity_and_acceleration():
    # Given the same circle streamed at 10 Hz (each sample stamped with its time)
    r, w = 5.0, 2.0 / 5.0

    def sample(k):
        ts = (k * DT_US // 100_000) * 100_000
        t = ts * 1e-6
        return TrajectorySetpoint(ts, (r * math.cos(w * t), r * math.sin(w * t), -2.0),
                                  (-r * w * math.sin(w * t), r * w * math.cos(w * t), 0.0),
                                  (-r * w * w * math.cos(w * t), -r * w * w * math.sin(w * t), 0.0))
    s = TranslationShaper(DT)
    s.reset((r, 0.0, -2.0))
    out = run(s, sample, 1500)
    # Then between samples the reference stays on the circle (the extrapolation error is millimetres)
    for k in range(500, 1500):
        t = (k + 1) * DT
        assert math.dist(out[k].pos_ned_m, (r * math.cos(w * t), r * math.sin(w * t), -2.0)) < 0.005


def test_a_moving_target_is_intercepted_not_chased():
    # Given a target moving north at 3 m/s, 10 m ahead of the reference at rest
    s = TranslationShaper(DT)
    s.reset((0.0, 0.0, 0.0))
    out = run(s, lambda k: TrajectorySetpoint(k * DT_US, (10.0 + 3.0 * k * DT, 0.0, 0.0), (3.0, 0.0, 0.0)), 400)
    # Then within a few seconds the reference is on the target, moving with it (no growing lag)
    k_lock = next(k for k in range(400) if math.dist(out[k].pos_ned_m, (10.0 + 3.0 * (k + 1) * DT, 0, 0)) < 1e-6
                  and s.locked)
    assert k_lock * DT < 8.0
    assert out[-1].vel_ned_m_s == pytest.approx((3.0, 0.0, 0.0), abs=1e-9)


def test_nan_axes_are_read_as_px4_position_control_reads_them():
    # Given z as a position, x and y as velocities (x 2 m/s, y 0), and separately an acceleration-only x
    s = TranslationShaper(DT)
    s.reset((0.0, 0.0, 0.0))
    out = run(s, lambda k: TrajectorySetpoint(0, (NAN, NAN, -3.0), (2.0, 0.0, NAN)), 400)
    # Then x moves at 2 m/s with its position free, y stays, z goes to -3 and stops
    assert out[-1].vel_ned_m_s == pytest.approx((2.0, 0.0, 0.0), abs=1e-9)
    assert out[-1].pos_ned_m[1] == pytest.approx(0.0, abs=1e-9) and out[-1].pos_ned_m[2] == pytest.approx(-3.0)
    s.reset((0.0, 0.0, 0.0))
    out = run(s, lambda k: TrajectorySetpoint(0, (NAN, 0.0, 0.0), (NAN, NAN, NAN), (2.0, NAN, NAN)), 500)
    # And an acceleration alone is flown at that acceleration until the horizontal speed limit
    assert max(m.acc_ned_m_s2[0] for m in out) == pytest.approx(2.0, abs=1e-6)
    assert out[-1].vel_ned_m_s[0] == pytest.approx(LIM.vel_xy_m_s, rel=0.01)


def test_targets_beyond_the_limits_are_flown_at_the_limits():
    # Given a velocity setpoint of 20 m/s north-east and 5 m/s down (PX4 accepts it; MPC_XY_VEL_MAX 12,
    # MPC_Z_VEL_MAX_DN 1.5)
    s = TranslationShaper(DT)
    s.reset((0.0, 0.0, 0.0))
    out = run(s, lambda k: TrajectorySetpoint(0, vel_ned_m_s=(20.0, 20.0, 5.0)), 500)
    # Then the reference flies in that direction at the limits (horizontal norm, vertical)
    v = out[-1].vel_ned_m_s
    assert norm_xy(v) == pytest.approx(LIM.vel_xy_m_s, rel=0.03) and v[0] == pytest.approx(v[1])
    assert v[2] == pytest.approx(LIM.vel_down_m_s, rel=0.03)


def test_stopping_point_is_where_the_jerk_limited_brake_ends():
    # Given the reference at 4 m/s north, accelerating at 2 m/s^2
    s = TranslationShaper(DT)
    s.reset((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), (2.0, 0.0, 0.0))
    stop = s.stopping_point(LIM)
    # When it is told to hold at that point
    out = run(s, lambda k: TrajectorySetpoint(0, stop, (0.0, 0.0, 0.0)), 500)
    # Then it comes to rest there without ever passing it (nothing to fly back)
    assert stop[0] > 4.0 * 4.0 / (2 * LIM.acc_xy_m_s2)
    assert max(m.pos_ned_m[0] for m in out) <= stop[0] + 1e-6
    assert out[-1].pos_ned_m == pytest.approx(stop, abs=1e-6)


def test_yaw_goes_the_short_way_within_rate_and_acceleration():
    # Given the heading at 170 deg and a setpoint at -170 deg
    y = YawShaper(DT)
    y.reset(math.radians(170))
    rates, yaws = [], []
    for k in range(1, 400):
        m = y.update(k * DT_US, math.radians(-170), NAN, 0, math.radians(60), math.radians(20))
        rates.append(m.yaw_rate_rad_s)
        yaws.append(m.yaw_rad)
    # Then it turns through 180 (positive rate, 20 deg), never faster than 60 deg/s, and ends at -170
    assert min(rates) >= -1e-9 and max(rates) <= math.radians(60) * 1.001
    assert yaws[-1] == pytest.approx(math.radians(-170), abs=1e-6) and y.locked
    # And a yaw-rate setpoint alone is flown as that rate
    y.reset(0.0)
    for k in range(1, 200):
        m = y.update(k * DT_US, NAN, math.radians(30), 0, math.radians(200), math.radians(90))
    assert m.yaw_rate_rad_s == pytest.approx(math.radians(30))


def test_tilt_limit_keeps_the_direction():
    r, p = limit_tilt(math.radians(60), math.radians(-30), math.radians(45))
    assert math.degrees(math.acos(math.cos(r) * math.cos(p))) == pytest.approx(45.0, abs=1e-6)
    assert r / p == pytest.approx(-2.0)
    assert limit_tilt(0.1, -0.2, math.radians(45)) == (0.1, -0.2)


ATT = AttitudeLimits(tilt_rad=math.radians(45), rate_rad_s=math.radians(220), acc_rad_s2=math.radians(1500),
                     thrust_min=0.12, thrust_max=0.9, yaw_rate_rad_s=math.radians(200),
                     yaw_acc_rad_s2=math.radians(90))


def test_attitude_setpoints_are_tilt_limited_rate_limited_and_thrust_clamped():
    # Given an attitude setpoint of roll 80 deg, pitch 0, thrust 1.0 (PX4 accepts both)
    a = AttitudeShaper(DT)
    a.reset(0.0, 0.0, 0.0)
    out = [a.update(k * DT_US, AttitudeTarget(0, math.radians(80), 0.0, 0.0, 1.0), ATT) for k in range(1, 100)]
    # Then the roll reference ends at the tilt limit, never changes faster than the rate limit, and the
    # thrust is MPC_THR_MAX
    assert math.degrees(out[-1].roll_rad) == pytest.approx(45.0, abs=1e-6)
    assert all(abs(m.roll_rate_rad_s) <= ATT.rate_rad_s * 1.001 for m in out)
    assert all(abs(b.roll_rad - a_.roll_rad) <= ATT.rate_rad_s * DT * 1.001 for a_, b in zip(out, out[1:]))
    assert out[-1].thrust == 0.9
    assert a.update(101 * DT_US, AttitudeTarget(0, 0.0, 0.0, 0.0, 0.0), ATT).thrust == 0.12


def test_body_rates_are_flown_and_stopped_at_the_tilt_limit():
    # Given a roll-rate setpoint of 2 rad/s (angles NaN) held for 2 s
    a = AttitudeShaper(DT)
    a.reset(0.0, 0.0, 0.0)
    out = [a.update(k * DT_US, AttitudeTarget(0, thrust=0.5, roll_rate_rad_s=2.0, pitch_rate_rad_s=0.0,
                                              yaw_rate_rad_s=0.0), ATT) for k in range(1, 100)]
    # Then the roll reference turns at 2 rad/s and stops at the tilt limit, never beyond it
    assert max(m.roll_rate_rad_s for m in out) == pytest.approx(2.0, abs=1e-6)
    assert max(m.roll_rad for m in out) <= ATT.tilt_rad + 1e-9
    assert out[-1].roll_rad == pytest.approx(ATT.tilt_rad, abs=1e-6) and out[-1].roll_rate_rad_s == pytest.approx(0.0)
