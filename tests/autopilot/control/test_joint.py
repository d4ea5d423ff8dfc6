"""Behaviour of the joint loop, eq. (19): tau = Kp [Kp1 (q_ref - q) - Kd q_dot] + tau_ff, clamped.

Conventions pinned here (autopilot/control/joint.py docstring, CONTROL_NOTES 7): series form
(P = Kp Kp1 = 50 N m/rad, D = Kp Kd = 0.1 N m s/rad), additive feed-forward, servo clamp,
NaN -> 0, and the loop-rate decision: a zero-order-hold PD on an inertia is exactly marginal when
D = P T / 2, which the paper's gains hit at 250 Hz, hence SCH_JNT_HZ = 500.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.joint import joint_pd
from autopilot.params import ParamStore

P = ParamStore("paper")
KP, KP1, KD = P["JNT_KP"], P["JNT_KP1"], P["JNT_KD"]  # 1, 50, 0.1
TAU_MAX = P["AM_TAU_MAX_NM"]
NAN = float("nan")


def paper_pd(q_ref, q, qdot, tau_ff=0.0, tau_max=TAU_MAX):
    return joint_pd(q_ref, q, qdot, KP, KP1, KD, tau_ff, tau_max)


def effective_gains(kp, kp1, kd) -> tuple[float, float]:
    """(P, D) as seen by the plant, probed through joint_pd (no clamp)."""
    p = -joint_pd(0.0, 1e-3, 0.0, kp, kp1, kd, 0.0, 1e9) / 1e-3
    d = -joint_pd(0.0, 0.0, 1e-3, kp, kp1, kd, 0.0, 1e9) / 1e-3
    return p, d


def test_effective_gains_are_series_products():
    """Series form: P = Kp Kp1 and D = Kp Kd (not Kp1 and Kd alone)."""
    assert effective_gains(KP, KP1, KD) == pytest.approx((50.0, 0.1))
    # Doubling the outer Kp doubles both P and D
    assert effective_gains(2.0, 50.0, 0.1) == pytest.approx((100.0, 0.2))
    assert effective_gains(2.0, 25.0, 0.05) == pytest.approx((50.0, 0.1))


def test_positive_error_gives_positive_torque_and_rate_is_damped():
    """A reference above the angle drives the joint up; positive joint rate gives negative torque."""
    assert paper_pd(0.01, 0.0, 0.0) == pytest.approx(50.0 * 0.01)
    assert paper_pd(0.0, 0.0, 1.0) == pytest.approx(-0.1)
    assert paper_pd(0.0, 0.01, 0.0) == pytest.approx(-0.5)


def test_feed_forward_is_added():
    """tau_ff (gravity feed-forward when JNT_GFF = 1) adds to the PD output before the clamp."""
    assert paper_pd(0.0, 0.0, 0.0, tau_ff=0.1) == pytest.approx(0.1)
    assert paper_pd(0.01, 0.0, 0.0, tau_ff=-0.2) == pytest.approx(0.5 - 0.2)


@pytest.mark.parametrize("err,expected", [(1.0, TAU_MAX), (-1.0, -TAU_MAX)])
def test_output_is_clamped_to_servo_limit(err, expected):
    """The torque is clamped to +-AM_TAU_MAX_NM (50 N m/rad * 1 rad would be 50 N m)."""
    assert paper_pd(err, 0.0, 0.0) == expected


def test_feed_forward_is_inside_the_clamp():
    """The clamp holds for PD + feed-forward together."""
    assert paper_pd(0.04, 0.0, 0.0, tau_ff=1.0) == TAU_MAX  # 2.0 + 1.0 > 2.5
    assert paper_pd(0.0, 0.0, 0.0, tau_ff=-10.0) == -TAU_MAX


@pytest.mark.parametrize("args", [(NAN, 0.0, 0.0, 0.0), (0.0, NAN, 0.0, 0.0), (0.0, 0.0, NAN, 0.0),
                                  (0.0, 0.0, 0.0, NAN), (math.inf, math.inf, 0.0, 0.0)])
def test_nan_gives_zero_torque(args):
    """NaN anywhere in the inputs (also inf - inf) gives zero torque, never NaN."""
    q_ref, q, qdot, ff = args
    assert paper_pd(q_ref, q, qdot, tau_ff=ff) == 0.0


def test_infinite_error_is_clamped_not_nan():
    """An infinite error saturates (it is not NaN)."""
    assert paper_pd(math.inf, 0.0, 0.0) == TAU_MAX
    assert paper_pd(0.0, math.inf, 0.0) == -TAU_MAX


# -- discrete stability of the zero-order-hold loop -------------------------------------------

def zoh_closed_loop(p: float, d: float, inertia: float, period_s: float) -> np.ndarray:
    """Exact ZOH discretisation of I x'' = tau with tau = -P x - D x' held over T:
    x_{k+1} = A x_k + B tau_k, A = [[1, T], [0, 1]], B = [T^2 / (2 I), T / I]; closed loop A - B K."""
    T = period_s
    A = np.array([[1.0, T], [0.0, 1.0]])
    B = np.array([[T * T / (2.0 * inertia)], [T / inertia]])
    K = np.array([[p, d]])
    return A - B @ K


def spectral_radius(M: np.ndarray) -> float:
    return float(max(abs(np.linalg.eigvals(M))))


def test_zoh_discretisation_matches_fine_substepping():
    """The 2x2 map is the exact ZOH of the double integrator (checked against 10^4 Euler substeps)."""
    p, d = effective_gains(KP, KP1, KD)
    inertia, T = 0.0026 + 1e-3, 0.002
    x, v = 0.01, -0.2
    tau = joint_pd(0.0, x, v, KP, KP1, KD, 0.0, 1e9)  # held over the period
    n = 10_000
    h = T / n
    xs, vs = x, v
    for _ in range(n):
        xs += vs * h + 0.5 * tau / inertia * h * h
        vs += tau / inertia * h
    expected = zoh_closed_loop(p, d, inertia, T) @ np.array([x, v])
    assert (xs, vs) == pytest.approx(tuple(expected), rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("inertia", [1e-3, 3.6e-3, 1e-2, 0.1])
def test_zoh_pd_is_exactly_marginal_when_d_equals_p_t_over_2(inertia):
    """det(A - BK) = 1 - (T / I)(D - P T / 2): at D = P T / 2 the spectral radius is 1 for any I."""
    # Given P = 50 and the period with D = P T / 2 = 0.1, i.e. T = 4 ms (250 Hz)
    p, d = effective_gains(KP, KP1, KD)
    T = 2.0 * d / p
    assert T == pytest.approx(1.0 / 250.0)
    # Then the discrete closed loop sits on the unit circle, independent of the inertia
    M = zoh_closed_loop(p, d, inertia, T)
    assert np.linalg.det(M) == pytest.approx(1.0, abs=1e-12)
    assert spectral_radius(M) == pytest.approx(1.0, abs=1e-9)


def test_paper_joint_gains_stable_at_500_hz_and_not_asymptotically_stable_at_250_hz():
    """With armature (I = 0.0026 + 1e-3 kg m^2) the paper's joint PD is stable at 500 Hz, marginal at 250 Hz."""
    p, d = effective_gains(KP, KP1, KD)
    inertia = 0.0026 + 1e-3
    rho_500 = spectral_radius(zoh_closed_loop(p, d, inertia, 1.0 / 500.0))
    rho_250 = spectral_radius(zoh_closed_loop(p, d, inertia, 1.0 / 250.0))
    assert rho_500 < 0.99
    assert rho_500 == pytest.approx(math.sqrt(1.0 - (0.002 / inertia) * (d - p * 0.002 / 2.0)))
    assert rho_250 >= 1.0 - 1e-9


def test_simulated_joint_loop_decays_at_500_hz_and_does_not_at_250_hz():
    """Stepping joint_pd itself through the ZOH plant: the error decays at 500 Hz, persists at 250 Hz."""
    inertia = 0.0026 + 1e-3

    def final_amplitude(rate_hz: float, duration_s: float = 2.0) -> float:
        T = 1.0 / rate_hz
        x, v = 0.01, 0.0
        for _ in range(int(duration_s * rate_hz)):
            tau = joint_pd(0.0, x, v, KP, KP1, KD, 0.0, TAU_MAX)
            x, v = x + v * T + 0.5 * tau / inertia * T * T, v + tau / inertia * T
        return math.hypot(x, v * math.sqrt(inertia / (KP * KP1)))  # energy-like norm

    assert final_amplitude(500.0) < 1e-3 * 0.01
    assert final_amplitude(250.0) > 0.5 * 0.01


def test_default_joint_loop_rate_is_500_hz():
    """SCH_JNT_HZ defaults to 500 Hz, twice the 250 Hz at which the paper's joint gains are marginal."""
    assert P["SCH_JNT_HZ"] == 500
    assert ParamStore("tuned")["SCH_JNT_HZ"] == 500
