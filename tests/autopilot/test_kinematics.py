"""Kinematics of eqs. (1)-(11) (autopilot, NED/FRD) against MuJoCo and finite differences.

CONTROL_NOTES.md, "Kinematic checks that must hold". MuJoCo's world is x north, y west, z up and
its body FLU; `sitl.frames` converts (C = diag(1, -1, -1)). Each check prints its worst error
(`pytest -s`); the last test prints them all.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from autopilot.kinematics import (
    ArmGeometry,
    J_b,
    J_eb,
    J_eb_b,
    R_BE,
    T_A,
    T_euler,
    arm_gravity_moment_b,
    clik_jacobians,
    ee_pose,
    euler_rates_from_body_rates,
    euler_zyx,
    gravity_frd,
    joint_gravity_torque,
    p_BE_B,
    quat_to_euler_zyx,
    quat_to_rot,
    rot_zyx,
)
from sitl import frames
from sitl.model.presets import build_model

N_STATES = 256
G = 9.80665
C = np.diag([1.0, -1.0, -1.0])
GEOM = ArmGeometry()
WORST: dict[str, float] = {}


def record(name: str, err: float) -> None:
    WORST[name] = max(WORST.get(name, 0.0), float(err))
    print(f"\n  worst {name}: {WORST[name]:.3e}")


class State:
    """One random state in NED/FRD, with random rates."""

    def __init__(self, rng: np.random.Generator):
        self.pos = rng.uniform(-5.0, 5.0, 3)
        self.yaw = rng.uniform(-math.pi, math.pi)
        self.pitch, self.roll = rng.uniform(-0.6, 0.6, 2)
        self.q = rng.uniform(-1.2, 1.2, 2)
        self.pos_dot = rng.normal(0.0, 1.0, 3)
        self.euler_dot = rng.normal(0.0, 1.0, 3)  # [yaw, pitch, roll] rates
        self.qdot = rng.normal(0.0, 1.0, 2)
        self.R_NB = rot_zyx(self.yaw, self.pitch, self.roll)

    @property
    def q_NB(self) -> np.ndarray:
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self.R_NB.ravel())
        return quat

    @property
    def gamma(self) -> np.ndarray:
        return np.array([*self.pos, self.yaw, *self.q])

    @property
    def sigma(self) -> np.ndarray:
        return np.array([self.pitch, self.roll])

    @property
    def gamma_dot(self) -> np.ndarray:
        return np.array([*self.pos_dot, self.euler_dot[0], *self.qdot])

    @property
    def sigma_dot(self) -> np.ndarray:
        return self.euler_dot[1:].copy()


@pytest.fixture(scope="module")
def states() -> list[State]:
    rng = np.random.default_rng(20240611)
    return [State(rng) for _ in range(N_STATES)]


@pytest.fixture(scope="module")
def mj():
    m = build_model("paper")
    d = mujoco.MjData(m)
    return m, d


def load(mj, s: State) -> None:
    """Put a NED/FRD state into MuJoCo (positions only; velocities zero) and run mj_forward."""
    m, d = mj
    d.qpos[:3] = frames.vec_ned_to_world(s.pos)
    d.qpos[3:7] = frames.quat_ned_frd_to_world_flu(s.q_NB)
    d.qpos[7:9] = s.q
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)


def fk(gamma, sigma):
    """EE pose as a function of gamma = [x, y, z, yaw, q1, q2] and sigma = [pitch, roll]."""
    R = rot_zyx(gamma[3], sigma[0], sigma[1])
    return ee_pose(gamma[:3], R, gamma[4:6], GEOM)


def rot_vec(R_plus, R_minus) -> np.ndarray:
    """Small rotation vector (world frame) w with R_plus = exp(S(w)) R_minus."""
    M = R_plus @ R_minus.T
    A = 0.5 * (M - M.T)
    s = np.array([A[2, 1], A[0, 2], A[1, 0]])
    sin_t = np.linalg.norm(s)
    if sin_t == 0.0:
        return s
    return s * (math.asin(min(sin_t, 1.0)) / sin_t)


def mj_twist_ned(mj, s: State, v_N, omega_N, qdot) -> np.ndarray:
    """EE twist [linear; angular] (NED, world angular velocity) from MuJoCo's site Jacobian, for
    body velocity v_N (NED), world angular velocity omega_N (NED) and joint rates."""
    m, d = mj
    jacp = np.zeros((3, m.nv))
    jacr = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, jacr, m.site("ee").id)
    qvel = np.zeros(m.nv)
    qvel[:3] = C @ v_N  # free joint: world linear velocity of the body origin
    qvel[3:6] = C @ (s.R_NB.T @ omega_N)  # free joint: body-frame (FLU) angular velocity
    qvel[6:8] = qdot  # same joint axis and sign on both sides
    return np.concatenate([C @ (jacp @ qvel), C @ (jacr @ qvel)])


# -- forward kinematics, eqs. (1), (3) ----------------------------------------------------------


def test_fk_matches_mujoco(states, mj):
    m, d = mj
    ee, body = m.site("ee").id, m.body("pelican").id
    worst_p = worst_R = worst_b = 0.0
    for s in states:
        load(mj, s)
        p_NE_N, R_NE = ee_pose(s.pos, s.R_NB, s.q, GEOM)
        worst_p = max(worst_p, np.abs(p_NE_N - np.array(frames.vec_world_to_ned(d.site_xpos[ee]))).max())
        worst_R = max(worst_R, np.abs(R_NE - C @ d.site_xmat[ee].reshape(3, 3) @ C).max())
        # the body pose itself (frames module and quaternion round trip)
        worst_b = max(worst_b, np.abs(s.R_NB - C @ d.xmat[body].reshape(3, 3) @ C).max())
        worst_b = max(worst_b, np.abs(quat_to_rot(s.q_NB) - s.R_NB).max())
    record("FK position vs MuJoCo [m]", worst_p)
    record("FK rotation vs MuJoCo", worst_R)
    record("body pose vs MuJoCo", worst_b)
    assert worst_p <= 1e-12
    assert worst_R <= 1e-12
    assert worst_b <= 1e-12


def test_ee_in_body_frame(states, mj):
    """p_eb^b and R_e^b against MuJoCo, in the body frame."""
    m, d = mj
    ee, body = m.site("ee").id, m.body("pelican").id
    worst = 0.0
    for s in states:
        load(mj, s)
        R_WB = d.xmat[body].reshape(3, 3)
        p_flu = R_WB.T @ (d.site_xpos[ee] - d.xpos[body])
        R_BE_flu = R_WB.T @ d.site_xmat[ee].reshape(3, 3)
        worst = max(worst, np.abs(p_BE_B(s.q, GEOM) - C @ p_flu).max(),
                    np.abs(R_BE(s.q) - C @ R_BE_flu @ C).max())
    record("p_BE_B, R_BE vs MuJoCo", worst)
    assert worst <= 1e-12
    # q = 0: the paper's start, EE at (l1 + l2, 0, 0.1184) FRD
    np.testing.assert_allclose(p_BE_B([0.0, 0.0], GEOM), [0.27587, 0.0, 0.1184], atol=1e-15)
    # positive q lowers the link (FRD z grows)
    assert p_BE_B([0.1, 0.0], GEOM)[2] > 0.1184 and p_BE_B([0.0, 0.1], GEOM)[2] > 0.1184


def test_euler_and_quaternion_helpers(states):
    worst = 0.0
    for s in states:
        worst = max(worst, np.abs(np.array(euler_zyx(s.R_NB)) - [s.yaw, s.pitch, s.roll]).max(),
                    np.abs(np.array(quat_to_euler_zyx(s.q_NB)) - [s.yaw, s.pitch, s.roll]).max())
    record("euler_zyx / quat_to_euler_zyx round trip [rad]", worst)
    assert worst < 1e-12


# -- differential kinematics, eqs. (4)-(11) -----------------------------------------------------


def test_eq5_twist_matches_mj_jacsite(states, mj):
    worst = 0.0
    for s in states:
        load(mj, s)
        omega_N = T_euler(s.yaw, s.pitch) @ s.euler_dot
        v_b = np.concatenate([s.pos_dot, omega_N])
        ours = J_b(s.R_NB, p_BE_B(s.q, GEOM)) @ v_b + J_eb(s.R_NB, J_eb_b(s.q, GEOM)) @ s.qdot
        worst = max(worst, np.abs(ours - mj_twist_ned(mj, s, s.pos_dot, omega_N, s.qdot)).max())
    record("eq. 5 J_b v_b + J_eb qdot vs mj_jacSite", worst)
    assert worst < 1e-12


def test_eq11_twist_matches_mj_jacsite(states, mj):
    worst = worst_ta = 0.0
    for s in states:
        load(mj, s)
        J_gamma, J_sigma = clik_jacobians(s.yaw, s.pitch, s.roll, s.q, GEOM)
        assert J_gamma.shape == (6, 6) and J_sigma.shape == (6, 2)
        ours = J_gamma @ s.gamma_dot + J_sigma @ s.sigma_dot
        omega_N = T_euler(s.yaw, s.pitch) @ s.euler_dot
        worst = max(worst, np.abs(ours - mj_twist_ned(mj, s, s.pos_dot, omega_N, s.qdot)).max())
        # eq. (7): J_b T_A x_b_dot + J_eb qdot, the same twist
        x_b_dot = np.concatenate([s.pos_dot, s.euler_dot])
        eq7 = J_b(s.R_NB, p_BE_B(s.q, GEOM)) @ T_A(s.yaw, s.pitch) @ x_b_dot + \
            J_eb(s.R_NB, J_eb_b(s.q, GEOM)) @ s.qdot
        worst_ta = max(worst_ta, np.abs(eq7 - ours).max())
    record("eq. 11 J_gamma gamma_dot + J_sigma sigma_dot vs mj_jacSite", worst)
    record("eq. 7 vs eq. 11", worst_ta)
    assert worst < 1e-12
    assert worst_ta < 1e-12


def test_jacobians_match_finite_differences(states):
    h = 1e-6
    worst_lin = worst_ang = 0.0
    for s in states:
        J_gamma, J_sigma = clik_jacobians(s.yaw, s.pitch, s.roll, s.q, GEOM)
        J = np.hstack([J_gamma, J_sigma])
        x = np.concatenate([s.gamma, s.sigma])
        for k in range(8):
            dx = np.zeros(8)
            dx[k] = h
            pp, Rp = fk((x + dx)[:6], (x + dx)[6:])
            pm, Rm = fk((x - dx)[:6], (x - dx)[6:])
            worst_lin = max(worst_lin, np.abs((pp - pm) / (2 * h) - J[:3, k]).max())
            worst_ang = max(worst_ang, np.abs(rot_vec(Rp, Rm) / (2 * h) - J[3:, k]).max())
    record("J_gamma, J_sigma linear rows vs central FD", worst_lin)
    record("J_gamma, J_sigma angular rows vs central FD", worst_ang)
    assert worst_lin < 1e-8
    assert worst_ang < 1e-8


def test_T_euler_and_euler_rates(states):
    h = 1e-6
    worst_t = worst_inv = 0.0
    for s in states:
        e = np.array([s.yaw, s.pitch, s.roll])
        r = s.euler_dot
        Rp, Rm = rot_zyx(*(e + h * r)), rot_zyx(*(e - h * r))
        omega_fd = rot_vec(Rp, Rm) / (2 * h)
        omega_N = T_euler(s.yaw, s.pitch) @ r
        worst_t = max(worst_t, np.abs(omega_N - omega_fd).max())
        omega_frd = s.R_NB.T @ omega_N
        back = euler_rates_from_body_rates(s.pitch, s.roll, omega_frd)
        worst_inv = max(worst_inv, np.abs(np.array(back) - r).max())
    record("T_euler vs FD of rot_zyx", worst_t)
    record("euler_rates_from_body_rates inverse of R^T T", worst_inv)
    assert worst_t < 1e-8
    assert worst_inv < 1e-12


def test_J_gamma_rank_5(states):
    smallest = 0.0
    second = math.inf
    for s in states:
        J_gamma, _ = clik_jacobians(s.yaw, s.pitch, s.roll, s.q, GEOM)
        sv = np.linalg.svd(J_gamma, compute_uv=False)
        assert np.linalg.matrix_rank(J_gamma, tol=1e-8) == 5
        smallest = max(smallest, sv[-1])
        second = min(second, sv[-2])
    record("J_gamma smallest singular value (max over states)", smallest)
    print(f"  J_gamma second-smallest singular value (min over states): {second:.3e}")
    assert smallest < 1e-12
    assert second > 1e-3
    # At hover the unreachable direction is EE angular velocity about world x (EE roll).
    J_gamma, _ = clik_jacobians(0.0, 0.0, 0.0, [0.0, 0.0], GEOM)
    U, sv, _ = np.linalg.svd(J_gamma)
    left_null = U[:, -1] * np.sign(U[3, -1])
    np.testing.assert_allclose(left_null, [0, 0, 0, 1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(J_gamma[3], 0.0, atol=1e-15)


# -- gravity ------------------------------------------------------------------------------------


def test_joint_gravity_torque_matches_mujoco(states, mj):
    m, d = mj
    assert np.allclose(m.opt.gravity, [0, 0, -G])
    dofs = [int(m.jnt_dofadr[m.joint(j).id]) for j in ("joint1", "joint2")]
    worst = 0.0
    for s in states:
        load(mj, s)  # zero velocity: qfrc_bias is gravity's generalised force, negated
        ours = joint_gravity_torque(gravity_frd(s.q_NB, G), s.q, GEOM)
        worst = max(worst, np.abs(np.array(ours) + d.qfrc_bias[dofs]).max())
    record("joint_gravity_torque vs -qfrc_bias [N m]", worst)
    assert worst < 1e-9


def test_arm_gravity_moment_matches_mujoco(states, mj):
    m, d = mj
    body = m.body("pelican").id
    links = [m.body(n).id for n in ("link1", "link2")]
    worst = 0.0
    for s in states:
        load(mj, s)
        M_W = sum(np.cross(d.xipos[b] - d.xpos[body], m.body_mass[b] * m.opt.gravity) for b in links)
        M_frd = C @ (d.xmat[body].reshape(3, 3).T @ M_W)
        ours = arm_gravity_moment_b(gravity_frd(s.q_NB, G), s.q, GEOM)
        worst = max(worst, np.abs(np.array(ours) - M_frd).max())
    record("arm_gravity_moment_b vs MuJoCo link weights [N m]", worst)
    assert worst < 1e-9
    # Level, q = 0: about 0.10 N m nose-down (CONTROL_NOTES 9). Nose-down pitch is negative in FRD.
    my = arm_gravity_moment_b((0.0, 0.0, G), (0.0, 0.0), GEOM)[1]
    assert my == pytest.approx(-(0.045 * 0.07 + 0.035 * (0.14 + 0.067935)) * G, rel=1e-12)
    assert -0.11 < my < -0.09


def test_summary():
    print("\n  kinematics checks, worst errors:")
    for name, err in WORST.items():
        print(f"    {name:62s} {err:.3e}")
