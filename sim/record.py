"""A flight record from the plant's and the autopilot's rows: the columns the figures use.

Rows are joined on the sample time (`time_us`, exact: both sides log the same sensor samples);
`time_s` counts from the first joined sample. Derived here, once, for every path: Euler angles,
EE position and attitude errors, the estimator's position error.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.kinematics import quat_to_euler_zyx
from autopilot.recording import AUTOPILOT_COLUMNS
from autopilot.topics import EeTarget
from sitl.recording import PLANT_COLUMNS

RECORD_COLUMNS = (
    "time_s",
    "ee_n_m", "ee_e_m", "ee_d_m", "ee_target_n_m", "ee_target_e_m", "ee_target_d_m",
    "ee_roll_rad", "ee_pitch_rad", "ee_yaw_rad",
    "ee_target_roll_rad", "ee_target_pitch_rad", "ee_target_yaw_rad",
    "ee_pos_err_m", "ee_att_err_rad",
    "quad_n_m", "quad_e_m", "quad_d_m", "quad_ref_n_m", "quad_ref_e_m", "quad_ref_d_m",
    "quad_roll_rad", "quad_pitch_rad", "quad_yaw_rad",
    "quad_roll_sp_rad", "quad_pitch_sp_rad", "quad_yaw_ref_rad",
    "q1_rad", "q2_rad", "q1_ref_rad", "q2_ref_rad", "tau1_nm", "tau2_nm",
    "rotor0_cmd", "rotor1_cmd", "rotor2_cmd", "rotor3_cmd",
    "est_pos_err_m", "saturated",
)


def quat_angle_between(q1, q2) -> float:
    """Geodesic angle between two unit quaternions (rad)."""
    d = abs(q1[0] * q2[0] + q1[1] * q2[1] + q1[2] * q2[2] + q1[3] * q2[3])
    return 2.0 * math.acos(min(1.0, d))


def quat_from_ypr(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def ee_attitude_error_rad(ee_q_wxyz, target: EeTarget) -> float:
    """Attitude error of the EE about the axes it can control: the target's yaw and pitch with
    the actual roll (EE roll is unreachable for this arm, it follows the quadrotor's roll)."""
    _, _, roll = quat_to_euler_zyx(ee_q_wxyz)
    return quat_angle_between(ee_q_wxyz, quat_from_ypr(target.yaw_rad, target.pitch_rad, roll))


def merge(plant_rows: np.ndarray, autopilot_rows: np.ndarray) -> dict[str, np.ndarray]:
    """Join on time_us and derive the record columns."""
    p = {c: plant_rows[:, i] for i, c in enumerate(PLANT_COLUMNS)}
    a = {c: autopilot_rows[:, i] for i, c in enumerate(AUTOPILOT_COLUMNS)}
    common, ip, ia = np.intersect1d(p["time_us"], a["time_us"], assume_unique=True, return_indices=True)
    p = {k: v[ip] for k, v in p.items()}
    a = {k: v[ia] for k, v in a.items()}
    n = len(common)
    rec: dict[str, np.ndarray] = {"time_s": (common - common[0]) * 1e-6 if n else common.astype(float)}
    for k in ("ee_n_m", "ee_e_m", "ee_d_m"):
        rec[k] = p[k]
    for k in ("ee_target_n_m", "ee_target_e_m", "ee_target_d_m"):
        rec[k] = a[k]
    quad_q = np.stack([p["quad_qw"], p["quad_qx"], p["quad_qy"], p["quad_qz"]], axis=1)
    ee_q = np.stack([p["ee_qw"], p["ee_qx"], p["ee_qy"], p["ee_qz"]], axis=1)
    ee_ypr = np.array([quat_to_euler_zyx(q) for q in ee_q]).reshape(n, 3)
    quad_ypr = np.array([quat_to_euler_zyx(q) for q in quad_q]).reshape(n, 3)
    rec["ee_roll_rad"], rec["ee_pitch_rad"], rec["ee_yaw_rad"] = ee_ypr[:, 2], ee_ypr[:, 1], ee_ypr[:, 0]
    has_target = np.isfinite(a["ee_target_n_m"])
    rec["ee_target_roll_rad"] = np.where(has_target, ee_ypr[:, 2], np.nan)
    rec["ee_target_pitch_rad"] = a["ee_target_pitch_rad"]
    rec["ee_target_yaw_rad"] = a["ee_target_yaw_rad"]
    d = np.stack([a["ee_target_n_m"] - p["ee_n_m"], a["ee_target_e_m"] - p["ee_e_m"], a["ee_target_d_m"] - p["ee_d_m"]])
    rec["ee_pos_err_m"] = np.sqrt(np.sum(d * d, axis=0))
    rec["ee_att_err_rad"] = np.array([
        ee_attitude_error_rad(q, EeTarget((0.0, 0.0, 0.0), y, pt)) if ok else math.nan
        for q, y, pt, ok in zip(ee_q, a["ee_target_yaw_rad"], a["ee_target_pitch_rad"], has_target)
    ])
    for k in ("quad_n_m", "quad_e_m", "quad_d_m"):
        rec[k] = p[k]
    for k in ("quad_ref_n_m", "quad_ref_e_m", "quad_ref_d_m"):
        rec[k] = a[k]
    rec["quad_roll_rad"], rec["quad_pitch_rad"], rec["quad_yaw_rad"] = quad_ypr[:, 2], quad_ypr[:, 1], quad_ypr[:, 0]
    for k in ("quad_roll_sp_rad", "quad_pitch_sp_rad", "quad_yaw_ref_rad"):
        rec[k] = a[k]
    rec["q1_rad"], rec["q2_rad"] = p["q1_rad"], p["q2_rad"]
    for k in ("q1_ref_rad", "q2_ref_rad", "tau1_nm", "tau2_nm", "rotor0_cmd", "rotor1_cmd", "rotor2_cmd", "rotor3_cmd"):
        rec[k] = a[k]
    e = np.stack([a["est_n_m"] - p["quad_n_m"], a["est_e_m"] - p["quad_e_m"], a["est_d_m"] - p["quad_d_m"]])
    rec["est_pos_err_m"] = np.sqrt(np.sum(e * e, axis=0))
    rec["saturated"] = a["saturated"]
    assert tuple(rec) == RECORD_COLUMNS
    return rec
