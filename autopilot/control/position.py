"""Position loop: eqs. (17) and (18) in the series form printed, with the conventions they need.

    u_xy = Kp [e_xy + Ki int(e_xy) - Kd v_xy - Kdd a_xy]          (17)
    u_z  = Kp [e_z  + Ki int(e_z)  - Kd v_z  - Kdd a_z ]          (18)

Decisions (each pinned by a test):
- The paper's axes: x forward, y left, z up, in the yaw-rotated (heading) frame. x error drives
  the pitch demand, y error the roll demand; the printed Kp = [10, -10] is stabilising because a
  positive roll (about x forward, z up) tilts the thrust towards -y. The gains are kept in the
  paper's sign convention (POS_X_P = 10, POS_Y_P = -10) and converted to NED here, once.
- The output is read as an acceleration: the demanded angle is atan(u / g) in the paper's axes
  (roll_ned = roll_paper, pitch_ned = -pitch_paper), limited to POS_TILT_MAX.
- Thrust has gravity feed-forward, which eq. (18) omits: T = m (g + u_z) / (cos(roll) cos(pitch)).
- The z Kdd term would be an algebraic loop (thrust -> acceleration -> thrust); it is solved
  implicitly, taking the achieved vertical acceleration as the demanded one:
  u_z = Kp [e_z + Ki int(e_z) - Kd v_z] / (1 + Kp Kdd).
- In x-y the attitude dynamics break that loop, so Kdd acts on the measured acceleration.
- A non-finite input (a failed estimate, a NaN setpoint) gives a level, hover-thrust demand and
  leaves the integrators as they were; it never reaches the tilt limit or the integrators.
- The tilt limit (MPC_TILTMAX_AIR) is on the tilt angle acos(cos roll cos pitch), as PX4's: a
  demand beyond it is scaled down with its direction kept (`shaping.limit_tilt`); below it the
  two angles are exactly the per-axis atan(u / g).
- Optional, off in the `paper` preset: velocity feed-forward of the reference rate
  (v -> v - ff v_ref); acceleration feed-forward of the shaped body reference (POS_ACC_FF):
  u -> Kp [... - Kdd (a - ff a_ref)] + ff a_ref per axis, the output being an acceleration, so a
  reference the vehicle follows exactly needs no error at all (in z the implicit Kdd solve leaves
  u_z = Kp [...] / (1 + Kp Kdd) + ff a_ref_up), and the rate of the tilt that acceleration needs
  (from the reference's jerk) as a roll / pitch rate feed-forward for the attitude loop; CLIK
  gives no acceleration, so the paper's task is unchanged; conditional integration (anti-windup):
  only within POS_I_WIN_M of the reference, and only once the reference has moved slower than
  POS_I_VREF for I_REST_S (so the integrators do not wind up during an approach, yet still take
  out a steady disturbance such as wind or a payload once the reference is at rest; "for I_REST_S":
  a streamed end-effector target is a staircase of short paths with rests between the samples,
  as long as the stream's period in vehicle time, which depends on the simulation speed when the
  stream is paced by wall clock: integrating in those rests wound the integrators up on the lag
  during a line and overshot the end of it by a centimetre); integrator clamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from autopilot.control.shaping import limit_tilt

_ZERO3 = (0.0, 0.0, 0.0)
I_REST_S = 1.0  # POS_I_VREF: the reference counts as at rest once it has been slower for this long


@dataclass(frozen=True)
class PositionGains:
    kp_x: float = 10.0
    kp_y: float = -10.0
    ki_xy: float = 0.1
    kd_xy: float = 7.0
    kdd_xy: float = 1.0
    kp_z: float = 10.0
    ki_z: float = 0.1
    kd_z: float = 5.0
    kdd_z: float = 1.0
    vel_ff: float = 0.0
    acc_ff: float = 0.0
    i_window_m: float = 0.0  # 0 = integrate always
    i_vref_m_s: float = 0.0  # integrate only while the reference speed is below this (0 = always)
    i_limit: float = 5.0
    tilt_max_rad: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    mass_kg: float = 2.11
    gravity_m_s2: float = 9.80665
    thrust_max_n: float = 41.4
    thrust_min_n: float = 0.0  # MPC_THR_MIN's (0 in the paper's law)


class AttitudeDemand(NamedTuple):
    roll_rad: float  # NED/FRD
    pitch_rad: float
    thrust_n: float  # collective, along -z body
    roll_rate_rad_s: float = 0.0  # rate feed-forward of the shaped reference (POS_ACC_FF)
    pitch_rate_rad_s: float = 0.0


def _integrate(i: float, e: float, dt: float, window: float, lim: float) -> float:
    if window > 0.0 and abs(e) > window:
        return i
    i += e * dt
    return lim if i > lim else (-lim if i < -lim else i)


def _all_finite(*groups) -> bool:
    isf = math.isfinite
    for grp in groups:
        for x in grp:
            if not isf(x):
                return False
    return True


class PositionPid:
    """Integrator state for the three axes (forward, left, up: the paper's heading axes)."""

    __slots__ = ("g", "i_fwd", "i_left", "i_up", "rest_s")

    def __init__(self, gains: PositionGains):
        self.g = gains
        self.reset()

    def reset(self) -> None:
        self.i_fwd = self.i_left = self.i_up = 0.0
        self.rest_s = I_REST_S  # a reset is no motion: a hold integrates at once

    def update(self, pos_ned_m, vel_ned_m_s, acc_ned_m_s2, yaw_rad: float, roll_rad: float, pitch_rad: float,
               pos_ref_ned_m, vel_ref_ned_m_s, dt_s: float, acc_ref_ned_m_s2=_ZERO3,
               jerk_ref_ned_m_s3=_ZERO3) -> AttitudeDemand:
        g = self.g
        if not _all_finite(pos_ned_m, vel_ned_m_s, acc_ned_m_s2, pos_ref_ned_m, vel_ref_ned_m_s, acc_ref_ned_m_s2,
                           (yaw_rad, roll_rad, pitch_rad, dt_s)):
            # A non-finite input is no measurement: level at hover thrust, integrators untouched.
            return AttitudeDemand(0.0, 0.0, min(g.mass_kg * g.gravity_m_s2, g.thrust_max_n))
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        en = pos_ref_ned_m[0] - pos_ned_m[0]
        ee = pos_ref_ned_m[1] - pos_ned_m[1]
        ff = g.vel_ff
        vn = vel_ned_m_s[0] - ff * vel_ref_ned_m_s[0]
        ve = vel_ned_m_s[1] - ff * vel_ref_ned_m_s[1]
        # heading frame: forward = c n + s e, left = -(right) = s n - c e, up = -down
        e_f, e_l = c * en + s * ee, s * en - c * ee
        v_f, v_l = c * vn + s * ve, s * vn - c * ve
        a_f = c * acc_ned_m_s2[0] + s * acc_ned_m_s2[1]
        a_l = s * acc_ned_m_s2[0] - c * acc_ned_m_s2[1]
        e_u = -(pos_ref_ned_m[2] - pos_ned_m[2])
        v_u = -(vel_ned_m_s[2] - ff * vel_ref_ned_m_s[2])

        vr = vel_ref_ned_m_s
        if vr[0] * vr[0] + vr[1] * vr[1] + vr[2] * vr[2] < g.i_vref_m_s * g.i_vref_m_s:
            self.rest_s += dt_s
        else:
            self.rest_s = 0.0
        if g.i_vref_m_s <= 0.0 or self.rest_s >= I_REST_S:
            self.i_fwd = _integrate(self.i_fwd, e_f, dt_s, g.i_window_m, g.i_limit)
            self.i_left = _integrate(self.i_left, e_l, dt_s, g.i_window_m, g.i_limit)
            self.i_up = _integrate(self.i_up, e_u, dt_s, g.i_window_m, g.i_limit)

        u_x = g.kp_x * (e_f + g.ki_xy * self.i_fwd - g.kd_xy * v_f - g.kdd_xy * a_f)
        u_y = g.kp_y * (e_l + g.ki_xy * self.i_left - g.kd_xy * v_l - g.kdd_xy * a_l)
        u_z = g.kp_z * (e_u + g.ki_z * self.i_up - g.kd_z * v_u) / (1.0 + g.kp_z * g.kdd_z)
        af = g.acc_ff
        rate_r = rate_p = 0.0
        if af and (acc_ref_ned_m_s2 != _ZERO3 or jerk_ref_ned_m_s3 != _ZERO3):  # (CLIK's references: none)
            ar = acc_ref_ned_m_s2
            ar_f = af * (c * ar[0] + s * ar[1])
            ar_l = af * (s * ar[0] - c * ar[1])
            # u_x is the forward acceleration; u_y is minus the leftward one (Kp_y < 0 convention)
            u_x += g.kp_x * g.kdd_xy * ar_f + ar_f
            u_y += g.kp_y * g.kdd_xy * ar_l - ar_l
            u_z -= af * ar[2]
            # The tilt the feed-forward acceleration needs changes at d/dt atan(a / g): its rate is
            # fed forward too, so the attitude loop's lag does not delay the acceleration.
            jr = jerk_ref_ned_m_s3
            gg = g.gravity_m_s2
            jf, jl = af * (c * jr[0] + s * jr[1]), af * (s * jr[0] - c * jr[1])
            rate_p = -(jf / gg) / (1.0 + (ar_f / gg) ** 2)
            rate_r = -(jl / gg) / (1.0 + (ar_l / gg) ** 2)

        tilt = g.tilt_max_rad
        pitch_paper = math.atan(u_x / g.gravity_m_s2)
        roll_paper = math.atan(u_y / g.gravity_m_s2)
        roll_sp, pitch_sp = limit_tilt(roll_paper, -pitch_paper, tilt)
        cos_tilt = max(math.cos(roll_rad) * math.cos(pitch_rad), 0.5)
        thrust = g.mass_kg * (g.gravity_m_s2 + u_z) / cos_tilt
        thrust = g.thrust_min_n if not (thrust > g.thrust_min_n) else min(thrust, g.thrust_max_n)
        return AttitudeDemand(roll_sp, pitch_sp, thrust, rate_r, rate_p)
