"""Metrics of a flight record: the numbers the acceptance criteria and the paper speak of.

Settling times are "the first time after which the error stays below the threshold" (None if
the error is above it at the end), computed on the logged samples.

Overshoot (`ee_overshoot_m`) is how far the end-effector went past its last target along the
direction it came from: for the last stretch of samples with that target, u the unit vector from
the EE position at its first sample to the target, the largest (p_ee - target) . u (0 if it never
passed it; None for a target less than 1 mm from the start).
"""

from __future__ import annotations

import math

import numpy as np


def settle_time_s(time_s: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    ok = np.isfinite(err)
    t, e = time_s[ok], err[ok]
    if len(e) == 0 or e[-1] >= threshold:
        return None
    above = np.nonzero(e >= threshold)[0]
    return float(t[0]) if len(above) == 0 else float(t[above[-1] + 1])


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _last_finite(x: np.ndarray) -> float | None:
    ok = np.nonzero(np.isfinite(x))[0]
    return float(x[ok[-1]]) if len(ok) else None


def ee_overshoot_m(record: dict[str, np.ndarray]) -> float | None:
    tgt = np.stack([record["ee_target_n_m"], record["ee_target_e_m"], record["ee_target_d_m"]], axis=1)
    ok = np.nonzero(np.all(np.isfinite(tgt), axis=1))[0]
    if len(ok) == 0:
        return None
    last = ok[-1]
    same = np.all(tgt[: last + 1] == tgt[last], axis=1)
    first = last
    while first > 0 and same[first - 1]:
        first -= 1
    ee = np.stack([record["ee_n_m"], record["ee_e_m"], record["ee_d_m"]], axis=1)[first : last + 1]
    step = tgt[last] - ee[0]
    dist = float(np.linalg.norm(step))
    if not dist >= 1e-3:
        return None
    return max(0.0, float(np.max((ee - tgt[last]) @ (step / dist))))


def flight_metrics(record: dict[str, np.ndarray], window_s: float = 10.0) -> dict[str, float | None]:
    """`ee_pos_err_m` and `ee_att_err_rad` are the last values while an end-effector target was
    active (the end of the run for the paper's task; the end of the EE phase for a mission)."""
    t = record["time_s"]
    e = record["ee_pos_err_m"]
    a = record["ee_att_err_rad"]
    tilt = np.degrees(np.arccos(np.clip(np.cos(record["quad_roll_rad"]) * np.cos(record["quad_pitch_rad"]), -1, 1)))
    ok = np.nonzero(np.isfinite(e))[0]
    t_end = t[ok[-1]] if len(ok) else t[-1]
    last = (t >= t_end - window_s) & (t <= t_end)
    return {
        "ee_pos_err_m": _last_finite(e),
        "ee_att_err_rad": _last_finite(a),
        "t_settle_1cm_s": settle_time_s(t, e, 0.01),
        "t_settle_1mm_s": settle_time_s(t, e, 0.001),
        "ee_pos_err_mean_last_m": _finite_or_none(float(np.nanmean(e[last]))),
        "max_tilt_deg": _finite_or_none(float(np.nanmax(tilt))),
        "max_ee_pos_err_m": _finite_or_none(float(np.nanmax(e))),
        "ee_overshoot_m": ee_overshoot_m(record),
    }


def run_metrics(result, window_s: float = 10.0) -> dict[str, float | None]:
    """Every metric of metrics.json for a `sim.runner.RunResult`: the flight's, its rotor
    saturation and its simulated and wall times."""
    m = flight_metrics(result.record, window_s)
    m.update({
        "rotor_saturation_frac": result.rotor_saturation_frac,
        "rotor_saturation_after_1s_frac": result.rotor_saturation_after_1s_frac,
        "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s,
        "real_time_factor": result.sim_time_s / result.wall_time_s if result.wall_time_s > 0 else None,
    })
    return m
