"""Mission items as the MAVLink mission protocol stores them (PX4's mission_item / dataman entries):
one `MissionItem` holds exactly the MISSION_ITEM_INT fields, plus the protocol's mission types,
MAV_MISSION_RESULT codes and frames, and the mission's opaque id (a CRC32 over the items, as PX4's).
The protocol server (mission_service), the navigator and amv-gcs share these definitions."""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import Iterable

from mavlink_dialect import mavlink

MAV_MISSION_TYPE_MISSION = 0
MAV_MISSION_TYPE_FENCE = 1
MAV_MISSION_TYPE_RALLY = 2
MAV_MISSION_TYPE_ALL = 255
MISSION_TYPES = (MAV_MISSION_TYPE_MISSION, MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_RALLY)

ACCEPTED = mavlink.MAV_MISSION_ACCEPTED  # 0
ERROR = mavlink.MAV_MISSION_ERROR  # 1
UNSUPPORTED_FRAME = mavlink.MAV_MISSION_UNSUPPORTED_FRAME  # 2
UNSUPPORTED = mavlink.MAV_MISSION_UNSUPPORTED  # 3
NO_SPACE = mavlink.MAV_MISSION_NO_SPACE  # 4
INVALID = mavlink.MAV_MISSION_INVALID  # 5
INVALID_PARAM1 = mavlink.MAV_MISSION_INVALID_PARAM1  # 6 (.. PARAM4 = 9)
INVALID_PARAM5_X = mavlink.MAV_MISSION_INVALID_PARAM5_X  # 10
INVALID_PARAM6_Y = mavlink.MAV_MISSION_INVALID_PARAM6_Y  # 11
INVALID_PARAM7 = mavlink.MAV_MISSION_INVALID_PARAM7  # 12
INVALID_SEQUENCE = mavlink.MAV_MISSION_INVALID_SEQUENCE  # 13
DENIED = mavlink.MAV_MISSION_DENIED  # 14
OPERATION_CANCELLED = mavlink.MAV_MISSION_OPERATION_CANCELLED  # 15

MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_FRAME_GLOBAL_TERRAIN_ALT = 10
MAV_FRAME_GLOBAL_TERRAIN_ALT_INT = 11
GLOBAL_FRAMES = frozenset((MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_INT,
                           MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_FRAME_GLOBAL_TERRAIN_ALT,
                           MAV_FRAME_GLOBAL_TERRAIN_ALT_INT))
LOCAL_FRAMES = frozenset((MAV_FRAME_LOCAL_NED,))
SUPPORTED_FRAMES = GLOBAL_FRAMES | LOCAL_FRAMES | {MAV_FRAME_MISSION}

INT32_MIN, INT32_MAX = -(2 ** 31), 2 ** 31 - 1


@dataclass(frozen=True)
class MissionItem:
    """One stored item: exactly the MISSION_ITEM_INT fields (x, y: int; global degrees*1e7, local metres*1e4)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0

    def to_message(self, target_system: int, target_component: int, current: int | None = None):
        """A MISSION_ITEM_INT with these fields (`current` overrides the stored flag)."""
        return build_message(mavlink.MAVLink_mission_item_int_message, target_system=target_system,
                             target_component=target_component, seq=self.seq, frame=self.frame, command=self.command,
                             current=self.current if current is None else current, autocontinue=self.autocontinue,
                             param1=self.param1, param2=self.param2, param3=self.param3, param4=self.param4,
                             x=self.x, y=self.y, z=self.z, mission_type=self.mission_type)

    @classmethod
    def from_message(cls, msg) -> "MissionItem":
        """The fields of a received MISSION_ITEM_INT, verbatim."""
        return cls(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                   msg.param3, msg.param4, msg.x, msg.y, msg.z, getattr(msg, "mission_type", 0))

    def key(self) -> tuple:
        """For comparisons: NaN compares equal to NaN."""
        def f(v: float):
            return "nan" if v != v else float(v)
        return (self.seq, self.frame, self.command, self.current, self.autocontinue, f(self.param1),
                f(self.param2), f(self.param3), f(self.param4), self.x, self.y, f(self.z), self.mission_type)


def build_message(cls, **fields):
    """A pymavlink message from keyword fields, dropping those this pymavlink's XML lacks (opaque_id, ids...)."""
    names = set(cls.fieldnames)
    return cls(**{k: v for k, v in fields.items() if k in names})


def mission_crc32(items: Iterable[MissionItem]) -> int:
    """An opaque id of a list (CRC32 over frame, command, autocontinue, params, x, y, z); 0 for an empty list."""
    crc = 0
    for it in items:
        crc = zlib.crc32(struct.pack("<BHB4fiif", it.frame & 0xFF, it.command & 0xFFFF, it.autocontinue & 0xFF,
                                     it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z), crc)
    return crc


def item_key(it: MissionItem) -> bytes:
    return struct.pack("<HBHBB4fiifB", it.seq & 0xFFFF, it.frame & 0xFF, it.command & 0xFFFF, it.current & 0xFF,
                       it.autocontinue & 0xFF, it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                       it.mission_type & 0xFF)


def scale_xy(frame: int) -> float:
    if frame in GLOBAL_FRAMES:
        return 1e7
    if frame in LOCAL_FRAMES:
        return 1e4
    return 1.0
