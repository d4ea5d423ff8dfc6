"""The companion's view of the flight controller, and what it asks of it. Sans-IO, on the caller's clock.

    fc = FlightController(own=(sysid, 191))
    fc.handle(msg, now_us)          every message from the flight controller (component 1 of our system)
    out = fc.poll(now_us)           requests, retries and commands to send to it
    fc.state / fc.state_age_us(now) the vehicle state, in the companion's clock
    fc.command(cmd, params, now)    a COMMAND_LONG with MAVSDK's retries; returns the transaction

State comes from the flight controller's standard telemetry, requested with SET_MESSAGE_INTERVAL
as soon as its HEARTBEAT is seen (and again after it was lost: a reboot forgets the requests):
ATTITUDE_QUATERNION (attitude, body rates) and LOCAL_POSITION_NED (position, velocity) at
STATE_HZ, MISSION_CURRENT at 10 Hz (the mission executive follows the current item),
HOME_POSITION and EXTENDED_SYS_STATE at 1 Hz. Their `time_boot_ms` is turned into the companion's
clock with the TIMESYNC estimate (`companion.timesync`), so `state_age_us` is the real age of
the state, link latency included; before the estimate exists, the arrival time is used.

Loss: no HEARTBEAT for LINK_TIMEOUT_US (3 s, MAVSDK's and QGroundControl's) -> `alive` is False
and the stream requests are sent again once it is back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavlink_dialect import mavlink

from autopilot.kinematics import quat_to_euler_zyx
from autopilot.topics import VehicleState
from companion.timesync import TIMESYNC_PERIOD_US, TimeSync
from gcs.protocol import CommandTransaction

M = mavlink
FC_COMPID = M.MAV_COMP_ID_AUTOPILOT1
LINK_TIMEOUT_US = 3_000_000
STATE_HZ = 50.0
STREAMS_HZ = {
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: STATE_HZ,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: STATE_HZ,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 10.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
}
PX4_MAIN_AUTO, PX4_AUTO_MISSION, PX4_AUTO_LOITER, PX4_MAIN_OFFBOARD = 4, 4, 3, 6


class FcCommand(CommandTransaction):
    """The ground station's command transaction, addressed from the companion's own ids."""

    def __init__(self, own: tuple[int, int], *args, **kw):
        super().__init__(*args, **kw)
        self.own = own

    def _for_us(self, msg) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.own[0]) and \
            getattr(msg, "target_component", 0) in (0, self.own[1])


@dataclass
class Heartbeat:
    time_us: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def main_mode(self) -> int:
        return (self.custom_mode >> 16) & 0xFF

    @property
    def sub_mode(self) -> int:
        return (self.custom_mode >> 24) & 0xFF

    @property
    def offboard(self) -> bool:
        return self.main_mode == PX4_MAIN_OFFBOARD

    @property
    def mission(self) -> bool:
        return self.main_mode == PX4_MAIN_AUTO and self.sub_mode == PX4_AUTO_MISSION


class FlightController:
    def __init__(self, own: tuple[int, int], system_id: int):
        self.own = own
        self.system_id = system_id
        self.timesync = TimeSync()
        self.heartbeat: Heartbeat | None = None
        self.alive = False
        self.state: VehicleState | None = None
        self.state_local_us: int | None = None  # when the state was valid, companion clock
        self.home_ned_m: tuple[float, float, float] | None = None
        self.mission_seq: int | None = None
        self.mission_total = 0
        self.landed_state = M.MAV_LANDED_STATE_UNDEFINED
        self.ages_us: list[int] = []  # state ages at arrival (latency statistics)
        self._att = None
        self._pos = None
        self._transactions: list[FcCommand] = []
        self._pending_start: list[FcCommand] = []
        self._streams_requested = False
        self._next_timesync_us = 0
        self.events: list[str] = []

    # -- incoming ----------------------------------------------------------------------------
    def is_fc(self, msg) -> bool:
        return msg.get_srcSystem() == self.system_id and msg.get_srcComponent() == FC_COMPID

    def handle(self, msg, now_us: int) -> list:
        """Messages from the flight controller's link; returns replies (TIMESYNC answers)."""
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_TIMESYNC:
            reply = self.timesync.handle(msg, now_us)
            return [reply] if reply is not None else []
        if not self.is_fc(msg):
            return []
        for t in self._transactions:
            t.handle(msg, now_us * 1e-6)
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            if not self.alive:
                self.events.append("Flight controller connected" if self.heartbeat is None
                                   else "Flight controller link regained")
                self._streams_requested = False
            self.alive = True
            self.heartbeat = Heartbeat(now_us, msg.base_mode, msg.custom_mode, msg.system_status)
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            self._att = msg
            self._assemble(msg.time_boot_ms, now_us)
        elif mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self._pos = msg
            self._assemble(msg.time_boot_ms, now_us)
        elif mid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            self.mission_seq, self.mission_total = msg.seq, msg.total
        elif mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            self.home_ned_m = (msg.x, msg.y, msg.z)
        elif mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self.landed_state = msg.landed_state
        return []

    def _assemble(self, time_boot_ms: int, now_us: int) -> None:
        a, p = self._att, self._pos
        if a is None or p is None:
            return
        q = (a.q1, a.q2, a.q3, a.q4)
        vals = (*q, a.rollspeed, a.pitchspeed, a.yawspeed, p.x, p.y, p.z, p.vx, p.vy, p.vz)
        if not all(math.isfinite(v) for v in vals):
            return
        yaw, pitch, roll = quat_to_euler_zyx(q)
        # Valid at the older of the two samples; in the companion's clock.
        t_fc_us = min(a.time_boot_ms, p.time_boot_ms) * 1000
        t_local = int(self.timesync.remote_to_local_us(t_fc_us)) if self.timesync.valid else now_us
        t_local = min(t_local, now_us)
        self.state = VehicleState(t_local, (p.x, p.y, p.z), (p.vx, p.vy, p.vz), (0.0, 0.0, 0.0), q, yaw, pitch, roll,
                                  (a.rollspeed, a.pitchspeed, a.yawspeed))
        self.state_local_us = t_local
        if time_boot_ms == a.time_boot_ms == p.time_boot_ms and len(self.ages_us) < 100_000:
            self.ages_us.append(now_us - t_local)

    def state_age_us(self, now_us: int) -> int | None:
        return None if self.state_local_us is None else now_us - self.state_local_us

    def to_fc_time_boot_ms(self, now_us: int) -> int:
        if not self.timesync.valid:
            return 0
        return max(0, int(self.timesync.local_to_remote_us(now_us) // 1000)) & 0xFFFFFFFF

    # -- outgoing ----------------------------------------------------------------------------
    def command(self, command: int, params, now_us: int, name: str = "") -> FcCommand:
        t = FcCommand(self.own, self.system_id, FC_COMPID, command, params, name=name)
        self._pending_start.append(t)
        self._transactions.append(t)
        return t

    def set_mode(self, main: int, sub: int, now_us: int) -> FcCommand:
        return self.command(M.MAV_CMD_DO_SET_MODE, (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, 0, 0, 0, 0), now_us,
                            name=f"set mode {main}/{sub}")

    def poll(self, now_us: int) -> list:
        out: list = []
        hb = self.heartbeat
        if self.alive and hb is not None and now_us - hb.time_us > LINK_TIMEOUT_US:
            self.alive = False
            self.events.append("Flight controller link lost")
        if self.alive and not self._streams_requested:
            self._streams_requested = True
            for mid, hz in STREAMS_HZ.items():
                self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, int(1e6 / hz), 0, 0, 0, 0, 0), now_us,
                             name=f"stream {mid}")
        if self.alive and now_us >= self._next_timesync_us:
            self._next_timesync_us = now_us + TIMESYNC_PERIOD_US
            out.append(self.timesync.request(now_us))
        now_s = now_us * 1e-6
        starting, self._pending_start = self._pending_start, []
        for t in starting:
            out.extend(t.start(now_s))
        for t in self._transactions:
            out.extend(t.poll(now_s))
        for t in self._transactions:
            if t.done and t.error and t.what.startswith("stream"):
                self.events.append(t.error)
                if t.result is None:  # no answer at all (still booting): ask again; a refusal stays
                    self._streams_requested = False
        self._transactions = [t for t in self._transactions if not t.done]
        return out
