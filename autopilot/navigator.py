"""Navigator: runs the mission (MISSION_ITEM_INT items) in AUTO_MISSION, and validates uploads.

Supported items: NAV_TAKEOFF, NAV_WAYPOINT (hold p1 s, acceptance p2 m, yaw p4 deg), NAV_LOITER_TIME,
NAV_LOITER_UNLIM, NAV_DELAY, NAV_LAND, NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED, DO_SET_ACTUATOR (the
arm's joints) and the dialect's MAV_CMD_NAV_END_EFFECTOR_WAYPOINT (the end-effector to a point:
hold p1 s, acceptance p2 m, EE pitch p3 and yaw p4 in degrees, NaN = keep), which the CLIK resolves.
Camera and gimbal items MAVSDK may add are accepted and skipped. Frames: global (0, 5: AMSL;
3, 6, 10, 11: above home), local NED (1: x, y in metres * 1e4 as MISSION_ITEM_INT carries them,
z metres down) and mission (2, no position). A global item at latitude and longitude 0 means
"here". After the last item the vehicle holds (unless it was a landing or a return).
"""

from __future__ import annotations

import math
from typing import Callable

from mavlink_dialect import mavlink

from autopilot.topics import EeTarget, PositionTarget

M = mavlink
EE_WAYPOINT = M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT
GLOBAL_AMSL = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
GLOBAL_REL = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
              M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
LOCAL = (M.MAV_FRAME_LOCAL_NED,)
POSITIONAL = {M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME,
              M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LAND, EE_WAYPOINT}
NO_POSITION = {M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_DELAY, M.MAV_CMD_DO_CHANGE_SPEED,
               M.MAV_CMD_DO_SET_ACTUATOR}
SKIPPED = {M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
           M.MAV_CMD_IMAGE_START_CAPTURE, M.MAV_CMD_IMAGE_STOP_CAPTURE, M.MAV_CMD_VIDEO_START_CAPTURE,
           M.MAV_CMD_VIDEO_STOP_CAPTURE, M.MAV_CMD_DO_SET_CAM_TRIGG_DIST}
SUPPORTED = POSITIONAL | NO_POSITION | SKIPPED

# mission_state of MISSION_CURRENT
STATE_NO_MISSION, STATE_NOT_STARTED, STATE_ACTIVE, STATE_PAUSED, STATE_COMPLETE = 1, 2, 3, 4, 5


class Navigator:
    def __init__(self, items: Callable[[], list], get_current: Callable[[], int], set_current: Callable[[int], None],
                 ee_items: bool = True):
        self._items = items
        self.supported = SUPPORTED if ee_items else SUPPORTED - {EE_WAYPOINT}  # fc role: as PX4
        self._get_current = get_current
        self._set_current = set_current
        self.reached: list[int] = []  # items reached since the last look (MISSION_ITEM_REACHED)
        self.state = STATE_NOT_STARTED
        self._phase = "idle"
        self._hold_until_us: int | None = None
        self._cruise: float | None = None
        self._within_since: int | None = None

    def has_mission(self) -> bool:
        return bool(self._items())

    def mission_state(self) -> int:
        if not self._items():
            return STATE_NO_MISSION
        return self.state

    # -- validation (the mission server's validator) -----------------------------------------
    def validate(self, commander, mission_type: int, items: list) -> tuple[int, str]:
        if mission_type != M.MAV_MISSION_TYPE_MISSION:
            return M.MAV_MISSION_ACCEPTED, ""  # fence and rally points are stored, not flown
        for it in items:
            if it.command not in self.supported:
                return M.MAV_MISSION_UNSUPPORTED, f"item {it.seq}: command {it.command} not supported"
            if it.command in POSITIONAL and it.frame not in GLOBAL_AMSL + GLOBAL_REL + LOCAL:
                return M.MAV_MISSION_UNSUPPORTED_FRAME, f"item {it.seq}: frame {it.frame} not supported"
            if it.command in (M.MAV_CMD_NAV_WAYPOINT, EE_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_DELAY):
                if it.param1 < 0:
                    return M.MAV_MISSION_INVALID_PARAM1, f"item {it.seq}: negative hold time"
            if it.command in (M.MAV_CMD_NAV_WAYPOINT, EE_WAYPOINT) and it.param2 < 0:
                return M.MAV_MISSION_INVALID_PARAM2, f"item {it.seq}: negative acceptance radius"
            if it.command in POSITIONAL and not (it.command == M.MAV_CMD_NAV_LAND and _is_here(it)):
                pos = self.item_position(commander, it, allow_here=it.command != EE_WAYPOINT)
                if pos is None:
                    return M.MAV_MISSION_INVALID_PARAM5_X, f"item {it.seq}: position needs a global origin"
                if it.command == EE_WAYPOINT:
                    pitch = math.radians(it.param3) if math.isfinite(it.param3) else 0.0
                    yaw = math.radians(it.param4) if math.isfinite(it.param4) else 0.0
                    problem = commander.ee_target_problem(EeTarget(pos, yaw, pitch))
                    if problem:
                        bad = M.MAV_MISSION_INVALID_PARAM3 if "pitch" in problem else (
                            M.MAV_MISSION_INVALID_PARAM7 if "altitude" in problem or "higher" in problem
                            else M.MAV_MISSION_INVALID_PARAM5_X)
                        return bad, f"item {it.seq}: end-effector target {problem}"
                elif it.command != M.MAV_CMD_NAV_TAKEOFF:
                    problem = commander.geofence_violation(pos)
                    if problem:
                        return M.MAV_MISSION_INVALID_PARAM5_X, f"item {it.seq}: {problem}"
        return M.MAV_MISSION_ACCEPTED, ""

    # -- positions ---------------------------------------------------------------------------
    def item_position(self, commander, it, allow_here: bool = True) -> tuple[float, float, float] | None:
        here = commander.core.bus.state.pos_ned_m if commander.core.bus.state is not None else (0.0, 0.0, 0.0)
        home = commander.home or here
        if it.frame in LOCAL:
            return (it.x * 1e-4, it.y * 1e-4, it.z)
        origin = commander.origin
        if allow_here and it.x == 0 and it.y == 0:
            n, e = here[0], here[1]
        else:
            if origin is None:
                return None
            n, e, _ = origin.to_local(it.x * 1e-7, it.y * 1e-7, 0.0)
        if it.frame in GLOBAL_AMSL:
            if origin is None:
                return None
            d = -(it.z - origin.alt_m)
        else:
            d = home[2] - it.z
        return (n, e, d)

    # -- execution ---------------------------------------------------------------------------
    def start(self, now_us: int) -> None:
        items = self._items()
        cur = self._get_current()
        if cur >= len(items) or self.state == STATE_COMPLETE:
            cur = 0
            self._set_current(0)
        self.state = STATE_ACTIVE
        self._phase = "begin"

    def _advance(self, now_us: int, commander) -> None:
        items = self._items()
        cur = self._get_current()
        self.reached.append(cur)
        if cur + 1 >= len(items):
            self.state = STATE_COMPLETE
            self._phase = "done"
            last = items[cur].command if items else None
            if last not in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH):
                commander.hold(now_us)
                commander.events.say(M.MAV_SEVERITY_INFO, "Mission finished, holding")
            return
        self._set_current(cur + 1)
        self._phase = "begin"

    def update(self, now_us: int, commander) -> None:
        items = self._items()
        if self.state != STATE_ACTIVE or not items:
            return
        cur = self._get_current()
        if cur >= len(items):
            self.state = STATE_COMPLETE
            return
        it = items[cur]
        cmd = it.command
        core = commander.core
        p = commander.params
        cruise = self._cruise or p["MPC_XY_CRUISE"]
        st = core.bus.state
        if self._phase == "begin":
            self._hold_until_us = None
            if commander.landed and cmd not in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND):
                # Landed at a flying item: take off first (to MIS_TAKEOFF_ALT), then fly it.
                commander.takeoff(now_us)
                commander.nav = "MISSION"
                self._phase = "pretakeoff"
                return
            self._begin(now_us, commander, it, cruise)
            return
        if self._phase == "pretakeoff":
            if abs(st.pos_ned_m[2] - commander._takeoff_d) < 0.1:
                commander.landed_state = M.MAV_LANDED_STATE_IN_AIR
                self._begin(now_us, commander, it, cruise)
            return
        if self._phase == "going":
            if self._arrived(commander, it):
                hold_s = it.param1 if cmd in (M.MAV_CMD_NAV_WAYPOINT, EE_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME) else 0.0
                self._hold_until_us = now_us + int(max(0.0, hold_s) * 1e6)
                self._phase = "holding"
                if cmd == M.MAV_CMD_NAV_TAKEOFF:
                    commander.landed_state = M.MAV_LANDED_STATE_IN_AIR
            return
        if self._phase == "holding":
            if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
                return
            if now_us >= self._hold_until_us:
                self._advance(now_us, commander)
            return
        if self._phase == "going_to_land":
            here = st.pos_ned_m
            if math.hypot(here[0] - self._target[0], here[1] - self._target[1]) <= p["NAV_ACC_RAD"]:
                commander.land(now_us, at_ne=(self._target[0], self._target[1]))
                commander.nav = "MISSION"
                self._phase = "landing"
            return
        if self._phase == "landing":
            if not commander.landed:
                commander._detect_landing(now_us, st)
            if commander.landed:
                self._advance(now_us, commander)
            return
        if self._phase == "rtl":
            if not commander.landed:
                commander._rtl_step(now_us, st)
            if commander.landed:
                self._advance(now_us, commander)
            return

    def _begin(self, now_us: int, commander, it, cruise: float) -> None:
        cmd = it.command
        core = commander.core
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if it.param2 > 0:
                self._cruise = it.param2
            self._advance(now_us, commander)
            return
        if cmd == M.MAV_CMD_DO_SET_ACTUATOR:
            commander.set_joints(now_us, it.param1, it.param2)
            self._advance(now_us, commander)
            return
        if cmd in SKIPPED:
            self._advance(now_us, commander)
            return
        if cmd == M.MAV_CMD_NAV_DELAY:
            commander._hold_here()
            self._hold_until_us = now_us + int(max(0.0, it.param1) * 1e6)
            self._phase = "holding"
            return
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            commander.rtl(now_us)
            commander.nav = "MISSION"
            self._phase = "rtl"
            return
        if cmd == M.MAV_CMD_NAV_LAND:
            if not _is_here(it):
                pos = self.item_position(commander, it)
                here = core.bus.state.pos_ned_m
                core.set_attitude_override(None)
                core.set_position_target(PositionTarget((pos[0], pos[1], here[2]), commander._yaw(), cruise))
                self._target = pos
                self._phase = "going_to_land"
                return
            commander.land(now_us)
            commander.nav = "MISSION"
            self._phase = "landing"
            return
        pos = self.item_position(commander, it)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            if commander.landed:
                home = commander.home or core.bus.state.pos_ned_m
                alt = home[2] - pos[2]
                commander.takeoff(now_us, (commander.origin.alt_m - home[2] + alt) if commander.origin else math.nan)
                commander._takeoff_d = pos[2]
                core.set_position_target(PositionTarget((home[0], home[1], pos[2]), commander._yaw(),
                                                        commander.params["MPC_TKO_SPEED"]))
                commander.nav = "MISSION"
            else:
                here = core.bus.state.pos_ned_m
                core.set_position_target(PositionTarget((here[0], here[1], pos[2]), commander._yaw(),
                                                        commander.params["MPC_TKO_SPEED"]))
            self._target = (None, None, pos[2])
            self._phase = "going"
            return
        if cmd == EE_WAYPOINT:
            ee_now = core.bus.ee_target
            pitch = math.radians(it.param3) if math.isfinite(it.param3) else (ee_now.pitch_rad if ee_now else 0.0)
            yaw = math.radians(it.param4) if math.isfinite(it.param4) else (ee_now.yaw_rad if ee_now else 0.0)
            target = EeTarget(pos, yaw, pitch)
            core.set_attitude_override(None)
            core.set_ee_target(target)
            self._target = pos
            self._phase = "going"
            return
        yaw = math.radians(it.param4) if math.isfinite(it.param4) else commander._yaw()
        core.set_attitude_override(None)
        core.set_position_target(PositionTarget(pos, yaw, cruise))
        self._target = pos
        self._phase = "going"

    def _arrived(self, commander, it) -> bool:
        st = commander.core.bus.state
        p = commander.params
        if it.command == M.MAV_CMD_NAV_TAKEOFF:
            return abs(st.pos_ned_m[2] - self._target[2]) < 0.1
        if it.command == EE_WAYPOINT:
            # Within the radius for half a second, not just passing through it on an overshoot.
            ee = commander.ee_position()
            radius = it.param2 if it.param2 > 0 else p["EE_ACC_RAD"]
            now = st.time_us
            if ee is None or math.dist(ee, self._target) > radius:
                self._within_since = None
                return False
            if self._within_since is None:
                self._within_since = now
            return now - self._within_since >= 500_000
        radius = it.param2 if it.param2 > 0 else p["NAV_ACC_RAD"]
        return math.dist(st.pos_ned_m, self._target) <= radius


def _is_here(it) -> bool:
    return it.frame not in LOCAL and it.x == 0 and it.y == 0
