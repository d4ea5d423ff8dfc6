"""AUTO_LOITER (Hold) and POSCTL without sticks: hold a point; DO_REPOSITION (MAVSDK's goto)
flies to a new one at MPC_XY_CRUISE (or the speed given) and holds there.

Entered while moving, the hold point is where the reference comes to rest braking within the
auto limits (MPC_ACC_HOR, MPC_JERK_AUTO) raised to those of the setpoint it was flying
(`Commander.hold_limits`), as PX4's loiter "with braking", so it does not fly back
to where the mode was entered.
"""

from __future__ import annotations

import math

from autopilot.modes.base import ACCEPTED, FlightMode, Result, auto_limits, position_setpoint


class LoiterMode(FlightMode):
    name = "LOITER"
    flies_at_cruise = True

    def __init__(self, c):
        super().__init__(c)
        self._pending: tuple | None = None  # a hold point set before entering (takeoff, mission end)

    def hold_at(self, now_us: int, pos_ned_m, yaw_rad: float, speed_m_s: float = 0.0) -> None:
        """Hold at this point (flown to within the auto limits, `speed_m_s` capping the speed)."""
        self._pending = (tuple(pos_ned_m), yaw_rad, speed_m_s)

    def enter(self, now_us: int) -> Result:
        c = self.c
        if self._pending is None:
            if not c.armed or c.landed:
                return ACCEPTED
            lim = c.hold_limits()
            self._pending = (c.stopping_point(lim), c.ref_yaw(), 0.0)
        else:
            lim = auto_limits(self.c, self._pending[2])
        pos, yaw, speed = self._pending
        self._pending = None
        if c.armed and not c.landed:
            c.core.set_attitude_target(None)
            c.core.set_trajectory_setpoint(position_setpoint(now_us, pos, yaw, lim))
        return ACCEPTED

    def reposition(self, now_us: int, pos_ned_m, yaw_rad: float = math.nan, speed_m_s: float = 0.0) -> None:
        yaw = yaw_rad if math.isfinite(yaw_rad) else self.c.ref_yaw()
        self.hold_at(now_us, pos_ned_m, yaw, speed_m_s)
