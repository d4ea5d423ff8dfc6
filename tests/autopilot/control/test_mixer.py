"""Behaviour of the quad-X effectiveness and the prioritised allocation.

Conventions pinned here (autopilot/control/mixer.py docstring): PX4 quad-X order 0 front-right
CCW, 1 rear-left CCW, 2 front-left CW, 3 rear-right CW; body FRD torques (tau_x > 0 rolls right,
tau_y > 0 pitches nose up, tau_z > 0 yaws nose right, which CCW rotors' drag gives); commands are
thrust / Tmax in [0, 1]; under saturation collective thrust is kept first, then roll/pitch (scaled
together), then yaw.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from autopilot.control.mixer import Mixer, effectiveness_quad_x
from autopilot.params import ParamStore

P = ParamStore("paper")
ARM, KM, TMAX = P["CA_ROT_ARM_M"], P["CA_ROT_KM"], P["CA_ROT_TMAX_N"]
FR, RL, FL, RR = 0, 1, 2, 3
HOVER = 20.0  # N, about the vehicle's weight


@pytest.fixture
def mixer() -> Mixer:
    return Mixer(ARM, KM, TMAX)


def delivered(cmd) -> np.ndarray:
    """[T, tau_x, tau_y, tau_z] the rotors produce for normalised commands."""
    return effectiveness_quad_x(ARM, KM) @ (np.asarray(cmd) * TMAX)


def test_effectiveness_geometry_matches_px4_quad_x_order():
    """B columns: rotor 0 front-right CCW, 1 rear-left CCW, 2 front-left CW, 3 rear-right CW."""
    B = effectiveness_quad_x(ARM, KM)
    a = ARM / math.sqrt(2.0)
    assert B[0] == pytest.approx([1.0, 1.0, 1.0, 1.0])
    # tau_x = -y F: right rotors (y > 0) roll left, left rotors roll right
    assert B[1] == pytest.approx([-a, a, a, -a])
    # tau_y = x F: front rotors pitch nose up
    assert B[2] == pytest.approx([a, -a, a, -a])
    # tau_z: CCW rotors' drag yaws the body nose right (+)
    assert B[3] == pytest.approx([KM, KM, -KM, -KM])
    assert abs(np.linalg.det(B)) > 1e-6


def test_pure_thrust_gives_four_equal_commands(mixer):
    """Collective thrust alone: every rotor at T / (4 Tmax)."""
    out = mixer.allocate(HOVER, 0.0, 0.0, 0.0)
    assert out.rotor_cmd == pytest.approx([HOVER / (4 * TMAX)] * 4)
    assert not out.saturated
    assert (out.roll_pitch_scale, out.yaw_scale) == (1.0, 1.0)


def _diff(mixer, tx, ty, tz):
    base = np.array(mixer.allocate(HOVER, 0.0, 0.0, 0.0).rotor_cmd)
    return np.array(mixer.allocate(HOVER, tx, ty, tz).rotor_cmd) - base


def test_positive_roll_torque_raises_left_rotors(mixer):
    """tau_x > 0 (roll right, FRD): rear-left (1) and front-left (2) up, front-right (0) and rear-right (3) down."""
    d = _diff(mixer, 0.5, 0.0, 0.0)
    assert d[RL] > 0 and d[FL] > 0
    assert d[FR] < 0 and d[RR] < 0


def test_positive_pitch_torque_raises_front_rotors(mixer):
    """tau_y > 0 (nose up, FRD): front rotors 0 and 2 up, rear rotors 1 and 3 down."""
    d = _diff(mixer, 0.0, 0.5, 0.0)
    assert d[FR] > 0 and d[FL] > 0
    assert d[RL] < 0 and d[RR] < 0


def test_positive_yaw_torque_raises_ccw_rotors(mixer):
    """tau_z > 0 (nose right, FRD): the CCW rotors 0 and 1 up, the CW rotors 2 and 3 down."""
    d = _diff(mixer, 0.0, 0.0, 0.05)
    assert d[FR] > 0 and d[RL] > 0
    assert d[FL] < 0 and d[RR] < 0


@pytest.mark.parametrize("w", [(20.0, 0.3, -0.2, 0.05), (15.0, -0.5, 0.4, -0.1), (25.0, 0.0, 0.0, 0.2)])
def test_unsaturated_allocation_reproduces_the_demand(mixer, w):
    """B F = [T, tau_x, tau_y, tau_z] when no rotor saturates."""
    out = mixer.allocate(*w)
    assert not out.saturated
    assert delivered(out.rotor_cmd) == pytest.approx(list(w), abs=1e-9)


def test_near_max_thrust_roll_pitch_is_scaled_and_collective_kept(mixer):
    """Priority 1 then 2: at 95 % thrust a large roll/pitch demand is scaled (together), thrust kept."""
    # Given 95 % of the maximum collective thrust and a roll+pitch demand that cannot fit
    T = 0.95 * 4 * TMAX
    out = mixer.allocate(T, 2.0, -1.0, 0.0)
    w = delivered(out.rotor_cmd)
    # Then the collective thrust is delivered in full
    assert w[0] == pytest.approx(T)
    assert not out.thrust_saturated
    # And roll/pitch are scaled down by the same factor (direction kept)
    assert 0.0 < out.roll_pitch_scale < 1.0
    assert w[1] == pytest.approx(2.0 * out.roll_pitch_scale)
    assert w[2] == pytest.approx(-1.0 * out.roll_pitch_scale)
    assert out.saturated
    # And the most loaded rotor sits exactly at the limit
    assert max(out.rotor_cmd) == pytest.approx(1.0)


def test_yaw_is_dropped_before_roll_pitch(mixer):
    """Priority 3: a yaw demand that does not fit is scaled while roll/pitch are delivered in full."""
    # Given hover thrust, a roll demand that fits, and a yaw demand far beyond what the rotors can give
    out = mixer.allocate(HOVER, 1.0, 0.0, 1.0)
    w = delivered(out.rotor_cmd)
    # Then thrust and roll are exact, yaw is reduced
    assert out.roll_pitch_scale == 1.0
    assert 0.0 <= out.yaw_scale < 1.0
    assert w[0] == pytest.approx(HOVER)
    assert w[1] == pytest.approx(1.0)
    assert w[3] == pytest.approx(1.0 * out.yaw_scale)
    assert 0.0 < w[3] < 1.0
    assert out.saturated


def test_thrust_beyond_maximum_is_clamped_and_reported(mixer):
    """Collective thrust above 4 Tmax is clamped to 4 Tmax and reported as thrust saturation."""
    out = mixer.allocate(10 * TMAX, 0.0, 0.0, 0.0)
    assert out.rotor_cmd == pytest.approx([1.0] * 4)
    assert out.thrust_saturated and out.saturated


def test_negative_thrust_gives_zero_commands(mixer):
    """A negative collective demand is clamped to zero thrust (the rotors cannot push down)."""
    out = mixer.allocate(-5.0, 0.0, 0.0, 0.0)
    assert out.rotor_cmd == (0.0, 0.0, 0.0, 0.0)
    assert out.thrust_saturated


def test_commands_always_within_unit_interval(mixer):
    """For any demand (huge, negative, mixed), every command is within [0, 1]."""
    rng = random.Random(1)
    for _ in range(2000):
        w = (rng.uniform(-20, 80), rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-5, 5))
        out = mixer.allocate(*w)
        assert all(0.0 <= u <= 1.0 for u in out.rotor_cmd), w
        assert 0.0 <= out.roll_pitch_scale <= 1.0 and 0.0 <= out.yaw_scale <= 1.0


@pytest.mark.parametrize("taus", [(math.nan, 0.0, 0.0), (0.0, math.nan, 0.1), (0.2, 0.0, math.nan),
                                  (math.inf, 0.0, 0.0)])
def test_nan_torques_give_pure_thrust(mixer, taus):
    """Any non-finite torque drops all torques: four equal commands at the demanded thrust."""
    out = mixer.allocate(HOVER, *taus)
    assert out.rotor_cmd == pytest.approx([HOVER / (4 * TMAX)] * 4)
    assert all(math.isfinite(u) for u in out.rotor_cmd)


def test_nan_thrust_gives_zero_commands(mixer):
    """Actual behaviour: a NaN collective thrust is treated as zero (all rotors 0) and flagged."""
    out = mixer.allocate(math.nan, 0.1, 0.0, 0.0)
    assert out.rotor_cmd == (0.0, 0.0, 0.0, 0.0)
    assert out.thrust_saturated
