"""Behaviour of the minimum-jerk EE path (autopilot/control/trajectory.py).

Pinned: endpoints, zero end velocities, clamping outside [0, T], peak speed 1.875 d / T at T / 2,
duration from the speed limit (T = 1.875 d / v_max), and a step when there is no limit (the paper).
"""

from __future__ import annotations

import math

import pytest

from autopilot.control.trajectory import distance, min_jerk, min_jerk_duration_s

X0 = [0.0, 1.0, -2.0, 0.1, 0.0]
X1 = [0.6, 0.2, -1.0, 0.4, -0.3]
T = 2.0


def test_endpoints_and_zero_end_velocities():
    """x(0) = x0, x(T) = x1, and the velocity is zero at both ends."""
    x, v = min_jerk(X0, X1, 0.0, T)
    assert x == pytest.approx(X0) and v == pytest.approx([0.0] * 5)
    x, v = min_jerk(X0, X1, T, T)
    assert x == pytest.approx(X1) and v == pytest.approx([0.0] * 5)
    # Just inside the ends the velocity is still (almost) zero: s'(0) = s''(0) = 0
    _, v = min_jerk(X0, X1, 1e-4 * T, T)
    assert max(abs(c) for c in v) < 1e-6


def test_clamped_outside_the_segment():
    """Before the start it holds x0, after the end it holds x1 with zero velocity."""
    x, v = min_jerk(X0, X1, -1.0, T)
    assert x == pytest.approx(X0) and v == pytest.approx([0.0] * 5)
    x, v = min_jerk(X0, X1, 5.0 * T, T)
    assert x == pytest.approx(X1) and v == pytest.approx([0.0] * 5)


def test_midpoint_and_peak_speed():
    """At T / 2 the path is halfway and the speed peaks at 1.875 d / T."""
    d = distance(X0[:3], X1[:3])
    x, v = min_jerk(X0, X1, T / 2, T)
    assert x == pytest.approx([(a + b) / 2 for a, b in zip(X0, X1)])
    speed = math.sqrt(sum(c * c for c in v[:3]))
    assert speed == pytest.approx(1.875 * d / T)
    # And no other time is faster
    for k in range(1, 100):
        _, vk = min_jerk(X0, X1, k * T / 100, T)
        assert math.sqrt(sum(c * c for c in vk[:3])) <= speed + 1e-12


def test_velocity_is_the_derivative_of_position():
    """The returned velocity matches a central difference of the position."""
    h = 1e-6
    for t in (0.3, 0.9, 1.7):
        xp, _ = min_jerk(X0, X1, t + h, T)
        xm, _ = min_jerk(X0, X1, t - h, T)
        _, v = min_jerk(X0, X1, t, T)
        assert v == pytest.approx([(a - b) / (2 * h) for a, b in zip(xp, xm)], rel=1e-6, abs=1e-9)


def test_path_is_monotonic_and_straight():
    """Every coordinate moves monotonically from x0 to x1 (no overshoot)."""
    prev = X0
    for k in range(1, 101):
        x, _ = min_jerk(X0, X1, k * T / 100, T)
        for a, b, lo, hi in zip(prev, x, X0, X1):
            assert (b - a) * (hi - lo) >= -1e-15
        prev = x


def test_duration_from_speed_limit():
    """T = 1.875 d / v_max, so the peak speed equals the limit; no limit (0) means a step."""
    d = 0.9
    T_lim = min_jerk_duration_s(d, 0.5)
    assert T_lim == pytest.approx(1.875 * d / 0.5)
    assert min_jerk_duration_s(d, 0.0) == 0.0
    # A zero duration is a step: the target at once
    x, v = min_jerk(X0, X1, 0.0, 0.0)
    assert x == pytest.approx(X1) and v == pytest.approx([0.0] * 5)
