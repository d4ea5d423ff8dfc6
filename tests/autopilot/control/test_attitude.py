"""Behaviour of the attitude laws: eq. (15) roll/pitch PD and eq. (16) yaw PID (series form).

Conventions pinned here (autopilot/control/attitude.py docstring, CONTROL_NOTES 2 and 4):
tau_x = U_roll and tau_y = U_pitch in FRD, the D term acts on the body rate inside the bracket
(D = Kp Kd), tau_z = -U_yaw (the only stabilising reading of the printed Kp = -3), the yaw error
is wrapped, and the yaw integrator is clamped.
"""

from __future__ import annotations

import math

import pytest

from autopilot.control.attitude import YawPid, roll_pitch_pd, wrap_pi
from autopilot.params import ParamStore

# The paper's gains (section IV), as the `paper` preset declares them.
P = ParamStore("paper")
KP_RP, KD_RP = P["ATT_RP_P"], P["ATT_RP_D"]  # 5, 5
KP_Y, KI_Y, KD_Y, I_LIM_Y = P["ATT_Y_P"], P["ATT_Y_I"], P["ATT_Y_D"], P["ATT_Y_I_LIM"]  # -3, 0.001, 0.01
IZZ_PAPER = 2.48  # kg m^2, the paper's yaw inertia
DT_ATT = 1.0 / P["SCH_ATT_HZ"]  # 250 Hz


def paper_yaw_pid() -> YawPid:
    return YawPid(KP_Y, KI_Y, KD_Y, I_LIM_Y)


# -- roll / pitch, eq. (15) ------------------------------------------------------------------

def test_positive_roll_error_gives_positive_roll_torque():
    """tau_x = U_roll in FRD: a positive roll error (setpoint right-wing-down of the state) rolls right."""
    # Given a roll setpoint 0.1 rad above the current roll and no body rate
    # When the PD runs
    tau_x, tau_y = roll_pitch_pd(0.1, 0.0, 0.0, 0.0, KP_RP, KD_RP)
    # Then the roll torque is positive and proportional to Kp, and pitch is untouched
    assert tau_x == pytest.approx(KP_RP * 0.1)
    assert tau_y == 0.0


def test_positive_pitch_error_gives_positive_pitch_torque():
    """tau_y = U_pitch in FRD: a positive (nose-up) pitch error gives a nose-up torque."""
    # Given a pitch error of +0.05 rad
    tau_x, tau_y = roll_pitch_pd(0.0, 0.05, 0.0, 0.0, KP_RP, KD_RP)
    # Then only tau_y responds, with the same sign
    assert tau_y == pytest.approx(KP_RP * 0.05)
    assert tau_x == 0.0


@pytest.mark.parametrize("rate", [0.2, -0.7])
def test_body_rate_is_damped_with_gain_kp_times_kd(rate):
    """Series form: the D term acts on the body rate inside the bracket, torque = -Kp Kd rate."""
    # Given zero angle error and a body rate on both axes
    tau_x, tau_y = roll_pitch_pd(0.0, 0.0, rate, rate, KP_RP, KD_RP)
    # Then the torque opposes the rate with magnitude Kp * Kd * |rate| (25 |rate| for the paper),
    # not Kd * |rate| as a parallel reading would give
    assert tau_x == pytest.approx(-KP_RP * KD_RP * rate)
    assert tau_y == pytest.approx(-KP_RP * KD_RP * rate)
    assert math.copysign(1.0, tau_x) == -math.copysign(1.0, rate)


# -- yaw, eq. (16) ---------------------------------------------------------------------------

def test_paper_yaw_gain_gives_positive_yaw_torque_for_positive_error():
    """tau_z = -U_yaw: with Kp = -3 a positive yaw error yields a positive (nose-right) torque."""
    # Given the paper's yaw PID, a setpoint 0.2 rad to the right of the heading, no rate
    pid = paper_yaw_pid()
    # When one update runs
    tau_z = pid.update(0.2, 0.0, 0.0, DT_ATT)
    # Then the torque turns the nose towards the setpoint: -Kp (e + Ki int e) > 0
    assert tau_z > 0.0
    assert tau_z == pytest.approx(-KP_Y * (0.2 + KI_Y * 0.2 * DT_ATT))


def test_yaw_rate_damping_sign_and_magnitude():
    """The yaw D term acts on the body rate r: torque = Kp Kd r = -0.03 r for the paper gains."""
    # Given zero yaw error and a positive yaw rate
    pid = paper_yaw_pid()
    tau_z = pid.update(0.0, 0.0, 1.0, DT_ATT)
    # Then the torque opposes the rate, magnitude |Kp| Kd
    assert tau_z == pytest.approx(KP_Y * KD_Y * 1.0)
    assert tau_z < 0.0


def _yaw_closed_loop(sign: float, psi0: float, duration_s: float) -> list[float]:
    """Yaw error history of a rigid body Izz psi'' = tau_z, tau_z = sign * (-U_yaw) from YawPid,
    symplectic Euler at the attitude rate (pure Python)."""
    pid = paper_yaw_pid()
    psi, r = psi0, 0.0
    errors = []
    for _ in range(int(round(duration_s / DT_ATT))):
        tau_z = sign * pid.update(0.0, psi, r, DT_ATT)
        r += tau_z / IZZ_PAPER * DT_ATT
        psi += r * DT_ATT
        errors.append(psi)
        if abs(psi) > 1e3:
            break
    return errors


def test_yaw_loop_converges_with_minus_u_and_diverges_with_plus_u():
    """tau_z = -U_yaw is stabilising with Kp = -3 on Izz = 2.48; tau_z = +U_yaw diverges."""
    # Given a 0.1 rad yaw offset on the paper's yaw inertia
    psi0 = 0.1
    # When the loop runs with the implemented sign (tau_z = -U) for 60 s
    good = _yaw_closed_loop(+1.0, psi0, 60.0)
    # Then the error never grows beyond its start and its envelope shrinks (the printed gains give
    # a damping ratio of only about 0.005: it rings, slowly decaying)
    n10 = int(10.0 / DT_ATT)
    assert max(abs(e) for e in good) <= psi0 * 1.001
    first, last = max(abs(e) for e in good[:n10]), max(abs(e) for e in good[-n10:])
    assert last < 0.85 * first
    # And when the sign is flipped (tau_z = +U) the same offset runs away within a few seconds
    bad = _yaw_closed_loop(-1.0, psi0, 10.0)
    assert max(abs(e) for e in bad) > 50.0 * psi0


def test_paper_yaw_gains_ring_with_damping_ratio_about_0_005():
    """D = Kp Kd on r: on Izz = 2.48 the printed yaw gains give a damping ratio near 0.005 (notes 4)."""
    # Given the implemented loop (tau_z = -U) released from a 0.1 rad offset
    errs = _yaw_closed_loop(+1.0, 0.1, 60.0)
    # When the positive peaks are collected
    peaks = [errs[i] for i in range(1, len(errs) - 1) if errs[i - 1] < errs[i] >= errs[i + 1] and errs[i] > 0]
    assert len(peaks) >= 5
    # Then the logarithmic decrement per period gives zeta = delta / (2 pi), close to the analytic
    # value zeta = |Kp| Kd / (2 sqrt(|Kp| Izz)) (the symplectic integrator adds no damping)
    n = len(peaks) - 1
    delta = math.log(peaks[0] / peaks[-1]) / n
    zeta = delta / (2.0 * math.pi)
    zeta_analytic = abs(KP_Y) * KD_Y / (2.0 * math.sqrt(abs(KP_Y) * IZZ_PAPER))
    assert zeta_analytic == pytest.approx(0.0055, abs=5e-4)
    assert zeta == pytest.approx(zeta_analytic, rel=0.25)


def test_wrap_pi_range():
    """wrap_pi maps onto [-pi, pi): pi itself becomes -pi, 3 pi / 2 becomes -pi / 2."""
    assert wrap_pi(math.pi) == pytest.approx(-math.pi)
    assert wrap_pi(1.5 * math.pi) == pytest.approx(-0.5 * math.pi)
    assert wrap_pi(-1.5 * math.pi) == pytest.approx(0.5 * math.pi)
    assert wrap_pi(0.3) == pytest.approx(0.3)
    for k in range(-7, 8):
        a = wrap_pi(0.25 + k * math.pi)
        assert -math.pi <= a < math.pi


def test_yaw_error_wraps_the_short_way():
    """The yaw error is wrapped: setpoint 350 deg with heading 10 deg is -20 deg, not +340 deg."""
    # Given a setpoint at 350 deg and a heading at 10 deg
    pid = paper_yaw_pid()
    # When the PID runs once
    tau_z = pid.update(math.radians(350.0), math.radians(10.0), 0.0, DT_ATT)
    # Then it turns left (negative torque) as for a -20 deg error, with the -20 deg magnitude
    e = math.radians(-20.0)
    assert wrap_pi(math.radians(350.0) - math.radians(10.0)) == pytest.approx(e)
    assert tau_z < 0.0
    assert tau_z == pytest.approx(-KP_Y * (e + KI_Y * e * DT_ATT))
    # And the integrator accumulated the wrapped error, not 340 deg
    assert pid.integral == pytest.approx(e * DT_ATT)


@pytest.mark.parametrize("err", [1.0, -1.0])
def test_yaw_integrator_is_clamped(err):
    """ATT_Y_I_LIM clamps the yaw integrator; the torque then stays at -Kp (e + Ki lim)."""
    # Given a persistent 1 rad yaw error (far longer than the clamp allows: 1 rad * 100 s)
    pid = YawPid(KP_Y, 0.5, 0.0, I_LIM_Y)
    for _ in range(10_000):
        tau_z = pid.update(err, 0.0, 0.0, 0.01)
    # Then the integral sits at the clamp and the torque is bounded accordingly
    assert pid.integral == pytest.approx(math.copysign(I_LIM_Y, err))
    assert tau_z == pytest.approx(-KP_Y * (err + 0.5 * math.copysign(I_LIM_Y, err)))
    # And it unwinds as soon as the error changes sign (no extra wind-up stored beyond the clamp)
    pid.update(-err, 0.0, 0.0, 0.01)
    assert abs(pid.integral) < I_LIM_Y


def test_yaw_reset_clears_integrator():
    """reset() zeroes the integrator: the next output is the pure P + D response."""
    pid = paper_yaw_pid()
    for _ in range(100):
        pid.update(0.5, 0.0, 0.0, 0.01)
    pid.reset()
    assert pid.integral == 0.0
    assert pid.update(0.0, 0.0, 0.0, 0.01) == pytest.approx(0.0)


def test_single_nan_yaw_sample_does_not_poison_the_integrator():
    """After one NaN yaw sample, the next valid sample gives a finite torque as from a fresh PID."""
    # Given a yaw PID that saw one NaN heading
    pid = paper_yaw_pid()
    pid.update(0.1, float("nan"), 0.0, DT_ATT)
    # When a valid sample follows
    tau_z = pid.update(0.1, 0.0, 0.0, DT_ATT)
    # Then the torque is finite and the same as a fresh controller's
    assert math.isfinite(tau_z)
    assert tau_z == pytest.approx(paper_yaw_pid().update(0.1, 0.0, 0.0, DT_ATT), rel=1e-3)
