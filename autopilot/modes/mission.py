"""AUTO_MISSION: fly the uploaded mission item by item (the items, frames and checks are
autopilot.navigator's).

- NAV_TAKEOFF: TakeoffMotion to the item's altitude (raised to MIS_TAKEOFF_ALT if lower).
- NAV_WAYPOINT / NAV_LOITER_TIME / NAV_LOITER_UNLIM: fly to the point at the mission's cruise
  speed (MPC_XY_CRUISE, or DO_CHANGE_SPEED's); reached within the acceptance radius (param2, else
  NAV_ACC_RAD) and NAV_MC_ALT_RAD vertically; then hold param1 seconds at the point (LOITER_UNLIM:
  forever). Yaw param4 in degrees; NaN faces the waypoint while it is more than 1 m away (PX4's
  MPC_YAW_MODE 0). A waypoint with no hold is flown through: the next item starts at once.
- NAV_END_EFFECTOR_WAYPOINT (the dialect): the end-effector to the point (CLIK), reached when it
  has been within param2 (else EE_ACC_RAD) for half a second, then held param1 seconds.
- NAV_DELAY: hold here param1 seconds. NAV_LAND: fly above the point, then LandMotion.
  NAV_RETURN_TO_LAUNCH: RtlMotion. DO_CHANGE_SPEED, DO_SET_ACTUATOR: applied at once.
- A mission started on the ground with a first flying item takes off to MIS_TAKEOFF_ALT first.
- After the last item the vehicle holds where that item put it (the last waypoint itself, not
  where its acceptance radius was entered), as PX4; after a landing or a return it stays landed.
"""

from __future__ import annotations

import math

from mavlink_dialect import mavlink as M

from autopilot.modes.base import ACCEPTED, FlightMode, R, Result, auto_limits, position_setpoint
from autopilot.modes.land import LandMotion
from autopilot.modes.rtl import RtlMotion
from autopilot.modes.takeoff import TakeoffMotion, takeoff_altitude_d
from autopilot.navigator import EE_WAYPOINT, SKIPPED, STATE_ACTIVE, STATE_COMPLETE, is_here, item_position
from autopilot.topics import EeTarget

HOLD_ITEMS = (M.MAV_CMD_NAV_WAYPOINT, EE_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME)


class MissionMode(FlightMode):
    name = "MISSION"
    flies_at_cruise = True

    def __init__(self, c):
        super().__init__(c)
        self.nav = c.navigator
        self.takeoff = TakeoffMotion(c)
        self.land = LandMotion(c)
        self.rtl = RtlMotion(c)
        self._phase = "idle"
        self._hold_until_us: int | None = None
        self._within_since: int | None = None
        self._target = None
        self._yaw = 0.0
        self._cruise: float | None = None

    def enter(self, now_us: int) -> Result:
        nav = self.nav
        if nav is None or not nav.has_mission():
            return Result(R.MAV_RESULT_DENIED, "Mission start denied: no valid mission")
        self.c.core.set_attitude_target(None)
        nav.start(now_us)
        self._phase = "begin"
        self._cruise = None
        for it in nav.items()[:nav.current()]:  # resumed: the speed the mission had set (PX4 replays it)
            if it.command == M.MAV_CMD_DO_CHANGE_SPEED and math.isfinite(it.param2) and it.param2 > 0:
                self._cruise = it.param2
        return ACCEPTED

    def speed_changed(self, now_us: int) -> None:
        self._cruise = self.c.cruise_m_s  # for the rest of the mission, as its own DO_CHANGE_SPEED item
        super().speed_changed(now_us)

    def landed_phase(self) -> int | None:
        if self._phase in ("pretakeoff", "takeoff"):
            return R.MAV_LANDED_STATE_TAKEOFF
        if self._phase == "landing" or (self._phase == "rtl" and self.rtl.phase == "land"):
            return R.MAV_LANDED_STATE_LANDING
        return None

    # -- item helpers ----------------------------------------------------------------------
    def _fly_to(self, now_us: int, pos, yaw: float) -> None:
        c = self.c
        self._target, self._yaw = tuple(pos), yaw
        c.core.set_attitude_target(None)
        c.core.set_trajectory_setpoint(position_setpoint(now_us, pos, yaw, auto_limits(c, self._cruise or 0.0)))

    def _advance(self, now_us: int) -> None:
        nav, c = self.nav, self.c
        items = nav.items()
        cur = nav.current()
        nav.reached.append(cur)
        if cur + 1 >= len(items):
            nav.state = STATE_COMPLETE
            self._phase = "done"
            last = items[cur].command if items else None
            if last not in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH) and not c.landed:
                if self._target is not None and last != EE_WAYPOINT:
                    c.modes["LOITER"].hold_at(now_us, self._target, self._yaw, self._cruise or 0.0)
                c.say(R.MAV_SEVERITY_INFO, "Mission finished, holding")
                c.switch("LOITER", now_us)
            return
        nav.set_current(cur + 1)
        self._phase = "begin"

    def update(self, now_us: int, dt_s: float) -> None:
        nav, c = self.nav, self.c
        items = nav.items()
        if nav.state != STATE_ACTIVE or not items or not c.armed:
            return
        cur = nav.current()
        if cur >= len(items):
            nav.state = STATE_COMPLETE
            return
        it = items[cur]
        cmd = it.command
        if self._phase == "begin":
            self._hold_until_us = None
            self._within_since = None
            if c.landed and cmd not in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND):
                target_d, text, sev = takeoff_altitude_d(c, math.nan)
                if text:
                    c.say(sev, text)
                c.lift_off()
                self.takeoff.start(now_us, target_d)
                self._phase = "pretakeoff"
                return
            self._begin(now_us, it)
            return
        if self._phase == "pretakeoff":
            if self.takeoff.done():
                self._begin(now_us, it)
            return
        if self._phase == "takeoff":
            if self.takeoff.done():
                self._target, self._yaw = self.takeoff.target, self.takeoff.yaw
                self._phase = "holding"
                self._hold_until_us = now_us
            return
        if self._phase == "going":
            if self._arrived(it):
                hold_s = it.param1 if cmd in HOLD_ITEMS and math.isfinite(it.param1) else 0.0
                self._hold_until_us = now_us + int(max(0.0, hold_s) * 1e6)
                self._phase = "holding"
            else:
                return
        if self._phase == "holding":
            if cmd != M.MAV_CMD_NAV_LOITER_UNLIM and now_us >= self._hold_until_us:
                self._advance(now_us)
            return
        if self._phase == "going_to_land":
            here = c.pos()
            if math.hypot(here[0] - self._target[0], here[1] - self._target[1]) <= self._radius(it):
                self.land.start(now_us, (self._target[0], self._target[1]))
                self._phase = "landing"
            return
        if self._phase == "landing":
            if c.landed:
                self._advance(now_us)
            else:
                self.land.update(now_us)
            return
        if self._phase == "rtl":
            if c.landed:
                self._advance(now_us)
            else:
                self.rtl.update(now_us)

    def _radius(self, it) -> float:
        r = it.param2 if it.command == M.MAV_CMD_NAV_WAYPOINT and math.isfinite(it.param2) and it.param2 > 0 else 0.0
        return r or self.c.params["NAV_ACC_RAD"]

    def _begin(self, now_us: int, it) -> None:
        c = self.c
        cmd = it.command
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(it.param2) and it.param2 > 0:
                self._cruise = it.param2
            self._advance(now_us)
            return
        if cmd == M.MAV_CMD_DO_SET_ACTUATOR:
            c.set_joints(now_us, it.param1, it.param2)
            self._advance(now_us)
            return
        if cmd in SKIPPED:
            self._advance(now_us)
            return
        if cmd == M.MAV_CMD_NAV_DELAY:
            self._fly_to(now_us, c.ref_pos(), c.ref_yaw())
            self._hold_until_us = now_us + int(max(0.0, it.param1 if math.isfinite(it.param1) else 0.0) * 1e6)
            self._phase = "holding"
            return
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.rtl.start(now_us)
            self._phase = "rtl"
            return
        if cmd == M.MAV_CMD_NAV_LAND:
            if not is_here(it):
                pos = item_position(c, it)
                self._fly_to(now_us, (pos[0], pos[1], c.ref_pos()[2]), c.ref_yaw())
                self._phase = "going_to_land"
                return
            self.land.start(now_us)
            self._phase = "landing"
            return
        pos = item_position(c, it)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt_amsl = c.origin.alt_m - pos[2] if c.origin is not None else math.nan
            target_d, text, sev = takeoff_altitude_d(c, alt_amsl)
            if text and c.landed:
                c.say(sev, text)
            if c.landed:
                c.lift_off()
            self.takeoff.start(now_us, target_d)
            self._phase = "takeoff"
            return
        if cmd == EE_WAYPOINT:
            ee_now = c.core.bus.ee_target
            pitch = math.radians(it.param3) if math.isfinite(it.param3) else (ee_now.pitch_rad if ee_now else 0.0)
            yaw = math.radians(it.param4) if math.isfinite(it.param4) else (ee_now.yaw_rad if ee_now else 0.0)
            c.core.set_attitude_target(None)
            c.core.set_ee_target(EeTarget(pos, yaw, pitch))
            self._target = pos
            self._phase = "going"
            return
        here = c.ref_pos()
        if math.isfinite(it.param4):
            yaw = math.radians(it.param4)
        elif math.hypot(pos[0] - here[0], pos[1] - here[1]) > 1.0:
            yaw = math.atan2(pos[1] - here[1], pos[0] - here[0])
        else:
            yaw = c.ref_yaw()
        self._fly_to(now_us, pos, yaw)
        self._phase = "going"

    def _arrived(self, it) -> bool:
        c = self.c
        p = c.params
        if it.command == EE_WAYPOINT:
            # Within the radius for half a second, not just passing through it on an overshoot.
            ee = c.ee_position()
            radius = it.param2 if math.isfinite(it.param2) and it.param2 > 0 else p["EE_ACC_RAD"]
            now = c.core.bus.state.time_us
            if ee is None or math.dist(ee, self._target) > radius:
                self._within_since = None
                return False
            if self._within_since is None:
                self._within_since = now
            return now - self._within_since >= 500_000
        here = c.pos()
        return (math.hypot(here[0] - self._target[0], here[1] - self._target[1]) <= self._radius(it)
                and abs(here[2] - self._target[2]) <= p["NAV_MC_ALT_RAD"])
