"""End-effector waypoints in the vehicle's mission, with a stock PX4 as the flight controller. Sans-IO.

PX4 refuses a mission item it does not know (MAV_MISSION_UNSUPPORTED for the dialect's
MAV_CMD_NAV_END_EFFECTOR_WAYPOINT 45080), and MAVSDK and QGroundControl always send the mission to
the autopilot (component 1). So the companion's router keeps one mission for the ground station
and a flyable one for PX4, on the mission protocol as it passes (decision):

- upload (ground -> flight controller): each MISSION_ITEM_INT (or MISSION_ITEM) with the EE
  waypoint command is kept here and replaced, with the same seq, current and autocontinue, by
  MAV_CMD_NAV_DELAY (MAV_FRAME_MISSION, param1 = PLACEHOLDER_DELAY_S) that PX4 accepts; an EE
  waypoint the companion cannot fly is answered here with the MISSION_ACK error and a STATUSTEXT
  (the flight controller's half-done upload then times out and keeps its old mission, as PX4 does);
- the flight controller's final MISSION_ACK ACCEPTED makes the kept items the mission's (any
  other answer drops them); MISSION_CLEAR_ALL accepted clears them;
- download (flight controller -> ground): a placeholder at a kept seq goes back out as the EE
  waypoint the ground station uploaded, so it reads back its own mission.

Flying it is `Companion`'s mission executive: when PX4 reaches a placeholder in AUTO.MISSION, the
companion takes over in OFFBOARD, flies the end-effector to the point and holds it, reports
MISSION_ITEM_REACHED, sets the next item current and hands back AUTO.MISSION. If the companion is
gone, PX4 waits PLACEHOLDER_DELAY_S at the placeholder and flies on: the rest of the mission (a
landing) still happens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavlink_dialect import mavlink

from autopilot.mavlink.mission_service import MissionItem

M = mavlink
EE_WAYPOINT = M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT
PLACEHOLDER_DELAY_S = 10.0
_INT, _FLOAT = M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM


@dataclass(frozen=True)
class EeItem:
    seq: int
    pos_ned_m: tuple[float, float, float]
    pitch_deg: float  # NaN = keep
    yaw_deg: float  # NaN = keep
    hold_s: float
    radius_m: float  # 0 = EE_ACC_RAD
    item: MissionItem  # as the ground station sent it (MISSION_ITEM_INT fields)


def ee_item(msg) -> EeItem | str:
    """The EE waypoint of a MISSION_ITEM(_INT), or why it cannot be one (frame, non-finite values)."""
    is_int = msg.get_msgId() == _INT
    if msg.frame != M.MAV_FRAME_LOCAL_NED:
        return "the end-effector waypoint needs MAV_FRAME_LOCAL_NED (x, y metres * 1e4 in MISSION_ITEM_INT)"
    x, y = (msg.x * 1e-4, msg.y * 1e-4) if is_int else (msg.x, msg.y)
    pos = (float(x), float(y), float(msg.z))
    if not all(math.isfinite(v) for v in pos):
        return "position not finite"
    if not (math.isfinite(msg.param1) and msg.param1 >= 0):
        return "hold time (param1) must be >= 0"
    if not (math.isfinite(msg.param2) and msg.param2 >= 0):
        return "acceptance radius (param2) must be >= 0"
    item = MissionItem(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                       msg.param3, msg.param4, int(round(x * 1e4)), int(round(y * 1e4)), msg.z,
                       getattr(msg, "mission_type", 0))
    return EeItem(msg.seq, pos, msg.param3, msg.param4, msg.param1, msg.param2, item)


def placeholder(msg):
    """The NAV_DELAY PX4 flies in place of an EE waypoint (same message type, seq, flags)."""
    common = dict(target_system=msg.target_system, target_component=msg.target_component, seq=msg.seq,
                  frame=M.MAV_FRAME_MISSION, command=M.MAV_CMD_NAV_DELAY, current=msg.current,
                  autocontinue=msg.autocontinue, param1=PLACEHOLDER_DELAY_S, param2=-1.0, param3=-1.0, param4=-1.0,
                  z=0.0, mission_type=getattr(msg, "mission_type", 0))
    if msg.get_msgId() == _INT:
        return M.MAVLink_mission_item_int_message(x=0, y=0, **common)
    return M.MAVLink_mission_item_message(x=0.0, y=0.0, **common)


def is_placeholder(msg) -> bool:
    return (msg.command == M.MAV_CMD_NAV_DELAY and msg.frame == M.MAV_FRAME_MISSION
            and msg.param1 == PLACEHOLDER_DELAY_S)


class MissionProxy:
    def __init__(self, validate=None):
        self.validate = validate  # EeItem -> (MAV_MISSION_RESULT, reason) | None
        self.items: dict[int, EeItem] = {}  # the flight controller's mission: seq -> EE waypoint
        self._upload: tuple[int, int] | None = None  # the ground station uploading
        self._pending: dict[int, EeItem] = {}
        self._clearing = False
        self.replaced = 0
        self.restored = 0

    def from_ground(self, msg):
        """(message to forward to the flight controller or None, replies to the ground station)."""
        mid = msg.get_msgId()
        if getattr(msg, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
            return msg, []
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mid == M.MAVLINK_MSG_ID_MISSION_COUNT:
            self._upload, self._pending = src, {}
            return msg, []
        if mid == M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL:
            self._clearing = True
            return msg, []
        if mid in (_INT, _FLOAT) and self._upload == src:
            self._pending.pop(msg.seq, None)
            if msg.command != EE_WAYPOINT:
                return msg, []
            it = ee_item(msg)
            problem = (M.MAV_MISSION_UNSUPPORTED_FRAME, it) if isinstance(it, str) else (
                self.validate(it) if self.validate is not None else None)
            if problem is not None:
                self._upload, self._pending = None, {}
                result, reason = problem
                ack = M.MAVLink_mission_ack_message(target_system=src[0], target_component=src[1], type=result,
                                                    mission_type=M.MAV_MISSION_TYPE_MISSION)
                text = M.MAVLink_statustext_message(severity=M.MAV_SEVERITY_WARNING,
                                                    text=f"Mission item {msg.seq}: {reason}"[:50].encode())
                return None, [ack, text]
            self._pending[msg.seq] = it
            self.replaced += 1
            return placeholder(msg), []
        return msg, []

    def from_fc(self, msg):
        """The message to forward to the ground station."""
        mid = msg.get_msgId()
        if getattr(msg, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
            return msg
        if mid == M.MAVLINK_MSG_ID_MISSION_ACK:
            to = (msg.target_system, msg.target_component)
            if self._clearing and msg.type == M.MAV_MISSION_ACCEPTED and self._upload != to:
                self.items, self._clearing = {}, False
            if self._upload == to:
                if msg.type == M.MAV_MISSION_ACCEPTED:
                    self.items = dict(self._pending)
                self._upload, self._pending = None, {}
            return msg
        if mid in (_INT, _FLOAT):
            it = self.items.get(msg.seq)
            if it is not None and is_placeholder(msg):
                self.restored += 1
                if mid == _INT:
                    return it.item.to_message(msg.target_system, msg.target_component, current=msg.current)
                return M.MAVLink_mission_item_message(
                    msg.target_system, msg.target_component, msg.seq, it.item.frame, EE_WAYPOINT, msg.current,
                    msg.autocontinue, it.item.param1, it.item.param2, it.item.param3, it.item.param4,
                    it.pos_ned_m[0], it.pos_ned_m[1], it.pos_ned_m[2], M.MAV_MISSION_TYPE_MISSION)
        return msg
