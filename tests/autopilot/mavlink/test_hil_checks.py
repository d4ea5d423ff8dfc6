"""The boundary checks' one-comparison good paths name the same failures as their per-value loops."""

import math

import pytest

from autopilot.mavlink import hil_checks as H

NAN, INF = math.nan, math.inf
GOOD = dict(p=(1.0, -2.0, -3.0), v=(0.1, 0.2, 0.3), a=(0.0, 0.0, -9.8), q=(1.0, 0.0, 0.0, 0.0), w=(0.01, 0.02, 0.03))


def truth(**change):
    return H.bad_ground_truth_values(*({**GOOD, **change}[k] for k in ("p", "v", "a", "q", "w")))


def test_good_ground_truth_and_joints_pass():
    assert truth() is None
    assert truth(q=(0.5, 0.5, 0.5, 0.5), p=(999_999.0, 0.0, -999_999.0)) is None
    assert H.bad_joints((math.pi, -math.pi), (100.0, -100.0)) is None
    assert H.bad_joints([0.1, 0.2], [0.0, 0.0]) is None


@pytest.mark.parametrize("change, reason", [
    (dict(p=(NAN, 0.0, 0.0)), "position not finite"),
    (dict(p=(0.0, 0.0, 2e6)), "position 2e+06 beyond +-1e+06"),
    (dict(v=(0.0, INF, 0.0)), "velocity not finite"),
    (dict(a=(0.0, 0.0, -2e5)), "acceleration -200000 beyond +-100000"),
    (dict(q=(0.0, 0.0, 0.0, 0.0)), "q norm 0 is not 1"),
    (dict(q=(NAN, 0.0, 0.0, 0.0)), "q not finite"),
    (dict(w=(0.0, 0.0, 1e4)), "angular velocity 10000 beyond +-1000"),
    (dict(p=(NAN, 0.0, 0.0), w=(NAN, 0.0, 0.0)), "position not finite"),  # the first bad field is named
    (dict(q=(2.0, 0.0, 0.0, 0.0), w=(1e4, 0.0, 0.0)), "q norm 2 is not 1"),
])
def test_bad_ground_truth_names_the_first_bad_field(change, reason):
    assert truth(**change) == reason


@pytest.mark.parametrize("q, v, reason", [
    ((NAN, 0.0), (0.0, 0.0), "joint position not finite"),
    ((0.0, 4.0), (0.0, 0.0), "joint position 4 beyond +-3.14159"),
    ((0.0, 0.0), (0.0, -INF), "joint velocity not finite"),
    ((0.0, 0.0), (150.0, 0.0), "joint velocity 150 beyond +-100"),
    ((0.0, 0.0, NAN), (0.0, 0.0), "joint position not finite"),  # not a pair: the per-value loop
])
def test_bad_joints_names_the_bad_value(q, v, reason):
    assert H.bad_joints(q, v) == reason
