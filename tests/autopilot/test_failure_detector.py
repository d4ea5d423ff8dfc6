"""The failure detector (PX4's FD_FAIL_R / FD_FAIL_P): a vehicle tilted past the limit for 0.3 s
is disarmed, instead of lying upside down with its motors at full power."""

from __future__ import annotations

import math

from autopilot.params import ParamStore
from autopilot.vehicle import Vehicle


def _fly_with_roll(roll_rad: float, seconds: float) -> Vehicle:
    v = Vehicle(ParamStore("tuned"), "truth")
    c, s = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    v.commander.arm_in_air()
    for k in range(int(seconds / 0.002)):
        t = k * 2000
        v.core.on_joints(t, (0.0, 0.0), (0.0, 0.0))
        v.core.on_truth(t, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (c, s, 0.0, 0.0), (0.0, 0.0, 0.0))
        v.before_step(t)
        v.core.step(t)
    return v


def test_a_vehicle_rolled_past_the_limit_is_disarmed():
    assert not _fly_with_roll(math.radians(120), 1.0).core.armed


def test_a_brief_or_small_tilt_keeps_it_armed():
    assert _fly_with_roll(math.radians(30), 1.0).core.armed
    assert _fly_with_roll(math.radians(120), 0.2).core.armed  # shorter than the 0.3 s trigger time
