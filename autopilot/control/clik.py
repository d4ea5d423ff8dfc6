"""Closed-loop inverse kinematics, eq. (14), with the sign the paper's typesetting lost:

    gamma_dot_r = J_gamma^+ ( T_A(phi_e,r) (x_dot_e,d + K e) - J_sigma sigma_dot_b ),
    e = x_e,d - x_e,r,

x_e = [p_e; yaw_e, pitch_e, roll_e], x_e,r the forward kinematics of the reference gamma_r with the
measured roll and pitch, and J_gamma, J_sigma evaluated at (sigma_b, gamma_r); gamma_r is then
integrated (forward Euler at the CLIK rate).

Rank: J_gamma (6x6) has rank 5 everywhere for this planar arm. Decisions (pinned by tests):
- EE roll is not a task variable: its error is set to zero, since no gamma can change it (it
  follows the quadrotor's roll); the left null space of J_gamma is that direction.
- The pseudo-inverse cuts singular values below CLIK_PINV_TOL times the largest. Without a
  tolerance the zero singular value (about 1e-17) is inverted and the reference explodes.
- The remaining 1-D null space (elbow counter-rotation with quadrotor z) gets no motion: the
  pseudo-inverse gives the minimum-norm gamma_dot.
- Joint references are held inside the joint limits: a joint at a limit that the solution would
  drive further out is locked (its column removed, the task re-solved), so the quadrotor's
  coordinates carry what the arm cannot.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from autopilot.control.attitude import wrap_pi
from autopilot.kinematics import ArmGeometry, T_A, clik_jacobians, ee_pose, euler_zyx, rot_zyx


class ClikOutput(NamedTuple):
    gamma_r: tuple[float, ...]  # x, y, z (NED m), yaw (rad), q1, q2 (rad)
    gamma_dot_r: tuple[float, ...]
    ee_ref_pos_ned_m: tuple[float, float, float]
    ee_ref_ypr_rad: tuple[float, float, float]
    error: tuple[float, ...]  # e = x_e,d - x_e,r (position m, yaw, pitch, roll rad)


def pinv_tol(J: np.ndarray, rtol: float) -> np.ndarray:
    """Moore-Penrose pseudo-inverse dropping singular values below rtol * sigma_max."""
    return np.linalg.pinv(J, rcond=rtol)


def ee_state(gamma, pitch: float, roll: float, geom: ArmGeometry) -> tuple[np.ndarray, tuple[float, float, float]]:
    R = rot_zyx(gamma[3], pitch, roll)
    p, Re = ee_pose(gamma[:3], R, gamma[4:6], geom)
    return p, euler_zyx(Re)


class Clik:
    def __init__(self, geom: ArmGeometry, k_pos: float, k_att: float, rtol: float,
                 q_min_rad: float = -2.0, q_max_rad: float = 2.0):
        self.geom = geom
        self.K = np.array([k_pos] * 3 + [k_att] * 3)
        self.rtol = rtol
        self.q_min, self.q_max = q_min_rad, q_max_rad
        self.gamma_r = np.zeros(6)

    def reset(self, gamma0) -> None:
        self.gamma_r = np.array(gamma0, dtype=float)

    def update(self, x_ed_pos, x_ed_ypr, xdot_ed, sigma_b, sigma_dot_b, dt_s: float) -> ClikOutput:
        """x_ed_pos (NED m), x_ed_ypr (yaw, pitch, roll rad; roll ignored), xdot_ed (6: m/s and
        Euler rates), sigma_b = (pitch, roll) measured, sigma_dot_b their rates."""
        g = self.gamma_r
        pitch, roll = sigma_b
        p_er, ypr_er = ee_state(g, pitch, roll, self.geom)
        e = np.empty(6)
        e[:3] = np.asarray(x_ed_pos, dtype=float) - p_er
        e[3] = wrap_pi(x_ed_ypr[0] - ypr_er[0])
        e[4] = x_ed_ypr[1] - ypr_er[1]
        e[5] = 0.0  # EE roll: unreachable, see module docstring
        J_gamma, J_sigma = clik_jacobians(g[3], pitch, roll, g[4:6], self.geom)
        xdot = np.asarray(xdot_ed, dtype=float).copy()
        xdot[5] = 0.0
        v = T_A(ypr_er[0], ypr_er[1]) @ (xdot + self.K * e) - J_sigma @ np.asarray(sigma_dot_b, dtype=float)
        gdot = pinv_tol(J_gamma, self.rtol) @ v
        # A joint at its limit that the solution drives further out is locked: its column is
        # removed and the task re-solved, so the quadrotor's coordinates take up that motion.
        q = g[4:6]
        for _ in range(2):
            lock = [4 + i for i in range(2) if (q[i] <= self.q_min and gdot[4 + i] < 0.0)
                    or (q[i] >= self.q_max and gdot[4 + i] > 0.0)]
            if not lock:
                break
            J = J_gamma.copy()
            J[:, lock] = 0.0
            gdot = pinv_tol(J, self.rtol) @ v
        if not np.all(np.isfinite(gdot)):
            gdot = np.zeros(6)
        g = g + gdot * dt_s
        g[4:6] = np.clip(g[4:6], self.q_min, self.q_max)
        self.gamma_r = g
        return ClikOutput(tuple(g.tolist()), tuple(gdot.tolist()), tuple(p_er.tolist()), ypr_er, tuple(e.tolist()))
