"""Kinematics of the aerial manipulator, eqs. (1)-(11) of the seed paper, in NED / FRD.

Notation (monogram): `p_NB_N` body origin B in NED, `R_NB` body FRD -> NED, `p_BE_B` end-effector
E from B in body axes, `R_BE` end-effector frame -> body. Euler angles are ZYX with the paper's
ordering phi_b = [yaw, pitch, roll]; eq. (9)'s T(phi) maps their rates to the world angular
velocity for any right-handed world/body pair, so it holds in NED/FRD unchanged.

The arm is planar: both joints rotate about -y of FRD (+y of the paper's z-up body frame), so a
positive joint angle lowers the link. At q = 0 the links point forward and E sits at
(l1 + l2, 0, base_z) in FRD. The end-effector frame is the last link's: x along the link.

Generalised coordinates for CLIK (eq. 10): gamma = [x, y, z, yaw, q1, q2], sigma = [pitch, roll].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.params import ParamStore


@dataclass(frozen=True)
class ArmGeometry:
    base_z_m: float = 0.1184
    l1_m: float = 0.14
    l2_m: float = 0.13587
    l1_kg: float = 0.045
    l2_kg: float = 0.035
    l1_com_m: float = 0.07
    l2_com_m: float = 0.067935

    @classmethod
    def from_params(cls, p: ParamStore) -> "ArmGeometry":
        return cls(p["AM_BASE_Z_M"], p["AM_L1_M"], p["AM_L2_M"], p["AM_L1_KG"], p["AM_L2_KG"],
                   p["AM_L1_COM_M"], p["AM_L2_COM_M"])


def skew(v) -> np.ndarray:
    """S(v) with S(v) w = v x w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rot_zyx(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll): body -> world."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def euler_zyx(R) -> tuple[float, float, float]:
    """(yaw, pitch, roll) of a rotation matrix; pitch in [-pi/2, pi/2]."""
    pitch = -math.asin(max(-1.0, min(1.0, R[2][0])))
    return math.atan2(R[1][0], R[0][0]), pitch, math.atan2(R[2][1], R[2][2])


def quat_to_rot(q_wxyz) -> np.ndarray:
    w, x, y, z = q_wxyz
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_to_euler_zyx(q_wxyz) -> tuple[float, float, float]:
    """(yaw, pitch, roll) of a body -> world quaternion, without building the matrix."""
    w, x, y, z = q_wxyz
    s = 2.0 * (w * y - x * z)
    pitch = math.asin(s if -1.0 < s < 1.0 else math.copysign(1.0, s))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return yaw, pitch, roll


def quat_from_euler_zyx(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    """The body -> world quaternion (w, x, y, z) of ZYX Euler angles (inverse of quat_to_euler_zyx)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def rot_arm(angle: float) -> np.ndarray:
    """Rotation of a link by a joint angle about the arm axis (-y FRD)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def p_BE_B(q, g: ArmGeometry) -> np.ndarray:
    """End-effector position in the body frame (manipulator direct kinematics)."""
    a1, a12 = q[0], q[0] + q[1]
    return np.array([
        g.l1_m * math.cos(a1) + g.l2_m * math.cos(a12),
        0.0,
        g.base_z_m + g.l1_m * math.sin(a1) + g.l2_m * math.sin(a12),
    ])


def R_BE(q) -> np.ndarray:
    return rot_arm(q[0] + q[1])


def J_eb_b(q, g: ArmGeometry) -> np.ndarray:
    """Manipulator Jacobian J_eb^b (6x2), eq. (4): [linear; angular] velocity of E in B axes."""
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    return np.array([
        [-g.l1_m * s1 - g.l2_m * s12, -g.l2_m * s12],
        [0.0, 0.0],
        [g.l1_m * c1 + g.l2_m * c12, g.l2_m * c12],
        [0.0, 0.0],
        [-1.0, -1.0],
        [0.0, 0.0],
    ])


def ee_pose(p_NB_N, R_NB, q, g: ArmGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (1) and (3): p_e = p_b + R_b p_eb^b, R_e = R_b R_e^b."""
    return np.asarray(p_NB_N, dtype=float) + R_NB @ p_BE_B(q, g), R_NB @ R_BE(q)


def T_euler(yaw: float, pitch: float) -> np.ndarray:
    """Eq. (9): world angular velocity = T(phi) [yaw_rate, pitch_rate, roll_rate]."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    return np.array([[0.0, -sy, cy * cp], [0.0, cy, sy * cp], [1.0, 0.0, -sp]])


def T_A(yaw: float, pitch: float) -> np.ndarray:
    """Eq. (8): blkdiag(I3, T(phi))."""
    out = np.eye(6)
    out[3:, 3:] = T_euler(yaw, pitch)
    return out


def J_b(R_NB, p_BE_B_vec) -> np.ndarray:
    """Eq. (6): maps v_b = [p_dot_b; omega_b (world)] to the end-effector twist."""
    out = np.eye(6)
    out[:3, 3:] = -skew(R_NB @ p_BE_B_vec)
    return out


def J_eb(R_NB, J_eb_b_mat) -> np.ndarray:
    """Eq. (6): blkdiag(R_b, R_b) J_eb^b."""
    out = np.empty((6, 2))
    out[:3] = R_NB @ J_eb_b_mat[:3]
    out[3:] = R_NB @ J_eb_b_mat[3:]
    return out


def clik_jacobians(yaw: float, pitch: float, roll: float, q, g: ArmGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (11): J_gamma (6x6) for gamma = [x, y, z, yaw, q1, q2] and J_sigma (6x2) for
    sigma = [pitch, roll], with v_e = J_gamma gamma_dot + J_sigma sigma_dot."""
    R = rot_zyx(yaw, pitch, roll)
    JbTA = J_b(R, p_BE_B(q, g)) @ T_A(yaw, pitch)
    J_gamma = np.empty((6, 6))
    J_gamma[:, :4] = JbTA[:, :4]
    J_gamma[:, 4:] = J_eb(R, J_eb_b(q, g))
    return J_gamma, JbTA[:, 4:].copy()


def euler_rates_from_body_rates(pitch: float, roll: float, omega_frd) -> tuple[float, float, float]:
    """[yaw_rate, pitch_rate, roll_rate] from body rates (p, q, r) (ZYX)."""
    p, qr, r = omega_frd
    cr, sr = math.cos(roll), math.sin(roll)
    cp = math.cos(pitch)
    cp = cp if abs(cp) > 1e-6 else math.copysign(1e-6, cp)
    yaw_rate = (qr * sr + r * cr) / cp
    return yaw_rate, qr * cr - r * sr, p + yaw_rate * math.sin(pitch)


def gravity_frd(q_NB_wxyz, gravity_m_s2: float) -> tuple[float, float, float]:
    """Gravity (0, 0, g) NED expressed in body FRD axes: R_NB^T e_z g."""
    w, x, y, z = q_NB_wxyz
    return (2 * (x * z - w * y) * gravity_m_s2, 2 * (y * z + w * x) * gravity_m_s2,
            (1 - 2 * (x * x + y * y)) * gravity_m_s2)


def joint_gravity_torque(gb, q, g: ArmGeometry) -> tuple[float, float]:
    """Joint torques gravity applies to the links (N m, positive = increasing q), given gravity
    `gb` in body FRD axes (`gravity_frd`).

    Feed-forward cancels them with tau_ff = -joint_gravity_torque(...). Only the links' own masses
    count; the body is taken as unaccelerated (a static model)."""
    a1, a12 = q[0], q[0] + q[1]
    # Link direction d(a) = (cos a, 0, sin a); torque about -y: tau = -(r x F)_y = -(r_z F_x - r_x F_z)
    c1, s1 = math.cos(a1), math.sin(a1)
    c12, s12 = math.cos(a12), math.sin(a12)

    def tau(rx, rz, m):
        return -(rz * m * gb[0] - rx * m * gb[2])

    r1 = (g.l1_com_m * c1, g.l1_com_m * s1)
    j2 = (g.l1_m * c1, g.l1_m * s1)
    r2 = (j2[0] + g.l2_com_m * c12, j2[1] + g.l2_com_m * s12)
    t2 = tau(r2[0] - j2[0], r2[1] - j2[1], g.l2_kg)
    t1 = tau(r1[0], r1[1], g.l1_kg) + tau(r2[0], r2[1], g.l2_kg)
    return t1, t2


def arm_gravity_moment_b(gb, q, g: ArmGeometry) -> tuple[float, float, float]:
    """Moment of the links' weight about the body origin, in FRD (N m), given gravity `gb` in
    body axes: what the rotors must cancel to hover level. The base rod hangs on the z axis and
    adds no moment when level."""
    a1, a12 = q[0], q[0] + q[1]
    c1, s1 = math.cos(a1), math.sin(a1)
    x1, z1 = g.l1_com_m * c1, g.base_z_m + g.l1_com_m * s1
    x2 = g.l1_m * c1 + g.l2_com_m * math.cos(a12)
    z2 = g.base_z_m + g.l1_m * s1 + g.l2_com_m * math.sin(a12)
    mx, my, mz = 0.0, 0.0, 0.0
    for rx, rz, m in ((x1, z1, g.l1_kg), (x2, z2, g.l2_kg)):
        fx, fy, fz = m * gb[0], m * gb[1], m * gb[2]
        # r x F with r = (rx, 0, rz)
        mx += -rz * fy
        my += rz * fx - rx * fz
        mz += rx * fy
    return mx, my, mz
