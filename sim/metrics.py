"""Metrics of a flight record: the numbers the acceptance criteria and the paper speak of.

Settling times are "the first time after which the error stays below the threshold" (None if
the error is above it at the end), computed on the logged samples.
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
    }
