"""AUTO_TAKEOFF: climb straight up at MPC_TKO_SPEED to the takeoff altitude, then hold there.

The altitude is the requested one, raised to MIS_TAKEOFF_ALT above home when it is lower ("Using
minimum takeoff altitude", as PX4's navigator: critical when a lower altitude was asked for,
info when none was), and never lower than where the vehicle is ("Already higher than takeoff
altitude"). The climb is done within NAV_MC_ALT_RAD of the altitude; the mode then holds at the
takeoff point (LOITER). `TakeoffMotion` is the climb itself, which the mission reuses.
"""

from __future__ import annotations

import math

from autopilot.modes.base import ACCEPTED, FlightMode, R, Result, auto_limits, moved, position_setpoint


def takeoff_altitude_d(c, alt_amsl_m: float) -> tuple[float, str, int]:
    """(target down coordinate, message, severity) for a takeoff to `alt_amsl_m` (NaN: none given)."""
    p = c.params
    home_d = (c.home or c.pos())[2]
    min_d = home_d - p["MIS_TAKEOFF_ALT"]
    text, sev = "", R.MAV_SEVERITY_INFO
    if math.isfinite(alt_amsl_m) and c.origin is not None:
        target_d = -(alt_amsl_m - c.origin.alt_m)
        if target_d > min_d:
            if target_d > min_d + 0.1:  # PX4 does not complain about less than 10 cm
                text, sev = f"Using minimum takeoff altitude: {p['MIS_TAKEOFF_ALT']:.2f} m", R.MAV_SEVERITY_CRITICAL
            target_d = min_d
    else:
        target_d = min_d
        text = f"Using minimum takeoff altitude: {p['MIS_TAKEOFF_ALT']:.2f} m"
    return target_d, text, sev


class TakeoffMotion:
    def __init__(self, c):
        self.c = c
        self.target = (0.0, 0.0, 0.0)
        self.yaw = 0.0

    def start(self, now_us: int, target_d: float) -> None:
        c = self.c
        n, e, d = c.pos()
        self.target = (n, e, min(target_d, d))
        self.yaw = c.ref_yaw()
        c.core.set_attitude_target(None)
        c.core.set_trajectory_setpoint(position_setpoint(
            now_us, self.target, self.yaw, auto_limits(c, speed_up_m_s=c.params["MPC_TKO_SPEED"])))

    def done(self) -> bool:
        return abs(self.c.pos()[2] - self.target[2]) <= self.c.params["NAV_MC_ALT_RAD"]


class TakeoffMode(FlightMode):
    name = "TAKEOFF"

    def __init__(self, c):
        super().__init__(c)
        self.motion = TakeoffMotion(c)

    def start(self, now_us: int, target_d: float) -> Result:
        self.motion.start(now_us, target_d)
        return ACCEPTED

    def update(self, now_us: int, dt_s: float) -> None:
        if self.motion.done():
            c = self.c
            c.say(R.MAV_SEVERITY_INFO, "Takeoff complete")
            c.modes["LOITER"].hold_at(now_us, self.motion.target, self.motion.yaw)
            c.switch("LOITER", now_us)

    def landed_phase(self) -> int | None:
        return R.MAV_LANDED_STATE_TAKEOFF

    def estimator_reset(self, dpos, dyaw: float) -> None:
        self.motion.target = moved(self.motion.target, dpos)
