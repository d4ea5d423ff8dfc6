"""Behaviour of the closed-loop inverse kinematics, eq. (14) with its sign restored.

    gamma_dot_r = J_gamma^+ ( T_A (x_dot_d + K e) - J_sigma sigma_dot ),   e = x_e,d - x_e,r

Conventions pinned here (autopilot/control/clik.py docstring, CONTROL_NOTES 8): J_gamma has rank 5;
the error sign (+K e drives the reference towards the target); the EE roll error is dropped; the
pseudo-inverse needs a tolerance (CLIK_PINV_TOL), without one the zero singular value is inverted;
the reference converges at the gain K; joint references stay inside AM_Q limits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import autopilot.control.clik as clik_module
from autopilot.control.clik import Clik, ee_state, pinv_tol
from autopilot.kinematics import ArmGeometry, T_euler, clik_jacobians
from autopilot.params import ParamStore

P = ParamStore("paper")
GEOM = ArmGeometry.from_params(P)
K_POS, K_ATT, RTOL = P["CLIK_K_POS"], P["CLIK_K_ATT"], P["CLIK_PINV_TOL"]
DT = 1.0 / P["SCH_CLIK_HZ"]  # 50 Hz
ZERO6 = np.zeros(6)

# A generic (non-singular-looking) reference state: gamma = [x, y, z (NED), yaw, q1, q2].
GAMMA0 = np.array([0.5, -0.2, -1.0, 0.4, 0.3, 0.5])


def paper_clik(rtol: float = RTOL, gamma0=GAMMA0, q_lim=(P["AM_Q_MIN_RAD"], P["AM_Q_MAX_RAD"])) -> Clik:
    c = Clik(GEOM, K_POS, K_ATT, rtol, *q_lim)
    c.reset(gamma0)
    return c


@pytest.mark.parametrize("seed", range(6))
def test_j_gamma_has_rank_5_everywhere(seed):
    """J_gamma (6x6) has rank 5 for this planar arm: one singular value is ~1e-17, the rest O(1)."""
    rng = np.random.default_rng(seed)
    yaw, pitch, roll = rng.uniform(-math.pi, math.pi), rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6)
    q = rng.uniform(-1.2, 1.2, 2)
    J_gamma, J_sigma = clik_jacobians(yaw, pitch, roll, q, GEOM)
    assert J_gamma.shape == (6, 6) and J_sigma.shape == (6, 2)
    s = np.linalg.svd(J_gamma, compute_uv=False)
    assert s[4] > 0.1
    assert s[5] < 1e-12
    assert np.linalg.matrix_rank(J_gamma, tol=1e-9) == 5


def test_left_null_space_at_hover_is_ee_roll_about_world_x():
    """At hover (yaw 0, level) the unreachable EE twist direction is angular velocity about world x."""
    J_gamma, _ = clik_jacobians(0.0, 0.0, 0.0, (0.3, -0.4), GEOM)
    u = np.zeros(6)
    u[3] = 1.0  # world x angular velocity
    assert np.allclose(u @ J_gamma, 0.0, atol=1e-14)


def test_pinv_tol_drops_singular_values_below_the_relative_tolerance():
    """pinv_tol cuts singular values below rtol * sigma_max and inverts those above."""
    J = np.diag([1.0, 1e-8])
    assert pinv_tol(J, 1e-6) == pytest.approx(np.diag([1.0, 0.0]))
    assert pinv_tol(J, 1e-10) == pytest.approx(np.diag([1.0, 1e8]))


def _ee_velocity(gamma, sigma, gdot, sigma_dot):
    J_gamma, J_sigma = clik_jacobians(gamma[3], sigma[0], sigma[1], gamma[4:6], GEOM)
    return J_gamma @ np.asarray(gdot) + J_sigma @ np.asarray(sigma_dot)


@pytest.mark.parametrize("sigma,sigma_dot", [((0.0, 0.0), (0.0, 0.0)), ((0.08, -0.05), (0.2, -0.3))])
def test_step_target_moves_ee_reference_towards_target_at_rate_k_e(sigma, sigma_dot):
    """Sign restored: the EE velocity J_gamma gamma_dot + J_sigma sigma_dot equals +K e for position."""
    # Given a reference state, measured tilt (pitch, roll) and tilt rates, and a step target
    clik = paper_clik()
    p0, ypr0 = ee_state(GAMMA0, sigma[0], sigma[1], GEOM)
    target = p0 + np.array([0.1, -0.05, 0.08])
    # When one CLIK update runs (no desired velocity: a step)
    out = clik.update(target, (ypr0[0] + 0.1, ypr0[1] - 0.05, 0.0), ZERO6, sigma, sigma_dot, DT)
    # Then the rate is finite and the error is target minus the reference's forward kinematics
    gdot = np.array(out.gamma_dot_r)
    assert np.all(np.isfinite(gdot))
    assert out.error[:3] == pytest.approx(list(target - p0))
    # And the EE reference moves straight at the target with speed K |e| (the tilt motion compensated)
    v = _ee_velocity(GAMMA0, sigma, gdot, sigma_dot)
    assert v[:3] == pytest.approx(list(K_POS * (target - p0)), abs=1e-9)
    # And gamma_r advanced by one Euler step
    assert np.array(out.gamma_r) == pytest.approx(GAMMA0 + gdot * DT)


def test_level_attitude_errors_map_to_euler_rates_at_gain_k():
    """At level, the EE angular velocity is T(yaw, pitch) [K e_yaw, K e_pitch, 0] (roll row dropped)."""
    clik = paper_clik()
    p0, ypr0 = ee_state(GAMMA0, 0.0, 0.0, GEOM)
    out = clik.update(p0, (ypr0[0] + 0.1, ypr0[1] - 0.05, 0.0), ZERO6, (0.0, 0.0), (0.0, 0.0), DT)
    v = _ee_velocity(GAMMA0, (0.0, 0.0), out.gamma_dot_r, (0.0, 0.0))
    expected = T_euler(ypr0[0], ypr0[1]) @ np.array([K_ATT * 0.1, K_ATT * -0.05, 0.0])
    assert v[3:] == pytest.approx(list(expected), abs=1e-9)
    assert v[:3] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)


def test_desired_velocity_is_fed_forward():
    """x_dot_d passes through: with zero error the EE reference moves at the desired velocity."""
    clik = paper_clik()
    p0, ypr0 = ee_state(GAMMA0, 0.0, 0.0, GEOM)
    xdot = np.array([0.2, -0.1, 0.05, 0.0, 0.0, 0.0])
    out = clik.update(p0, (ypr0[0], ypr0[1], 0.0), xdot, (0.0, 0.0), (0.0, 0.0), DT)
    v = _ee_velocity(GAMMA0, (0.0, 0.0), out.gamma_dot_r, (0.0, 0.0))
    assert v[:3] == pytest.approx(list(xdot[:3]), abs=1e-9)


def test_without_tolerance_the_reference_blows_up():
    """CLIK_PINV_TOL matters: rtol 1e-20 inverts the ~1e-17 singular value and gamma_dot explodes."""
    # Given a tilted vehicle (measured pitch and roll) and a step target with a pitch change
    sigma = (0.06, -0.04)
    p0, ypr0 = ee_state(GAMMA0, *sigma, GEOM)
    target = p0 + np.array([0.2, 0.1, -0.1])
    ypr_target = (ypr0[0] + 0.1, ypr0[1] + 0.05, 0.0)

    def max_rate(rtol: float, updates: int = 5) -> float:
        clik = paper_clik(rtol)
        worst = 0.0
        for _ in range(updates):
            gdot = np.array(clik.update(target, ypr_target, ZERO6, sigma, (0.0, 0.0), DT).gamma_dot_r)
            worst = max(worst, float(np.max(np.abs(gdot))) if np.all(np.isfinite(gdot)) else math.inf)
        return worst

    # When the pseudo-inverse has no tolerance, within a few updates gamma_dot is huge (or non-finite)
    assert max_rate(1e-20) > 1e6
    # And with the default tolerance it stays of the order of K |e|
    assert max_rate(RTOL) < 1.0


def test_without_tolerance_joint_references_are_thrown_to_the_limits():
    """rtol 1e-20: the exploding null-space rate throws the joint references onto their limits."""
    sigma = (0.06, -0.04)
    p0, ypr0 = ee_state(GAMMA0, *sigma, GEOM)
    for rtol, bound in ((1e-20, None), (RTOL, 0.05)):
        clik = paper_clik(rtol)
        for _ in range(5):
            clik.update(p0 + 0.1, (ypr0[0], ypr0[1] + 0.05, 0.0), ZERO6, sigma, (0.0, 0.0), DT)
        dq = np.abs(clik.gamma_r[4:] - GAMMA0[4:])
        if bound is None:
            assert np.any(np.isclose(np.abs(clik.gamma_r[4:]), P["AM_Q_MAX_RAD"]))
        else:
            assert np.all(dq < bound)


@pytest.mark.parametrize("sigma", [(0.0, 0.0), (0.05, 0.07)])
def test_ee_roll_target_is_ignored(sigma):
    """EE roll is not a task variable: a target roll (or roll rate) gives the same gamma_dot as none."""
    p0, ypr0 = ee_state(GAMMA0, *sigma, GEOM)
    target = p0 + np.array([0.05, 0.02, -0.03])
    a = paper_clik().update(target, (ypr0[0] + 0.05, ypr0[1], 0.0), ZERO6, sigma, (0.0, 0.0), DT)
    xdot_roll = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.7])
    b = paper_clik().update(target, (ypr0[0] + 0.05, ypr0[1], 0.4), xdot_roll, sigma, (0.0, 0.0), DT)
    assert b.gamma_dot_r == pytest.approx(a.gamma_dot_r, abs=1e-12)
    assert b.error[5] == 0.0


def test_clik_alone_converges_exponentially_at_rate_k():
    """Iterating CLIK with sigma fixed: e(t) ~ e0 exp(-K t) for position, yaw and pitch."""
    # Given a reachable target offset in position, yaw and pitch
    clik = paper_clik()
    p0, ypr0 = ee_state(GAMMA0, 0.0, 0.0, GEOM)
    target = p0 + np.array([0.1, -0.05, 0.08])
    ypr_t = (ypr0[0] + 0.1, ypr0[1] - 0.08, 0.0)
    e0 = np.array(clik.update(target, ypr_t, ZERO6, (0.0, 0.0), (0.0, 0.0), DT).error)
    # When CLIK runs alone for 3 s
    n = 150
    for _ in range(n):
        e = np.array(clik.update(target, ypr_t, ZERO6, (0.0, 0.0), (0.0, 0.0), DT).error)
    t = n * DT
    # Then every error component has decayed at rate ~K (forward Euler: (1 - K dt)^n)
    rate_pos = -math.log(np.linalg.norm(e[:3]) / np.linalg.norm(e0[:3])) / t
    rate_yaw = -math.log(e[3] / e0[3]) / t
    rate_pitch = -math.log(e[4] / e0[4]) / t
    assert rate_pos == pytest.approx(K_POS, rel=0.03)
    assert rate_yaw == pytest.approx(K_ATT, rel=0.03)
    assert rate_pitch == pytest.approx(K_ATT, rel=0.03)
    # And the position error kept its direction (a straight approach)
    cos = float(e[:3] @ e0[:3]) / (np.linalg.norm(e[:3]) * np.linalg.norm(e0[:3]))
    assert cos > 0.999


def test_higher_gain_converges_faster():
    """The CLIK gain K sets the rate: K = 3 decays about three times faster than K = 1."""
    p0, ypr0 = ee_state(GAMMA0, 0.0, 0.0, GEOM)
    target = p0 + np.array([0.1, 0.0, 0.0])
    rates = []
    for k in (1.0, 3.0):
        clik = Clik(GEOM, k, k, RTOL)
        clik.reset(GAMMA0)
        e0 = np.linalg.norm(clik.update(target, ypr0, ZERO6, (0.0, 0.0), (0.0, 0.0), DT).error[:3])
        for _ in range(50):
            e = np.linalg.norm(clik.update(target, ypr0, ZERO6, (0.0, 0.0), (0.0, 0.0), DT).error[:3])
        rates.append(-math.log(e / e0) / (50 * DT))
    assert rates[1] / rates[0] == pytest.approx(3.0, rel=0.1)


LIMITED = ParamStore(overrides={"AM_Q_MIN_RAD": -0.3, "AM_Q_MAX_RAD": 0.3})


def _limited_clik() -> Clik:
    c = Clik(GEOM, K_POS, K_ATT, RTOL, LIMITED["AM_Q_MIN_RAD"], LIMITED["AM_Q_MAX_RAD"])
    c.reset((0.0, 0.0, -1.0, 0.0, 0.0, 0.0))
    return c


def test_joint_references_stay_within_am_q_limits():
    """Joint references are held inside [AM_Q_MIN_RAD, AM_Q_MAX_RAD] for a target that needs more."""
    # Given joint limits of +-0.3 rad and an EE pitch target of -1 rad (needs q1 + q2 = 1 rad)
    clik = _limited_clik()
    p0, _ = ee_state(clik.gamma_r, 0.0, 0.0, GEOM)
    # When CLIK runs for 5 s
    for _ in range(250):
        out = clik.update(p0 + np.array([0.1, 0.0, 0.2]), (0.0, -1.0, 0.0), ZERO6, (0.0, 0.0), (0.0, 0.0), DT)
        q = out.gamma_r[4:6]
        # Then no joint reference ever leaves the limits
        assert all(-0.3 - 1e-12 <= qi <= 0.3 + 1e-12 for qi in q)
    # And both joints end up on the limit in the direction of the target
    assert q == pytest.approx((0.3, 0.3))
    assert all(math.isfinite(v) for v in out.gamma_r)


def test_position_part_of_target_still_converges_with_joints_at_limits():
    """With the joints on their limits (unreachable EE pitch), the EE position error still converges."""
    # Given joint limits of +-0.3 rad, an EE pitch target of -1 rad and a position step (0.1, 0, 0.2) m
    clik = _limited_clik()
    p0, _ = ee_state(clik.gamma_r, 0.0, 0.0, GEOM)
    # When CLIK runs for 10 s (10 time constants)
    for _ in range(500):
        out = clik.update(p0 + np.array([0.1, 0.0, 0.2]), (0.0, -1.0, 0.0), ZERO6, (0.0, 0.0), (0.0, 0.0), DT)
    # Then the EE reference reaches the target position (the quadrotor carries it); pitch cannot
    assert np.linalg.norm(out.error[:3]) < 1e-3


# -- the scalar solve is the SVD pseudo-inverse ----------------------------------------------------


def _svd_reference(clik: Clik, args) -> tuple[float, ...]:
    """gamma_dot of the same update by the SVD pseudo-inverse (the rank-safe definition)."""
    twin = Clik(GEOM, float(clik.K[0]), float(clik.K[3]), clik.rtol, clik.q_min, clik.q_max)
    twin.reset(clik.gamma_r)
    old = clik_module._SCALAR_MIN_RTOL
    clik_module._SCALAR_MIN_RTOL = math.inf  # every tolerance is "too small": the SVD path
    try:
        out = twin.update(*args)
    finally:
        clik_module._SCALAR_MIN_RTOL = old
    assert twin.svd_solves == 1
    return out.gamma_dot_r


@pytest.mark.parametrize("seed", range(4))
def test_scalar_solve_equals_the_svd_pseudo_inverse_including_locked_joints(seed):
    """The structured solve gives J_gamma^+ v to 1e-12 on random states, with and without joints on
    their limits (one or both locked), so the trajectory is the pseudo-inverse's."""
    rng = np.random.default_rng(seed)
    worst, locked_cases = 0.0, 0
    for _ in range(200):
        lim = 0.3
        g0 = np.concatenate([rng.uniform(-1, 1, 3), [rng.uniform(-3, 3)], rng.uniform(-lim, lim, 2)])
        for i in (4, 5):
            if rng.random() < 0.4:
                g0[i] = rng.choice([-lim, lim])
        clik = paper_clik(gamma0=g0, q_lim=(-lim, lim))
        args = (rng.uniform(-1, 1, 3), (rng.uniform(-3, 3), rng.uniform(-1, 1), 0.0), rng.uniform(-1, 1, 6),
                tuple(rng.uniform(-0.5, 0.5, 2)), tuple(rng.uniform(-1, 1, 2)), DT)
        ref = _svd_reference(clik, args)
        out = clik.update(*args)
        assert clik.svd_solves == 0
        locked_cases += any(abs(g0[i]) == lim and out.gamma_dot_r[i] == 0.0 for i in (4, 5))
        worst = max(worst, float(np.max(np.abs(np.array(out.gamma_dot_r) - np.array(ref)))))
    assert worst < 1e-12
    assert locked_cases > 10  # the lock branches were exercised


def test_near_the_rank_drop_the_svd_path_takes_over():
    """Rolled to 90 deg the EE pitch axis is vertical (parallel to the yaw axis): the scalar solve
    hands over to the SVD pseudo-inverse, and the rates stay finite and small."""
    clik = paper_clik()
    sigma = (0.0, math.pi / 2 - 1e-5)
    p0, ypr0 = ee_state(GAMMA0, *sigma, GEOM)
    out = clik.update(p0 + np.array([0.05, 0.0, 0.0]), (ypr0[0] + 0.1, ypr0[1], 0.0), ZERO6, sigma, (0.0, 0.0), DT)
    assert clik.svd_solves == 1
    assert all(math.isfinite(v) for v in out.gamma_dot_r) and max(map(abs, out.gamma_dot_r)) < 10.0
