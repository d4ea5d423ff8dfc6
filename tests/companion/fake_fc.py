"""A PX4-like flight controller for the companion's sans-IO tests: HEARTBEAT, the requested
telemetry, COMMAND_ACKs, PX4 custom modes, TIMESYNC; in OFFBOARD it follows position setpoints
at once (a perfect position loop). It parses what it gets with pymavlink's stock common dialect."""

from __future__ import annotations

import math

from mavlink_dialect import Codec, mavlink as M
from pymavlink.dialects.v20 import common

OFFBOARD, MISSION, LOITER = (6, 0), (4, 4), (4, 3)


class FakeFc:
    def __init__(self, sysid: int = 1, pos=(0.0, 0.0, -2.0), refuse_offboard: int = 0):
        self.tx = Codec(sysid, 1)
        self.rx = common.MAVLink(None)
        self.rx.robust_parsing = True
        self.received: list = []
        self.unknown = 0
        self.pos = list(pos)
        self.yaw = 0.0
        self.mode = LOITER
        self.armed = True
        self.refuse_offboard = refuse_offboard
        self.intervals: dict[int, int] = {}
        self._due: dict[int, int] = {}
        self.mission_seq = 0
        self.setpoints: list = []
        self.commands: list = []
        self.boot_us = 1_000_000

    def custom_mode(self) -> int:
        return (self.mode[0] << 16) | (self.mode[1] << 24)

    def handle(self, data: bytes, now_us: int) -> bytes:
        out = []
        for m in self.rx.parse_buffer(data) or []:
            if isinstance(m, common.MAVLink_unknown) or m.get_type() == "BAD_DATA":
                self.unknown += 1
                continue
            self.received.append(m)
            mid = m.get_msgId()
            if mid == common.MAVLINK_MSG_ID_COMMAND_LONG:
                self.commands.append(m)
                result = M.MAV_RESULT_ACCEPTED
                if m.command == M.MAV_CMD_DO_SET_MODE:
                    want = (int(m.param2), int(m.param3))
                    if want == OFFBOARD and self.refuse_offboard > 0:
                        self.refuse_offboard -= 1
                        result = M.MAV_RESULT_TEMPORARILY_REJECTED
                    else:
                        self.mode = want
                elif m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.intervals[int(m.param1)] = int(m.param2)
                elif m.command == M.MAV_CMD_DO_SET_MISSION_CURRENT:
                    self.mission_seq = int(m.param1)
                out.append(M.MAVLink_command_ack_message(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
            elif mid == common.MAVLINK_MSG_ID_TIMESYNC and m.tc1 == 0:
                out.append(M.MAVLink_timesync_message(tc1=(now_us - self.boot_us) * 1000, ts1=m.ts1))
            elif mid == common.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
                self.setpoints.append(m)
                if self.mode == OFFBOARD:
                    self.pos, self.yaw = [m.x, m.y, m.z], m.yaw
        return b"".join(self.tx.pack(x) for x in out)

    def poll(self, now_us: int) -> bytes:
        ms = (now_us - self.boot_us) // 1000
        out = []
        streams = {0: 1_000_000, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20_000, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20_000,
                   M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1_000_000, M.MAVLINK_MSG_ID_HOME_POSITION: 1_000_000,
                   M.MAVLINK_MSG_ID_MISSION_CURRENT: 100_000}
        streams.update(self.intervals)
        cy, sy = math.cos(self.yaw / 2), math.sin(self.yaw / 2)
        for mid, iv in streams.items():
            if now_us < self._due.get(mid, 0):
                continue
            self._due[mid] = now_us + iv
            if mid == 0:
                base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                out.append(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                                       self.custom_mode(), M.MAV_STATE_ACTIVE, 3))
            elif mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
                out.append(M.MAVLink_attitude_quaternion_message(ms, cy, 0.0, 0.0, sy, 0.0, 0.0, 0.0, [0.0] * 4))
            elif mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                out.append(M.MAVLink_local_position_ned_message(ms, *self.pos, 0.0, 0.0, 0.0))
            elif mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
                out.append(M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_IN_AIR))
            elif mid == M.MAVLINK_MSG_ID_HOME_POSITION:
                out.append(M.MAVLink_home_position_message(0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0, 0, 0], 0.0, 0.0, 0.0))
            elif mid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
                out.append(M.MAVLink_mission_current_message(self.mission_seq, 3, 3, int(self.mode == MISSION)))
        return b"".join(self.tx.pack(x) for x in out)
