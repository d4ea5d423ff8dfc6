"""Mixer: effectiveness of the quad-X rotors from the geometry, and a prioritised allocation.

Rotors in PX4's quad-X order, body FRD positions at distance `arm` on the diagonals:
0 front-right CCW, 1 rear-left CCW, 2 front-left CW, 3 rear-right CW. A rotor's thrust F acts
along -z; its torque is r x F = (-y F, x F, 0) plus the drag reaction dir km F about z, where a
CCW rotor (dir = +1) yaws the body nose-right (+yaw in FRD).

Effectiveness B maps rotor thrusts to [T, tau_x, tau_y, tau_z]; it is square and invertible, so
the unconstrained allocation is F = B^-1 w. Under saturation the allocation keeps, in order:
collective thrust (clamped to what the rotors can give), then roll/pitch (scaled down together
until they fit), then yaw (scaled down until it fits). It reports which stages were scaled.
Commands are thrust over maximum thrust (the plant's linear rotor model), 0..1.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

# (x sign, y sign, spin) per rotor, PX4 quad-X order; spin +1 = CCW seen from above.
QUAD_X_LAYOUT = ((1, 1, 1), (-1, -1, 1), (1, -1, -1), (-1, 1, -1))


class Allocation(NamedTuple):
    rotor_cmd: tuple[float, float, float, float]
    thrust_saturated: bool
    roll_pitch_scale: float  # 1.0 = all of the roll/pitch demand delivered
    yaw_scale: float

    @property
    def saturated(self) -> bool:
        return self.thrust_saturated or self.roll_pitch_scale < 1.0 or self.yaw_scale < 1.0


def effectiveness_quad_x(arm_m: float, km_m: float) -> np.ndarray:
    """B (4x4): rows thrust (up, N), tau_x, tau_y, tau_z (N m, FRD); columns rotors 0..3."""
    a = arm_m / math.sqrt(2.0)
    B = np.empty((4, 4))
    for i, (sx, sy, spin) in enumerate(QUAD_X_LAYOUT):
        x, y = sx * a, sy * a
        B[:, i] = (1.0, -y, x, spin * km_m)
    return B


def _fit4(b0: float, b1: float, b2: float, b3: float, d0: float, d1: float, d2: float, d3: float,
          f_max: float) -> float:
    """Largest s in [0, 1] with 0 <= b_i + s d_i <= f_max for the four rotors (unrolled: it runs
    twice per attitude update)."""
    s = 1.0
    if d0 > 0.0:
        room = (f_max - b0) / d0
        if room < s:
            s = room
    elif d0 < 0.0:
        room = b0 / -d0
        if room < s:
            s = room
    if d1 > 0.0:
        room = (f_max - b1) / d1
        if room < s:
            s = room
    elif d1 < 0.0:
        room = b1 / -d1
        if room < s:
            s = room
    if d2 > 0.0:
        room = (f_max - b2) / d2
        if room < s:
            s = room
    elif d2 < 0.0:
        room = b2 / -d2
        if room < s:
            s = room
    if d3 > 0.0:
        room = (f_max - b3) / d3
        if room < s:
            s = room
    elif d3 < 0.0:
        room = b3 / -d3
        if room < s:
            s = room
    return s if s > 0.0 else 0.0


class Mixer:
    __slots__ = ("f_max", "_cols")

    def __init__(self, arm_m: float, km_m: float, thrust_max_n: float):
        self.f_max = thrust_max_n
        Binv = np.linalg.inv(effectiveness_quad_x(arm_m, km_m))
        self._cols = tuple(tuple(Binv[:, j].tolist()) for j in range(4))

    def allocate(self, thrust_n: float, tau_x: float, tau_y: float, tau_z: float) -> Allocation:
        f_max = self.f_max
        (t0, t1, t2, t3), (x0, x1, x2, x3), (y0, y1, y2, y3), (z0, z1, z2, z3) = self._cols
        t_max = 4.0 * f_max
        thrust_sat = not (0.0 <= thrust_n <= t_max)
        thrust = 0.0 if not (thrust_n > 0.0) else (t_max if thrust_n > t_max else thrust_n)
        if not (math.isfinite(tau_x) and math.isfinite(tau_y) and math.isfinite(tau_z)):
            tau_x = tau_y = tau_z = 0.0
        b0, b1, b2, b3 = thrust * t0, thrust * t1, thrust * t2, thrust * t3
        r0, r1 = tau_x * x0 + tau_y * y0, tau_x * x1 + tau_y * y1
        r2, r3 = tau_x * x2 + tau_y * y2, tau_x * x3 + tau_y * y3
        s_rp = _fit4(b0, b1, b2, b3, r0, r1, r2, r3, f_max)
        b0, b1, b2, b3 = b0 + s_rp * r0, b1 + s_rp * r1, b2 + s_rp * r2, b3 + s_rp * r3
        w0, w1, w2, w3 = tau_z * z0, tau_z * z1, tau_z * z2, tau_z * z3
        s_yaw = _fit4(b0, b1, b2, b3, w0, w1, w2, w3, f_max)
        inv = 1.0 / f_max
        u0, u1 = (b0 + s_yaw * w0) * inv, (b1 + s_yaw * w1) * inv
        u2, u3 = (b2 + s_yaw * w2) * inv, (b3 + s_yaw * w3) * inv
        return Allocation((0.0 if u0 < 0.0 else (1.0 if u0 > 1.0 else u0),
                           0.0 if u1 < 0.0 else (1.0 if u1 > 1.0 else u1),
                           0.0 if u2 < 0.0 else (1.0 if u2 > 1.0 else u2),
                           0.0 if u3 < 0.0 else (1.0 if u3 > 1.0 else u3)), thrust_sat, s_rp, s_yaw)
