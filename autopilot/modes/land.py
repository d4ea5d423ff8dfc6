"""AUTO_LAND: descend where the vehicle is (or above a given point) until the land detector sees
the ground; then the rotors idle and, COM_DISARM_LAND later, the commander disarms.

The descent speed is PX4's: MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, MPC_LAND_SPEED below
MPC_LAND_ALT2, a linear blend between, the height taken above home (no distance sensor). The
setpoint is a velocity (position free in z), so the vehicle keeps pushing down until it is
stopped by the ground, which the land detector needs. `LandMotion` is the descent the mission
and RTL reuse.
"""

from __future__ import annotations

import math

from autopilot.modes.base import FlightMode, R, Result, ACCEPTED, auto_limits, moved
from autopilot.topics import TrajectorySetpoint


class LandMotion:
    def __init__(self, c):
        self.c = c
        self.xy = (0.0, 0.0)
        self.yaw = 0.0

    def start(self, now_us: int, at_ne: tuple[float, float] | None = None) -> None:
        c = self.c
        n, e, _ = c.pos()
        self.xy = tuple(at_ne) if at_ne is not None else (n, e)
        self.yaw = c.ref_yaw()
        c.core.set_attitude_target(None)
        self.update(now_us)

    def speed(self) -> float:
        p = self.c.params
        h = self.c.height()
        alt1, alt2 = p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]
        fast, slow = p["MPC_Z_V_AUTO_DN"], p["MPC_LAND_SPEED"]
        if h >= alt1:
            return fast
        if h <= alt2 or alt1 <= alt2:
            return slow
        return slow + (fast - slow) * (h - alt2) / (alt1 - alt2)

    def update(self, now_us: int) -> None:
        c = self.c
        v = self.speed()
        c.core.set_trajectory_setpoint(TrajectorySetpoint(
            now_us, (self.xy[0], self.xy[1], math.nan), (0.0, 0.0, v), (math.nan,) * 3, self.yaw, math.nan,
            auto_limits(c, speed_down_m_s=v)))


class LandMode(FlightMode):
    name = "LAND"

    def __init__(self, c):
        super().__init__(c)
        self.motion = LandMotion(c)
        self._at: tuple[float, float] | None = None

    def land_at(self, at_ne) -> None:
        self._at = at_ne

    def enter(self, now_us: int) -> Result:
        if self.c.armed and not self.c.landed:
            self.motion.start(now_us, self._at)
        self._at = None
        return ACCEPTED

    def update(self, now_us: int, dt_s: float) -> None:
        if self.c.armed and not self.c.landed:
            self.motion.update(now_us)

    def landed_phase(self) -> int | None:
        return R.MAV_LANDED_STATE_LANDING

    def estimator_reset(self, dpos, dyaw: float) -> None:
        self.motion.xy = moved(self.motion.xy, dpos)
