"""End-effector path shaping: a straight minimum-jerk segment from the start to the target.

x(t) = x0 + (x1 - x0) s(tau), s = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = t / T. The peak speed is
1.875 |x1 - x0| / T, so T = 1.875 d / v_max. With no speed limit the target is a step, as in the
paper (CLIK alone then shapes the approach, e = x_d - x_r decaying at the CLIK gain).
"""

from __future__ import annotations

import math


def min_jerk_duration_s(distance_m: float, speed_max_m_s: float) -> float:
    if speed_max_m_s <= 0.0:
        return 0.0
    return 1.875 * distance_m / speed_max_m_s


def min_jerk(x0, x1, t_s: float, duration_s: float) -> tuple[list[float], list[float]]:
    """Position and velocity along the segment at time t (clamped to its ends)."""
    if duration_s <= 0.0 or t_s >= duration_s:
        return list(x1), [0.0] * len(x1)
    tau = max(t_s, 0.0) / duration_s
    s = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
    ds = 30.0 * tau * tau * (1.0 - tau) ** 2 / duration_s
    return [a + (b - a) * s for a, b in zip(x0, x1)], [(b - a) * ds for a, b in zip(x0, x1)]


def distance(a, b) -> float:
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))
