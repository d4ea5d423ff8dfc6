"""The manual modes with MANUAL_CONTROL sticks, as PX4's multicopter flight tasks read them.

Input (PX4's mavlink receiver): x pitch stick (forward +), y roll stick (right +), r yaw stick
(clockwise +), each -1000..1000, z throttle 0..1000 (500 centre), MANUAL_CONTROL.target our
system (or 0). Sticks get PX4's deadzone MPC_HOLD_DZ and expo (MPC_XY_MAN_EXPO, MPC_Z_MAN_EXPO,
MPC_YAW_EXPO).

- POSCTL: the horizontal sticks command a velocity in the heading frame up to MPC_VEL_MANUAL,
  the throttle a climb rate up to MPC_Z_VEL_MAX_UP / _DN, the yaw stick a yaw rate up to
  MPC_MAN_Y_MAX; a centred stick holds position, altitude or heading where the vehicle comes to
  rest. Flown with the manual limits (MPC_ACC_HOR, MPC_JERK_MAX), so it feels like PX4's
  acceleration-based position mode (MPC_POS_MODE 4): no step ever reaches the rotors.
- ALTCTL: the horizontal sticks command a tilt up to MPC_MAN_TILT_MAX, flown as the horizontal
  acceleration g tan(tilt) with no position hold (centred sticks keep the velocity, as a level
  vehicle coasts); throttle and yaw as in POSCTL.
- STABILIZED (and MANUAL, which PX4 flies as stabilized on a multicopter): roll and pitch sticks
  command the attitude up to MPC_MAN_TILT_MAX, the throttle the collective thrust (MPC_MANTHR_MIN
  at the bottom, MPC_THR_HOVER at the centre, MPC_THR_MAX at the top), the yaw stick a yaw rate.
- Switching to any of them needs an input younger than COM_RC_LOSS_T; losing it is the RC-loss
  failsafe (NAV_RCL_ACT), which the commander runs. On the ground the vehicle lifts off when the
  throttle asks to climb (above the deadzone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.limits import motion_limits
from autopilot.modes.base import ACCEPTED, FlightMode, R, Result
from autopilot.topics import AttitudeTarget, TrajectorySetpoint

NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class ManualInput:
    time_us: int
    pitch: float  # -1..1, forward +
    roll: float  # -1..1, right +
    throttle: float  # -1..1, 0 centre
    yaw: float  # -1..1, clockwise +

    @classmethod
    def from_manual_control(cls, now_us: int, x: float, y: float, z: float, r: float) -> "ManualInput":
        def norm(v: float) -> float:
            return max(-1.0, min(1.0, v / 1000.0)) if math.isfinite(v) else 0.0
        thr = max(-1.0, min(1.0, z / 500.0 - 1.0)) if math.isfinite(z) else 0.0
        return cls(now_us, norm(x), norm(y), thr, norm(r))


def stick(v: float, deadzone: float, expo: float) -> float:
    """PX4's math::expo_deadzone: zero inside the deadzone, then rescaled and shaped by expo."""
    if abs(v) <= deadzone:
        return 0.0
    x = (v - math.copysign(deadzone, v)) / (1.0 - deadzone)
    return (1.0 - expo) * x + expo * x * x * x


class ManualMode(FlightMode):
    needs_manual_input = True
    variant = "POSCTL"

    def __init__(self, c):
        super().__init__(c)
        self._hold_xy: tuple[float, float] | None = None
        self._hold_d: float | None = None
        self._hold_yaw: float | None = None

    def enter(self, now_us: int) -> Result:
        c = self.c
        if not c.manual_fresh(now_us):
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED,
                          f"Switching to {self.name} denied: no manual control input")
        self._hold_xy = self._hold_d = self._hold_yaw = None
        return ACCEPTED

    def _sticks(self):
        p = self.c.params
        m = self.c.manual
        dz = p["MPC_HOLD_DZ"]
        return (stick(m.pitch, dz, p["MPC_XY_MAN_EXPO"]), stick(m.roll, dz, p["MPC_XY_MAN_EXPO"]),
                stick(m.throttle, dz, p["MPC_Z_MAN_EXPO"]), stick(m.yaw, dz, p["MPC_YAW_EXPO"]))

    def update(self, now_us: int, dt_s: float) -> None:
        c = self.c
        if not c.armed or c.manual is None:
            return
        fwd, right, thr, yaw_stick = self._sticks()
        if c.landed:
            if thr <= 0.0:
                return
            c.lift_off()
        p = c.params
        yaw_rate = yaw_stick * math.radians(p["MPC_MAN_Y_MAX"])
        if yaw_rate:
            self._hold_yaw = None
            yaw_sp = math.nan
        else:
            if self._hold_yaw is None:
                self._hold_yaw = c.ref_yaw()
            yaw_sp = self._hold_yaw
        if self.variant == "STABILIZED":
            tilt = math.radians(p["MPC_MAN_TILT_MAX"])
            hover, tmin, tmax = p["MPC_THR_HOVER"], p["MPC_MANTHR_MIN"], p["MPC_THR_MAX"]
            raw = c.manual.throttle
            thrust = hover + (tmax - hover) * raw if raw >= 0 else hover + (hover - tmin) * raw
            c.core.set_attitude_target(AttitudeTarget(now_us, c.manual.roll * tilt, -c.manual.pitch * tilt, yaw_sp,
                                                      thrust, yaw_rate_rad_s=yaw_rate))
            return
        c.core.set_attitude_target(None)
        lim = motion_limits(p, "manual")
        psi = c.ref_yaw()
        cy, sy = math.cos(psi), math.sin(psi)
        pos, vel, acc = list(NAN3), list(NAN3), list(NAN3)
        if self.variant == "POSCTL":
            if fwd or right:
                self._hold_xy = None
                v = p["MPC_VEL_MANUAL"]
                vel[0], vel[1] = v * (cy * fwd - sy * right), v * (sy * fwd + cy * right)
            else:
                if self._hold_xy is None:
                    b = c.stopping_point(lim)
                    self._hold_xy = (b[0], b[1])
                pos[0], pos[1] = self._hold_xy
                vel[0] = vel[1] = 0.0
        else:  # ALTCTL: stick -> tilt -> horizontal acceleration
            tilt = math.radians(p["MPC_MAN_TILT_MAX"])
            g = 9.80665
            af, ar = g * math.tan(fwd * tilt), g * math.tan(right * tilt)
            acc[0], acc[1] = cy * af - sy * ar, sy * af + cy * ar
        if thr:
            self._hold_d = None
            vel[2] = -thr * (p["MPC_Z_VEL_MAX_UP"] if thr > 0 else p["MPC_Z_VEL_MAX_DN"])
        else:
            if self._hold_d is None:
                self._hold_d = c.stopping_point(lim)[2]
            pos[2], vel[2] = self._hold_d, 0.0
        c.core.set_trajectory_setpoint(TrajectorySetpoint(now_us, tuple(pos), tuple(vel), tuple(acc), yaw_sp,
                                                          yaw_rate if yaw_rate else math.nan, lim))


class PositionMode(ManualMode):
    name, variant = "POSCTL", "POSCTL"


class AltitudeMode(ManualMode):
    name, variant = "ALTCTL", "ALTCTL"


class StabilizedMode(ManualMode):
    name, variant = "STABILIZED", "STABILIZED"


class ManualStabilizedMode(ManualMode):
    name, variant = "MANUAL", "STABILIZED"
