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

The solve is scalar (no matrices built), from the structure of J_gamma: the body position rates
enter the linear rows as the identity, so the linear task is always met exactly and the
least-squares residual lies in the angular rows alone, where yaw rate moves about world z and the
joints' sum s = q1_dot + q2_dot about the pitch axis d = -R e_y. So: (yaw_dot, s) from the 2x2
normal equations of the angular rows, then the one free parameter (q1_dot at fixed s, the null
space) chosen for minimum norm, then the body rates from the linear rows. That is J_gamma^+ v
exactly (tests/autopilot/control/test_clik.py checks it against the SVD pseudo-inverse to 1e-12)
while the cut-off only removes the structural zero. Where the cut-off could remove more (e_z and
d within 1e-3 rad of parallel: the body rolled or pitched to 90 deg) or cannot separate the zero
from rounding (CLIK_PINV_TOL below 1e-14), the SVD pseudo-inverse above is used instead.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from autopilot.control.attitude import wrap_pi
from autopilot.kinematics import ArmGeometry, clik_jacobians, ee_pose, euler_zyx, rot_zyx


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


# The scalar solve covers the rank-5 structure; outside it the SVD path decides (module docstring).
_SCALAR_MIN_RTOL = 1e-14
_SCALAR_MIN_GRAM_DET = 1e-6  # 1 - (e_z . d)^2 = sin^2 of the angle between the two rotation axes


class Clik:
    def __init__(self, geom: ArmGeometry, k_pos: float, k_att: float, rtol: float,
                 q_min_rad: float = -2.0, q_max_rad: float = 2.0):
        self.geom = geom
        self.K = np.array([k_pos] * 3 + [k_att] * 3)
        self.rtol = rtol
        self.q_min, self.q_max = q_min_rad, q_max_rad
        self._gamma = [0.0] * 6  # gamma_r as floats: what `update` reads and writes
        self._gamma_np: np.ndarray | None = None  # its array, made when someone asks for it
        self.svd_solves = 0  # updates that took the SVD path (near-singular, or a tiny tolerance)

    @property
    def gamma_r(self) -> np.ndarray:
        """The reference gamma_r (x, y, z NED m, yaw, q1, q2 rad) as an array; a change made in place
        (an estimator reset's shift) is the reference the next update starts from. The update itself
        works on floats, so the array is made only when asked for (not at every update)."""
        g = self._gamma_np
        if g is None:
            g = self._gamma_np = np.array(self._gamma)
        return g

    @gamma_r.setter
    def gamma_r(self, value) -> None:
        self._gamma_np = np.array(value, dtype=float)

    def reset(self, gamma0) -> None:
        self.gamma_r = gamma0

    def update(self, x_ed_pos, x_ed_ypr, xdot_ed, sigma_b, sigma_dot_b, dt_s: float) -> ClikOutput:
        """x_ed_pos (NED m), x_ed_ypr (yaw, pitch, roll rad; roll ignored), xdot_ed (6: m/s and
        Euler rates), sigma_b = (pitch, roll) measured, sigma_dot_b their rates."""
        g = self._gamma_np
        g0, g1, g2, yaw, q1, q2 = self._gamma if g is None else g.tolist()
        pitch, roll = sigma_b
        geo = self.geom
        cy, sy = math.cos(yaw), math.sin(yaw)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cr, sr = math.cos(roll), math.sin(roll)
        # R = Rz(yaw) Ry(pitch) Rx(roll), by columns
        r00, r10, r20 = cy * cp, sy * cp, -sp
        r01, r11, r21 = cy * sp * sr - sy * cr, sy * sp * sr + cy * cr, cp * sr
        r02, r12, r22 = cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr
        # arm: end-effector in body axes (x, 0, z) and the joints' Jacobian columns u1, u2 (x, 0, z)
        c1, s1 = math.cos(q1), math.sin(q1)
        c12, s12 = math.cos(q1 + q2), math.sin(q1 + q2)
        l1, l2 = geo.l1_m, geo.l2_m
        bx = l1 * c1 + l2 * c12
        bz = geo.base_z_m + l1 * s1 + l2 * s12
        u2x, u2z = -l2 * s12, l2 * c12
        u1x, u1z = -l1 * s1 + u2x, l1 * c1 + u2z
        # r = R p_BE_B: the EE from the body origin in NED
        rx, ry, rz = r00 * bx + r02 * bz, r10 * bx + r12 * bz, r20 * bx + r22 * bz
        pex, pey, pez = g0 + rx, g1 + ry, g2 + rz
        # EE attitude R_e = R rot_arm(q1 + q2): yaw, pitch, roll (kinematics.euler_zyx)
        e00, e10, e20 = c12 * r00 + s12 * r02, c12 * r10 + s12 * r12, c12 * r20 + s12 * r22
        e22 = -s12 * r20 + c12 * r22
        ye = math.atan2(e10, e00)
        pe = -math.asin(max(-1.0, min(1.0, e20)))
        re = math.atan2(r21, e22)
        kp, ka = float(self.K[0]), float(self.K[3])
        err = (x_ed_pos[0] - pex, x_ed_pos[1] - pey, x_ed_pos[2] - pez,
               wrap_pi(x_ed_ypr[0] - ye), x_ed_ypr[1] - pe, 0.0)  # EE roll: unreachable, see module docstring
        ux, uy, uz = xdot_ed[0] + kp * err[0], xdot_ed[1] + kp * err[1], xdot_ed[2] + kp * err[2]
        uyaw, upitch = xdot_ed[3] + ka * err[3], xdot_ed[4] + ka * err[4]
        # v = T_A(ye, pe) u - J_sigma sigma_dot; J_sigma's columns are [t x r; t] for the pitch and
        # roll columns t of T(yaw, pitch) (eq. 9) at the body's yaw and pitch.
        sd1, sd2 = sigma_dot_b
        t1x, t1y = -sy, cy  # pitch column (t1z = 0)
        t2x, t2y, t2z = cy * cp, sy * cp, -sp  # roll column
        vlx = ux - (t1y * rz) * sd1 - (t2y * rz - t2z * ry) * sd2
        vly = uy - (-t1x * rz) * sd1 - (t2z * rx - t2x * rz) * sd2
        vlz = uz - (t1x * ry - t1y * rx) * sd1 - (t2x * ry - t2y * rx) * sd2
        cye, sye = math.cos(ye), math.sin(ye)
        vax = -sye * upitch - t1x * sd1 - t2x * sd2
        vay = cye * upitch - t1y * sd1 - t2y * sd2
        vaz = uyaw - t2z * sd2
        q = (q1, q2)
        if self.rtol >= _SCALAR_MIN_RTOL and 1.0 - r21 * r21 >= _SCALAR_MIN_GRAM_DET:
            gdot = self._solve(vlx, vly, vlz, vax, vay, vaz, rx, ry, (r00, r10, r20), (r01, r11, r21),
                               (r02, r12, r22), u1x, u1z, u2x, u2z, q)
        else:
            gdot = self._solve_svd((vlx, vly, vlz, vax, vay, vaz), yaw, pitch, roll, q)
        if not all(math.isfinite(x) for x in gdot):
            gdot = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        lo, hi = self.q_min, self.q_max
        gn = [g0 + gdot[0] * dt_s, g1 + gdot[1] * dt_s, g2 + gdot[2] * dt_s, yaw + gdot[3] * dt_s,
              q1 + gdot[4] * dt_s, q2 + gdot[5] * dt_s]
        gn[4] = lo if gn[4] < lo else (hi if gn[4] > hi else gn[4])
        gn[5] = lo if gn[5] < lo else (hi if gn[5] > hi else gn[5])
        self._gamma, self._gamma_np = gn, None
        return ClikOutput(tuple(gn), tuple(gdot), (pex, pey, pez), (ye, pe, re), err)

    def _locks(self, q, gdot) -> list[int]:
        """Joints (0, 1) at a limit that `gdot` drives further out."""
        lo, hi = self.q_min, self.q_max
        locked = []
        if (q[0] <= lo and gdot[4] < 0.0) or (q[0] >= hi and gdot[4] > 0.0):
            locked.append(0)
        if (q[1] <= lo and gdot[5] < 0.0) or (q[1] >= hi and gdot[5] > 0.0):
            locked.append(1)
        return locked

    def _solve(self, vlx, vly, vlz, vax, vay, vaz, rx, ry, R0, R1, R2, u1x, u1z, u2x, u2z, q):
        """J_gamma^+ v by the structure (module docstring), joints at their limits locked."""
        # pitch axis d = -R e_y; angular normal equations [1 dz; dz 1] [w; s] = [v_a.e_z; v_a.d]
        dx, dy, dz = -R1[0], -R1[1], -R1[2]
        bw, bs = vaz, vax * dx + vay * dy + vaz * dz
        det = 1.0 - dz * dz
        w = (bw - dz * bs) / det
        s = (bs - dz * bw) / det
        # linear rows: p_dot + c w + R u1 a + R u2 b = v_l, c = e_z x r, a + b = s
        cx, cy_ = -ry, rx
        R1u = (R0[0] * u1x + R2[0] * u1z, R0[1] * u1x + R2[1] * u1z, R0[2] * u1x + R2[2] * u1z)
        R2u = (R0[0] * u2x + R2[0] * u2z, R0[1] * u2x + R2[1] * u2z, R0[2] * u2x + R2[2] * u2z)
        kx, ky, kz = vlx - cx * w, vly - cy_ * w, vlz

        def solve(locked: list[int]) -> tuple[float, ...]:
            if not locked:
                # free parameter a at b = s - a: min |p_dot|^2 + a^2 + b^2, p_dot = k - R u2 s - R (u1 - u2) a
                mx, my, mz = kx - R2u[0] * s, ky - R2u[1] * s, kz - R2u[2] * s
                ddx, ddy, ddz = R1u[0] - R2u[0], R1u[1] - R2u[1], R1u[2] - R2u[2]
                a = (mx * ddx + my * ddy + mz * ddz + s) / (ddx * ddx + ddy * ddy + ddz * ddz + 2.0)
                return (mx - ddx * a, my - ddy * a, mz - ddz * a, w, a, s - a)
            if len(locked) == 1:  # one joint column removed: the other carries s, a unique solution
                Ru = R2u if locked[0] == 0 else R1u
                a, b = (0.0, s) if locked[0] == 0 else (s, 0.0)
                return (kx - Ru[0] * s, ky - Ru[1] * s, kz - Ru[2] * s, w, a, b)
            # both removed: only yaw turns the EE (about z), least squares over it alone
            return (vlx - cx * vaz, vly - cy_ * vaz, vlz, vaz, 0.0, 0.0)

        # As _solve_svd: lock the joints the solution drives further out, re-solve (twice at most).
        gdot = solve([])
        for _ in range(2):
            lock = self._locks(q, gdot)
            if not lock:
                break
            gdot = solve(lock)
        return gdot

    def _solve_svd(self, v, yaw, pitch, roll, q):
        """The same solve with the SVD pseudo-inverse of the assembled J_gamma (rank-safe anywhere)."""
        self.svd_solves += 1
        J_gamma, _ = clik_jacobians(yaw, pitch, roll, q, self.geom)
        v = np.asarray(v, dtype=float)
        gdot = pinv_tol(J_gamma, self.rtol) @ v
        for _ in range(2):
            lock = [4 + i for i in self._locks(q, gdot)]
            if not lock:
                break
            J = J_gamma.copy()
            J[:, lock] = 0.0
            gdot = pinv_tol(J, self.rtol) @ v
        return tuple(gdot.tolist())
