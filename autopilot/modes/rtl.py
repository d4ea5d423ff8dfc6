"""AUTO_RTL: climb to RTL_RETURN_ALT above home (if lower), fly home at MPC_XY_CRUISE, land there.

PX4 reports RTL until the vehicle has landed; the landing is `LandMotion`. `RtlMotion` is the
whole return, which a mission's NAV_RETURN_TO_LAUNCH item reuses.
"""

from __future__ import annotations

from autopilot.modes.base import ACCEPTED, FlightMode, R, Result, auto_limits, moved, position_setpoint
from autopilot.modes.land import LandMotion


class RtlMotion:
    def __init__(self, c):
        self.c = c
        self.phase = "climb"
        self.land = LandMotion(c)
        self._target = (0.0, 0.0, 0.0)

    def _fly(self, now_us: int, target) -> None:
        c = self.c
        self._target = target
        c.core.set_trajectory_setpoint(position_setpoint(now_us, target, c.ref_yaw(), auto_limits(c)))

    def start(self, now_us: int) -> None:
        c = self.c
        c.core.set_attitude_target(None)
        n, e, d = c.pos()
        self.phase = "climb"
        self._fly(now_us, (n, e, min(d, c.home[2] - c.params["RTL_RETURN_ALT"])))

    def _arrived(self) -> bool:
        c = self.c
        ref = c.core.bus.reference
        return ref is not None and c.shaper_locked() and max(
            abs(a - b) for a, b in zip(ref.pos_ned_m, self._target)) < 0.05

    def update(self, now_us: int) -> None:
        c = self.c
        if self.phase == "climb" and self._arrived():
            self.phase = "return"
            self._fly(now_us, (c.home[0], c.home[1], self._target[2]))
        elif self.phase == "return" and self._arrived():
            self.phase = "land"
            c.say(R.MAV_SEVERITY_INFO, "Return: landing at home")
            self.land.start(now_us, (c.home[0], c.home[1]))
        elif self.phase == "land":
            self.land.update(now_us)


class RtlMode(FlightMode):
    name = "RTL"
    flies_at_cruise = True

    def __init__(self, c):
        super().__init__(c)
        self.motion = RtlMotion(c)

    def enter(self, now_us: int) -> Result:
        c = self.c
        if c.home is None:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Return denied: no home position")
        if c.armed and not c.landed:
            self.motion.start(now_us)
        return ACCEPTED

    def update(self, now_us: int, dt_s: float) -> None:
        if self.c.armed and not self.c.landed:
            self.motion.update(now_us)

    def landed_phase(self) -> int | None:
        return R.MAV_LANDED_STATE_LANDING if self.motion.phase == "land" else None

    def estimator_reset(self, dpos, dyaw: float) -> None:
        m = self.motion
        m._target = moved(m._target, dpos)
        m.land.xy = moved(m.land.xy, dpos)
