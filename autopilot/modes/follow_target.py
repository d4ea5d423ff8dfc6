"""AUTO_FOLLOW_TARGET (MAVSDK's follow_me), as PX4's FlightTaskAutoFollowTarget.

The target comes in FOLLOW_TARGET messages (latitude, longitude, altitude AMSL, velocity NED)
and is low-pass filtered with FLW_TGT_RS (0 follows every sample, 1 hardly moves) and predicted
ahead with its velocity. The vehicle keeps FLW_TGT_DST from it at FLW_TGT_FA (degrees from the
target's course, clockwise; 180 behind it) and faces it; its height is FLW_TGT_HT above home
(FLW_TGT_ALT_M 0, 2D tracking; 1, terrain, flown as 0 without a terrain estimate) or above the
target (2, 3D tracking), never below FLW_TGT_MIN_ALT above home (PX4's emergency ascent below its
minimum safety altitude). It climbs or descends to that height before it moves horizontally (PX4:
ALT_ACCEPTANCE_THRESHOLD), follows at most FLW_TGT_MAX_VEL horizontally, and holds where it is
while no target has arrived for FLW_TGT_TIMEOUT (PX4: "Stay in current position").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.limits import motion_limits
from autopilot.modes.base import ACCEPTED, FlightMode, R, Result, position_setpoint

ALT_ACCEPTANCE_M = 3.0
MIN_SPEED_FOR_HEADING_M_S = 0.1


@dataclass(frozen=True)
class TargetFix:
    time_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]


class FollowTargetMode(FlightMode):
    name = "FOLLOW_TARGET"

    def __init__(self, c):
        super().__init__(c)
        self.fix: TargetFix | None = None
        self._filtered: list[float] | None = None
        self._course = 0.0
        self._last_us = 0

    def receive(self, fix: TargetFix) -> None:
        self.fix = fix

    def enter(self, now_us: int) -> Result:
        c = self.c
        if not c.armed or c.landed:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Follow target denied: not flying")
        self._filtered = None
        self._course = c.ref_yaw()  # until the target moves, look at it from where the vehicle is
        self._hold(now_us)
        return ACCEPTED

    def _hold(self, now_us: int) -> None:
        c = self.c
        c.core.set_attitude_target(None)
        c.core.set_trajectory_setpoint(position_setpoint(now_us, c.ref_pos(), c.ref_yaw(),
                                                         motion_limits(c.params, "auto")))

    def update(self, now_us: int, dt_s: float) -> None:
        c, p, fix = self.c, self.c.params, self.fix
        if fix is None or now_us - fix.time_us > p["FLW_TGT_TIMEOUT"] * 1e6:
            if self._filtered is not None:
                self._filtered = None
                self._hold(now_us)
            return
        tau = max(0.0, (now_us - fix.time_us) * 1e-6)
        predicted = [fix.pos_ned_m[i] + fix.vel_ned_m_s[i] * tau for i in range(3)]
        if self._filtered is None:
            self._filtered = predicted
        else:
            alpha = min(1.0, dt_s / max(p["FLW_TGT_RS"] * 2.0, 1e-6)) if p["FLW_TGT_RS"] > 0 else 1.0
            self._filtered = [f + alpha * (q - f) for f, q in zip(self._filtered, predicted)]
        vn, ve = fix.vel_ned_m_s[0], fix.vel_ned_m_s[1]
        if math.hypot(vn, ve) > MIN_SPEED_FOR_HEADING_M_S:
            self._course = math.atan2(ve, vn)
        tn, te, td = self._filtered
        ang = self._course + math.radians(p["FLW_TGT_FA"])
        dist = p["FLW_TGT_DST"]
        want = [tn + dist * math.cos(ang), te + dist * math.sin(ang), 0.0]
        home_d = (c.home or c.pos())[2]
        if int(p["FLW_TGT_ALT_M"]) == 2:
            want[2] = td - p["FLW_TGT_HT"]
        else:
            want[2] = home_d - p["FLW_TGT_HT"]
        want[2] = min(want[2], home_d - p["FLW_TGT_MIN_ALT"])
        here = c.pos()
        if abs(want[2] - here[2]) > ALT_ACCEPTANCE_M:
            want[0], want[1] = here[0], here[1]  # reach the height first
            vel = (0.0, 0.0, 0.0)
        else:
            vel = (vn, ve, 0.0)
        look = math.atan2(te - here[1], tn - here[0]) if math.hypot(te - here[1], tn - here[0]) > 1.0 else c.ref_yaw()
        lim = motion_limits(p, "auto", speed_xy_m_s=p["FLW_TGT_MAX_VEL"])
        c.core.set_attitude_target(None)
        c.core.set_trajectory_setpoint(position_setpoint(now_us, want, look, lim, vel_ned_m_s=vel))
