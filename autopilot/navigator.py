"""Navigator: the mission's items (MISSION_ITEM_INT) as the vehicle reads them: which it
supports, where each one is, the upload checks, and the mission's progress (current item, state,
items reached). AUTO_MISSION flies them (autopilot.modes.mission).

Supported items: NAV_TAKEOFF, NAV_WAYPOINT (hold p1 s, acceptance p2 m, yaw p4 deg), NAV_LOITER_TIME,
NAV_LOITER_UNLIM, NAV_DELAY, NAV_LAND, NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED, DO_SET_ACTUATOR (the
arm's joints) and the dialect's MAV_CMD_NAV_END_EFFECTOR_WAYPOINT (the end-effector to a point:
hold p1 s, acceptance p2 m, EE pitch p3 and yaw p4 in degrees, NaN = keep), which the CLIK resolves.
Camera and gimbal items MAVSDK may add are accepted and skipped. Frames: global (0, 5: AMSL;
3, 6, 10, 11: above home), local NED (1: x, y in metres * 1e4 as MISSION_ITEM_INT carries them,
z metres down) and mission (2, no position). A global item at latitude and longitude 0 means
"here". Fence uploads (MISSION_TYPE_FENCE) are checked as PX4's geofence reads them
(autopilot.geofence); rally points are stored, not flown.
"""

from __future__ import annotations

import math
from typing import Callable

from mavlink_dialect import mavlink

from autopilot.geofence import fence_areas
from autopilot.topics import EeTarget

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

    def items(self) -> list:
        return self._items()

    def current(self) -> int:
        return self._get_current()

    def set_current(self, seq: int) -> None:
        self._set_current(seq)

    def reset(self) -> None:
        """Not started, as after boot (the mission itself is the mission server's and stays)."""
        self.reached = []
        self.state = STATE_NOT_STARTED

    def has_mission(self) -> bool:
        return bool(self._items())

    def start(self, now_us: int) -> None:
        """Start (or restart after completion) from the current item."""
        if self._get_current() >= len(self._items()) or self.state == STATE_COMPLETE:
            self._set_current(0)
        self.state = STATE_ACTIVE

    def mission_state(self) -> int:
        if not self._items():
            return STATE_NO_MISSION
        return self.state

    # -- validation (the mission server's validator) -----------------------------------------
    def validate(self, commander, mission_type: int, items: list) -> tuple[int, str]:
        if mission_type == M.MAV_MISSION_TYPE_FENCE:
            _, problem = fence_areas(items)
            return (M.MAV_MISSION_INVALID, f"Geofence rejected: {problem}") if problem else (M.MAV_MISSION_ACCEPTED, "")
        if mission_type != M.MAV_MISSION_TYPE_MISSION:
            return M.MAV_MISSION_ACCEPTED, ""  # rally points are stored, not flown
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
            if it.command in POSITIONAL and not (it.command == M.MAV_CMD_NAV_LAND and is_here(it)):
                pos = item_position(commander, it, allow_here=it.command != EE_WAYPOINT)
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

def is_here(it) -> bool:
    return it.frame not in LOCAL and it.x == 0 and it.y == 0


def item_position(commander, it, allow_here: bool = True) -> tuple[float, float, float] | None:
    """Local NED of a positional item (None: it needs a global origin there is not yet)."""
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
