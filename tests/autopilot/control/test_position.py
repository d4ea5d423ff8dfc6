"""Behaviour of the position loop, eqs. (17) and (18) in the printed series form.

Conventions pinned here (autopilot/control/position.py docstring, CONTROL_NOTES 3, 5, 6):
x error -> pitch and y error -> roll in the paper's heading axes (x forward, y left, z up) with
Kp = [10, -10]; output read as an acceleration, angle = atan(u / g); NED sign conversion
(roll_ned = roll_paper, pitch_ned = -pitch_paper); gravity feed-forward and tilt compensation of
the thrust; the z Kdd term solved implicitly; tilt and thrust limits; velocity feed-forward;
integration window and clamp; NaN handling.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from autopilot.control.position import I_REST_S, AttitudeDemand, PositionGains, PositionPid
from autopilot.params import ParamStore

G = 9.80665
PAPER = PositionGains()  # the paper's gains, as printed (section IV)
M = PAPER.mass_kg
DT = 0.02  # 50 Hz position loop
ZERO = (0.0, 0.0, 0.0)


def demand(pos_ref=ZERO, pos=ZERO, vel=ZERO, acc=ZERO, yaw=0.0, roll=0.0, pitch=0.0, vel_ref=ZERO,
           gains=PAPER, dt=0.0, pid=None) -> AttitudeDemand:
    """One update of a PositionPid (fresh unless given). dt = 0 keeps the integrators at zero."""
    pid = pid or PositionPid(gains)
    return pid.update(pos, vel, acc, yaw, roll, pitch, pos_ref, vel_ref, dt)


def test_default_gains_are_the_paper_gains_in_paper_signs():
    """PositionGains defaults keep the paper's signs: Kp = [10, -10] (x forward, y left), Kdd = 1."""
    p = ParamStore("paper")
    assert (PAPER.kp_x, PAPER.kp_y) == (10.0, -10.0) == (p["POS_X_P"], p["POS_Y_P"])
    assert (PAPER.ki_xy, PAPER.kd_xy, PAPER.kdd_xy) == (0.1, 7.0, 1.0)
    assert (PAPER.kp_z, PAPER.ki_z, PAPER.kd_z, PAPER.kdd_z) == (10.0, 0.1, 5.0, 1.0)


# -- directions -------------------------------------------------------------------------------

def test_target_north_at_yaw_zero_pitches_nose_down():
    """x error drives pitch: a target ahead (north at yaw 0) gives a negative NED pitch (nose down)."""
    # Given the vehicle at the origin facing north and a target 0.1 m north
    d = demand(pos_ref=(0.1, 0.0, 0.0))
    # Then it pitches nose down (NED pitch < 0) and does not roll
    assert d.pitch_rad < 0.0
    assert d.roll_rad == pytest.approx(0.0, abs=1e-12)


def test_target_east_at_yaw_zero_rolls_right():
    """y error drives roll: a target to the right (east at yaw 0) gives positive roll (Kp_y = -10)."""
    # Given a target 0.1 m east (the paper's -y, since its y points left)
    d = demand(pos_ref=(0.0, 0.1, 0.0))
    # Then the vehicle rolls right (positive NED roll tilts the thrust east) and does not pitch
    assert d.roll_rad > 0.0
    assert d.pitch_rad == pytest.approx(0.0, abs=1e-12)


def test_target_east_at_yaw_90_pitches_nose_down():
    """The errors are rotated into the heading frame: facing east, a target east is straight ahead."""
    # Given the vehicle facing east (yaw 90 deg) and a target 0.1 m east
    d = demand(pos_ref=(0.0, 0.1, 0.0), yaw=math.pi / 2)
    # Then it pitches nose down and does not roll
    assert d.pitch_rad < 0.0
    assert d.roll_rad == pytest.approx(0.0, abs=1e-12)
    # And facing east, a target north is on its left: it rolls left
    d = demand(pos_ref=(0.1, 0.0, 0.0), yaw=math.pi / 2)
    assert d.roll_rad < 0.0
    assert d.pitch_rad == pytest.approx(0.0, abs=1e-12)


def test_output_is_read_as_acceleration_angle_atan_u_over_g():
    """Demanded angle = atan(u / g) (u an acceleration), not u read directly as radians."""
    # Given a 0.1 m forward error: u_x = Kp e = 1 m/s^2
    d = demand(pos_ref=(0.1, 0.0, 0.0))
    # Then the pitch demand is atan(1 / g) (about 5.8 deg), nose down, and not 1 rad
    assert d.pitch_rad == pytest.approx(-math.atan(1.0 / G))
    # And likewise for roll
    d = demand(pos_ref=(0.0, 0.1, 0.0))
    assert d.roll_rad == pytest.approx(math.atan(1.0 / G))


def test_xy_kdd_acts_on_measured_acceleration():
    """In x-y, Kdd multiplies the measured acceleration: forward acceleration brakes (nose up)."""
    # Given no position error and 0.5 m/s^2 of forward (north) acceleration at yaw 0
    d = demand(acc=(0.5, 0.0, 0.0))
    # Then u_x = -Kp Kdd a = -5 m/s^2: nose up, pitch = +atan(5 / g)
    assert d.pitch_rad == pytest.approx(math.atan(PAPER.kp_x * PAPER.kdd_xy * 0.5 / G))
    # And an eastward acceleration is opposed by a left roll
    d = demand(acc=(0.0, 0.5, 0.0))
    assert d.roll_rad == pytest.approx(-math.atan(abs(PAPER.kp_y) * PAPER.kdd_xy * 0.5 / G))


def test_velocity_is_damped():
    """-Kd v inside the bracket: moving north with no error pitches nose up (braking)."""
    d = demand(vel=(0.01, 0.0, 0.0))
    assert d.pitch_rad == pytest.approx(math.atan(PAPER.kp_x * PAPER.kd_xy * 0.01 / G))
    d = demand(vel=(0.0, 0.01, 0.0))
    assert d.roll_rad == pytest.approx(-math.atan(abs(PAPER.kp_y) * PAPER.kd_xy * 0.01 / G))


# -- closed loop on a tiny lateral model --------------------------------------------------------

def _lateral_sim(gains: PositionGains, start_ne, yaw: float, duration_s: float, tau_tilt_s: float = 0.25):
    """Point mass under a tilted thrust with a first-order tilt response, position loop at 50 Hz
    (zero-order hold), plant Euler at 1 kHz. Horizontal acceleration in the heading frame:
    forward = -g tan(pitch_ned), right = g tan(roll_ned). Returns (n, e) per controller step."""
    pid = PositionPid(gains)
    n, e = start_ne
    vn = ve = an = ae = 0.0
    roll = pitch = 0.0
    c, s = math.cos(yaw), math.sin(yaw)
    sub = 20
    h = DT / sub
    out = []
    for _ in range(int(round(duration_s / DT))):
        d = pid.update((n, e, 0.0), (vn, ve, 0.0), (an, ae, 0.0), yaw, roll, pitch, ZERO, ZERO, DT)
        for _ in range(sub):
            roll += (d.roll_rad - roll) / tau_tilt_s * h
            pitch += (d.pitch_rad - pitch) / tau_tilt_s * h
            a_fwd, a_right = -G * math.tan(pitch), G * math.tan(roll)
            an, ae = c * a_fwd - s * a_right, s * a_fwd + c * a_right
            vn += an * h
            ve += ae * h
            n += vn * h
            e += ve * h
        out.append((n, e))
        if abs(n) > 1e4 or abs(e) > 1e4:
            break
    return out


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2])
def test_paper_kp_y_minus_10_converges_and_plus_10_diverges(yaw):
    """Kp_y = -10 is the stabilising sign (positive roll tilts thrust towards the paper's -y)."""
    # Given a 0.5 m lateral (east at yaw 0, north-of-track at yaw 90) offset
    start = (0.0, 0.5) if yaw == 0.0 else (-0.5, 0.0)
    # When the paper's gains fly the tiny lateral model for 60 s (closed-loop poles about
    # -0.07 +- 0.1j, CONTROL_NOTES: slow)
    good = _lateral_sim(PAPER, start, yaw, 60.0)
    # Then the offset has decayed to a few per cent and stays small
    tail = good[-500:]
    assert max(math.hypot(*p) for p in tail) < 0.05 * 0.5
    assert max(math.hypot(*p) for p in good) < 0.55
    # And with the sign of Kp_y flipped the vehicle runs away within 10 s
    bad = _lateral_sim(replace(PAPER, kp_y=+10.0), start, yaw, 10.0)
    assert max(math.hypot(*p) for p in bad) > 50.0


def test_paper_kp_x_plus_10_converges_and_minus_10_diverges():
    """Kp_x = +10 (x error -> nose-down pitch in the paper's axes) is the stabilising sign."""
    good = _lateral_sim(PAPER, (0.5, 0.0), 0.0, 60.0)
    assert max(math.hypot(*p) for p in good[-500:]) < 0.05 * 0.5
    bad = _lateral_sim(replace(PAPER, kp_x=-10.0), (0.5, 0.0), 0.0, 10.0)
    assert max(math.hypot(*p) for p in bad) > 50.0


# -- thrust -----------------------------------------------------------------------------------

def test_hover_thrust_is_weight_at_level():
    """Gravity feed-forward (which eq. 18 omits): zero error at level gives thrust = m g."""
    d = demand()
    assert d.thrust_n == pytest.approx(M * G)
    assert d.roll_rad == pytest.approx(0.0) and d.pitch_rad == pytest.approx(0.0)


@pytest.mark.parametrize("roll,pitch", [(0.1, 0.0), (0.0, -0.2), (0.15, 0.25)])
def test_hover_thrust_is_tilt_compensated(roll, pitch):
    """Thrust = m g / (cos roll cos pitch): the vertical component holds the weight when tilted."""
    d = demand(roll=roll, pitch=pitch)
    assert d.thrust_n == pytest.approx(M * G / (math.cos(roll) * math.cos(pitch)))


def test_z_kdd_is_solved_implicitly():
    """Implicit z Kdd: u_z = Kp (e + ...) / (1 + Kp Kdd); 1 m up -> thrust = m (g + 10 / 11)."""
    # Given a reference 1 m above the vehicle (NED z 1 m smaller), integrator at zero
    d = demand(pos_ref=(0.0, 0.0, -1.0))
    # Then the thrust is m (g + Kp e / (1 + Kp Kdd)), not m (g + Kp e)
    assert d.thrust_n == pytest.approx(M * (G + 10.0 / (1.0 + 10.0 * 1.0) * 1.0))
    # And the measured vertical acceleration does not enter (no algebraic loop through the IMU)
    for az in (-3.0, 0.7, 5.0):
        assert demand(pos_ref=(0.0, 0.0, -1.0), acc=(0.0, 0.0, az)).thrust_n == pytest.approx(d.thrust_n)


def test_z_error_below_reduces_thrust_and_climb_rate_is_damped():
    """Up is -z NED: a reference below lowers the thrust; climbing (v_d < 0) is damped."""
    d = demand(pos_ref=(0.0, 0.0, 0.5))
    assert d.thrust_n == pytest.approx(M * (G - 10.0 * 0.5 / 11.0))
    d = demand(vel=(0.0, 0.0, -0.2))  # climbing at 0.2 m/s
    assert d.thrust_n == pytest.approx(M * (G - 10.0 * 5.0 * 0.2 / 11.0))


def test_thrust_is_limited_to_zero_and_maximum():
    """Thrust stays within [0, thrust_max_n] for any height error."""
    assert demand(pos_ref=(0.0, 0.0, -1000.0)).thrust_n == pytest.approx(PAPER.thrust_max_n)
    assert demand(pos_ref=(0.0, 0.0, 1000.0)).thrust_n == 0.0


# -- limits -----------------------------------------------------------------------------------

def _tilt(d) -> float:
    return math.acos(math.cos(d.roll_rad) * math.cos(d.pitch_rad))


@pytest.mark.parametrize("ref", [(100.0, 0.0, 0.0), (-100.0, 0.0, 0.0), (0.0, 100.0, 0.0), (0.0, -100.0, 0.0),
                                 (100.0, -100.0, 0.0), (100.0, 30.0, 0.0)])
def test_tilt_angle_is_clamped_to_mpc_tiltmax_air_keeping_its_direction(ref):
    """MPC_TILTMAX_AIR limits the tilt angle acos(cos roll cos pitch), as PX4's limitTilt, not each
    angle: a diagonal demand is scaled down with the ratio of its two angles kept."""
    d = demand(pos_ref=ref)
    free = demand(pos_ref=ref, gains=replace(PAPER, tilt_max_rad=math.radians(89.9)))
    assert _tilt(d) == pytest.approx(PAPER.tilt_max_rad, abs=1e-6)
    if ref[0] and ref[1]:
        assert d.roll_rad / d.pitch_rad == pytest.approx(free.roll_rad / free.pitch_rad, rel=1e-6)
    if ref[0]:
        assert math.copysign(1.0, d.pitch_rad) == -math.copysign(1.0, ref[0])
    if ref[1]:
        assert math.copysign(1.0, d.roll_rad) == math.copysign(1.0, ref[1])


def test_a_demand_below_the_tilt_limit_is_the_per_axis_atan_exactly():
    """Below the limit nothing is scaled: pitch = -atan(u_x / g), roll = atan(u_y / g), bit for bit."""
    d = demand(pos_ref=(0.1, 0.1, 0.0))
    assert d.pitch_rad == -math.atan(PAPER.kp_x * 0.1 / G)
    assert d.roll_rad == math.atan(-PAPER.kp_y * 0.1 / G)


def test_custom_tilt_limit():
    """A smaller tilt limit (10 deg) is honoured on the tilt angle; equal demands stay equal."""
    g = replace(PAPER, tilt_max_rad=math.radians(10.0))
    d = demand(pos_ref=(5.0, 5.0, 0.0), gains=g)
    assert _tilt(d) == pytest.approx(math.radians(10.0), abs=1e-6)
    assert d.roll_rad == pytest.approx(-d.pitch_rad)


def test_acceleration_feed_forward_gives_the_reference_acceleration_with_no_error():
    """POS_ACC_FF: on a reference it follows exactly (no error, matched velocity and, for the xy Kdd
    term, matched measured acceleration), the demand is the reference acceleration itself: north
    2 m/s^2 pitches to -atan(2 / g), east rolls to +atan(2 / g), up 1 m/s^2 adds m * 1 N of thrust."""
    g = replace(PositionGains(), vel_ff=1.0, acc_ff=1.0)
    an, ae = (2.0, 0.0, 0.0), (0.0, 2.0, 0.0)
    north = PositionPid(g).update(ZERO, ZERO, an, 0.0, 0.0, 0.0, ZERO, ZERO, 0.0, an)
    east = PositionPid(g).update(ZERO, ZERO, ae, 0.0, 0.0, 0.0, ZERO, ZERO, 0.0, ae)
    up = PositionPid(g).update(ZERO, ZERO, ZERO, 0.0, 0.0, 0.0, ZERO, ZERO, 0.0, (0.0, 0.0, -1.0))
    assert north.pitch_rad == pytest.approx(-math.atan(2.0 / G)) and north.roll_rad == pytest.approx(0.0)
    assert east.roll_rad == pytest.approx(math.atan(2.0 / G)) and east.pitch_rad == pytest.approx(0.0)
    assert up.thrust_n == pytest.approx(M * (G + 1.0))
    # And facing east (yaw 90 deg) a northward acceleration is to the left: roll left
    left = PositionPid(g).update(ZERO, ZERO, an, math.pi / 2, 0.0, 0.0, ZERO, ZERO, 0.0, an)
    assert left.roll_rad == pytest.approx(-math.atan(2.0 / G)) and left.pitch_rad == pytest.approx(0.0, abs=1e-12)


def test_acceleration_feed_forward_is_off_in_the_paper_gains():
    """The paper preset has no acceleration feed-forward: a reference acceleration changes nothing."""
    a = demand(pos_ref=(0.1, 0.0, 0.0))
    b = PositionPid(PAPER).update(ZERO, ZERO, ZERO, 0.0, 0.0, 0.0, (0.1, 0.0, 0.0), ZERO, 0.0, (3.0, 1.0, -2.0),
                                  (5.0, 5.0, 5.0))
    assert a == b
    assert ParamStore("paper")["POS_ACC_FF"] == 0.0 and ParamStore("tuned")["POS_ACC_FF"] == 1.0


def test_jerk_gives_the_tilt_rate_feed_forward_with_the_right_signs():
    """The reference jerk is fed forward as the rate of the feed-forward tilt: a growing northward
    acceleration pitches down (negative pitch rate), a growing eastward one rolls right."""
    g = replace(PositionGains(), vel_ff=1.0, acc_ff=1.0)
    d = PositionPid(g).update(ZERO, ZERO, ZERO, 0.0, 0.0, 0.0, ZERO, ZERO, 0.0, ZERO, (G, 0.0, 0.0))
    assert d.pitch_rate_rad_s == pytest.approx(-1.0) and d.roll_rate_rad_s == pytest.approx(0.0)
    d = PositionPid(g).update(ZERO, ZERO, ZERO, 0.0, 0.0, 0.0, ZERO, ZERO, 0.0, ZERO, (0.0, G, 0.0))
    assert d.roll_rate_rad_s == pytest.approx(1.0) and d.pitch_rate_rad_s == pytest.approx(0.0)


# -- feed-forward, window, clamp --------------------------------------------------------------

def test_velocity_feed_forward_removes_damping_against_matched_reference_velocity():
    """POS_VEL_FF = 1: v -> v - v_ref, so following the reference at its own speed is not braked."""
    vel = (0.01, -0.02, 0.03)
    # Given the vehicle on the reference and moving with the reference velocity
    # When feed-forward is off (the paper), the damping term brakes against the motion
    off = demand(vel=vel, vel_ref=vel)
    # (moving north and west, descending at 0.03 m/s: nose up, roll right, more thrust)
    assert off.pitch_rad > 0.0 and off.roll_rad > 0.0 and off.thrust_n > M * G
    # When it is on, the demand is the level hover demand
    on = demand(vel=vel, vel_ref=vel, gains=replace(PAPER, vel_ff=1.0))
    assert on.roll_rad == pytest.approx(0.0, abs=1e-12)
    assert on.pitch_rad == pytest.approx(0.0, abs=1e-12)
    assert on.thrust_n == pytest.approx(M * G)


def test_integration_window_freezes_integrators_outside_window():
    """POS_I_WIN_M: the integrators only run while the error is within the window."""
    g = replace(PAPER, i_window_m=0.05)
    # Given a 0.1 m forward error (outside the 5 cm window)
    pid = PositionPid(g)
    first = demand(pos_ref=(0.1, 0.0, -0.1), gains=g, dt=DT, pid=pid)
    for _ in range(200):
        last = demand(pos_ref=(0.1, 0.0, -0.1), gains=g, dt=DT, pid=pid)
    # Then the demand does not creep: nothing was integrated
    assert last == first
    assert last.pitch_rad == pytest.approx(-math.atan(10.0 * 0.1 / G))
    # And inside the window (0.02 m) it does integrate: the demand grows over time
    pid = PositionPid(g)
    first = demand(pos_ref=(0.02, 0.0, -0.02), gains=g, dt=DT, pid=pid)
    for _ in range(200):
        last = demand(pos_ref=(0.02, 0.0, -0.02), gains=g, dt=DT, pid=pid)
    assert last.pitch_rad < first.pitch_rad
    assert last.thrust_n > first.thrust_n
    # Expected after 201 updates of 20 ms: i = e * 4.02 s
    assert last.pitch_rad == pytest.approx(-math.atan(10.0 * (0.02 + 0.1 * 0.02 * 201 * DT) / G))


def test_zero_window_integrates_always():
    """POS_I_WIN_M = 0 (paper): the integrator runs for any error size."""
    pid = PositionPid(PAPER)
    first = demand(pos_ref=(0.3, 0.0, 0.0), dt=DT, pid=pid)
    second = demand(pos_ref=(0.3, 0.0, 0.0), dt=DT, pid=pid)
    assert second.pitch_rad < first.pitch_rad


def test_integrator_clamp_bounds_the_integral_action():
    """POS_I_LIM clamps each integrator: the demand settles at Kp (e + Ki lim)."""
    # Given a persistent 1 cm error integrated far beyond the 5 m s clamp (1000 s)
    pid = PositionPid(PAPER)
    for _ in range(1000):
        d = demand(pos_ref=(0.01, 0.0, -0.01), dt=1.0, pid=pid)
    # Then the pitch and thrust demands are those of a clamped integral
    i = PAPER.i_limit
    assert d.pitch_rad == pytest.approx(-math.atan(10.0 * (0.01 + 0.1 * i) / G))
    assert d.thrust_n == pytest.approx(M * (G + 10.0 * (0.01 + 0.1 * i) / 11.0))


def test_reset_clears_integrators():
    """reset() returns the loop to its fresh-start output."""
    pid = PositionPid(PAPER)
    for _ in range(50):
        demand(pos_ref=(0.01, 0.02, -0.03), dt=DT, pid=pid)
    pid.reset()
    assert demand(pos_ref=(0.01, 0.02, -0.03), pid=pid) == demand(pos_ref=(0.01, 0.02, -0.03))


# -- NaN handling -----------------------------------------------------------------------------

NAN = float("nan")
HORIZONTAL_NAN_CASES = {
    "pos_n": dict(pos=(NAN, 0.0, 0.0)),
    "pos_e": dict(pos=(0.0, NAN, 0.0)),
    "vel_n": dict(vel=(NAN, 0.0, 0.0)),
    "acc_e": dict(acc=(0.0, NAN, 0.0)),
    "yaw": dict(yaw=NAN),
    "ref_n": dict(pos_ref=(NAN, 0.0, 0.0)),
}


@pytest.mark.parametrize("case", list(HORIZONTAL_NAN_CASES))
def test_nan_horizontal_input_gives_level_finite_demand(case):
    """A NaN in the horizontal state/reference gives a level (0, 0) attitude demand, finite thrust."""
    # Given a NaN in one horizontal input
    d = demand(**HORIZONTAL_NAN_CASES[case])
    # Then the demand is finite, level and bounded (the intent of the code's isfinite guard)
    assert all(math.isfinite(v) for v in d)
    assert d.roll_rad == 0.0 and d.pitch_rad == 0.0
    assert 0.0 <= d.thrust_n <= PAPER.thrust_max_n


@pytest.mark.parametrize("case", list(HORIZONTAL_NAN_CASES))
def test_nan_horizontal_input_does_not_leak_nan(case):
    """Whatever the angles, a NaN horizontal input never leaks NaN into the demand."""
    d = demand(**HORIZONTAL_NAN_CASES[case])
    assert all(math.isfinite(v) for v in d)
    assert abs(d.roll_rad) <= PAPER.tilt_max_rad and abs(d.pitch_rad) <= PAPER.tilt_max_rad
    assert 0.0 <= d.thrust_n <= PAPER.thrust_max_n


@pytest.mark.parametrize("kw", [dict(pos=(0.0, 0.0, NAN)), dict(vel=(0.0, 0.0, NAN)), dict(roll=NAN),
                                dict(pitch=NAN)])
def test_nan_vertical_or_attitude_input_gives_level_hover_thrust(kw):
    """A NaN in the height channel or the tilt is no measurement: level demand at hover thrust m g
    (never a motor cut, never NaN)."""
    d = demand(pos_ref=(0.01, 0.0, 0.0), **kw)
    assert d.thrust_n == pytest.approx(PAPER.mass_kg * PAPER.gravity_m_s2)
    assert d.roll_rad == 0.0 and d.pitch_rad == 0.0


@pytest.mark.parametrize("kw", [dict(pos=(NAN, 0.0, 0.0)), dict(pos=(0.0, 0.0, NAN))])
def test_single_nan_sample_does_not_poison_later_demands(kw):
    """After one NaN sample, the next valid sample gives the same demand as a fresh controller."""
    # Given a controller that saw one NaN sample
    pid = PositionPid(PAPER)
    demand(pos_ref=(0.1, 0.0, -0.1), dt=DT, pid=pid, **kw)
    # When a valid sample follows
    d = demand(pos_ref=(0.1, 0.0, -0.1), dt=DT, pid=pid)
    # Then it matches a fresh controller's first output (the NaN left no trace)
    fresh = demand(pos_ref=(0.1, 0.0, -0.1), dt=DT)
    assert d.roll_rad == pytest.approx(fresh.roll_rad, abs=1e-9)
    assert d.pitch_rad == pytest.approx(fresh.pitch_rad, abs=1e-9)
    assert d.thrust_n == pytest.approx(fresh.thrust_n, rel=1e-6)


def test_the_integrators_wait_until_the_reference_has_rested_for_i_rest_s():
    """POS_I_VREF: a staircase of short moves with rests shorter than I_REST_S (a streamed end-effector
    target, paced by wall clock, in vehicle time) is a motion: nothing is integrated in its rests."""
    g = replace(PAPER, i_vref_m_s=0.01)
    pid = PositionPid(g)
    pid.rest_s = 0.0  # the reference has just moved
    moving, resting = (0.1, 0.0, 0.0), ZERO
    # Given a 2 cm error and a reference that moves for 60 ms, then rests 300 ms, five times
    for _ in range(5):
        for _ in range(3):
            demand(pos_ref=(0.02, 0.0, 0.0), vel_ref=moving, gains=g, dt=DT, pid=pid)
        for _ in range(15):
            demand(pos_ref=(0.02, 0.0, 0.0), vel_ref=resting, gains=g, dt=DT, pid=pid)
    # Then the integrators are still empty
    assert (pid.i_fwd, pid.i_left, pid.i_up) == (0.0, 0.0, 0.0)
    # And once the reference has rested for I_REST_S they integrate the error
    n = int(round(I_REST_S / DT)) + 25
    for _ in range(n):
        demand(pos_ref=(0.02, 0.0, 0.0), vel_ref=resting, gains=g, dt=DT, pid=pid)
    integrating = n - (int(round(I_REST_S / DT)) - 15)  # the last rest of the staircase counts
    assert pid.i_fwd == pytest.approx(0.02 * integrating * DT, rel=0.1)
