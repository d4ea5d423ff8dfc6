"""The ground links: the autopilot is PX4 to MAVSDK, QGroundControl and pymavlink tools. Sans-IO.

    ground = GroundLinks(vehicle)
    link = ground.add_link("api", "onboard")      # one per UDP link (PX4: API 14580 -> 14540, GCS 18570 -> 14550)
    ground.receive(link, datagram, now_us)        # every message handled; replies queued
    out = ground.poll(now_us)                     # {link: bytes}: replies, streams, broadcasts

Routing: HEARTBEAT from a ground station feeds the data-link-loss failsafe; PING and TIMESYNC are
answered; COMMAND_LONG / COMMAND_INT go to the command handler; SET_MODE to the commander;
PARAM_* to the parameter service; MISSION_* to the mission server; LOG_* to the link's log
service (`log_transfer`); FILE_TRANSFER_PROTOCOL to the link's FTP server (`ftp`);
SET_POSITION_TARGET_*, SET_ATTITUDE_TARGET and the dialect's SET_END_EFFECTOR_POSITION_TARGET are
offboard setpoints.

Each link has its own streams (`streams.LinkStreams`, PX4's table for its kind), log and FTP
services, as each PX4 MAVLink instance has; their replies go to the link the request came on.

Commands are acknowledged as PX4 does: COMMAND_ACK from this system/component to the sender,
with the command's id; a retransmission of an action (same command and parameters from the same
sender within a second of the first) is acknowledged again with the first result and not
executed twice; requests for data and stream settings (`streams.StreamService.COMMANDS`) and
MAV_CMD_INJECT_FAILURE are answered every time; unknown commands get MAV_RESULT_UNSUPPORTED;
refusals carry a STATUSTEXT saying why. Every STATUSTEXT sent is also handed to `on_statustext`
once (the ULog's logged messages).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mavlink_dialect import Codec, mavlink

from autopilot.commander import ACCEPTED, FORCE_MAGIC, OffboardSetpoint, Result
from autopilot.kinematics import quat_to_euler_zyx
from autopilot.mavlink.ftp import FtpServer
from autopilot.mavlink.log_transfer import LogFolder, LogTransfer
from autopilot.mavlink.signing import SigningPolicy
from autopilot.mavlink.streams import LinkStreams, StreamService
from autopilot.mavlink.telemetry import Telemetry
from autopilot.topics import EeTarget

M = mavlink
RETRY_WINDOW_US = 1_000_000
MAX_POLL_INTERVAL_US = 10_000  # the ground links are serviced at least every 10 ms
# Commands PX4 accepts when sent to every system (evaluate_target_ok): capability requests only.
BROADCAST_COMMANDS = (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION)
GCS_TYPES = (M.MAV_TYPE_GCS,)
STATUSTEXT = M.MAVLink_statustext_message
LOG_MESSAGES = frozenset((M.MAVLINK_MSG_ID_LOG_REQUEST_LIST, M.MAVLINK_MSG_ID_LOG_REQUEST_DATA,
                          M.MAVLINK_MSG_ID_LOG_ERASE, M.MAVLINK_MSG_ID_LOG_REQUEST_END))
# SET_POSITION_TARGET type_mask bits
POS_IGNORE = 0b111
VEL_IGNORE = 0b111 << 3
ACC_IGNORE = 0b111 << 6
FORCE_SET = 512
YAW_IGNORE = 1024
DIALECT_STREAMS = (M.MAVLINK_MSG_ID_END_EFFECTOR_STATE, M.MAVLINK_MSG_ID_ARM_JOINT_STATE)


@dataclass(eq=False)
class Link:
    name: str
    profile: str
    codec: Codec
    streams: LinkStreams
    logs: LogTransfer
    ftp: FtpServer
    outbox: list = field(default_factory=list)  # message objects to send on this link
    received: int = 0


def statustext(severity: int, text: str):
    """A STATUSTEXT; a text longer than the 50-byte field is split into chunks when sent."""
    msg = M.MAVLink_statustext_message(severity=severity, text=text[:50].encode())
    msg.full_text = text
    return msg


def datagrams(data: bytes, max_len: int = 1400) -> list[bytes]:
    """`data` (whole MAVLink frames, as poll() returns them) cut into datagrams of at most
    `max_len` bytes at frame boundaries, as PX4 fills its UDP buffer up to the MTU: receivers
    such as MAVSDK read at most 2 KiB per datagram and would lose the rest."""
    if len(data) <= max_len:
        return [data] if data else []
    out, start, pos, n = [], 0, 0, len(data)
    while pos < n:
        if data[pos] == 0xFD and pos + 2 < n:
            size = 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
        elif data[pos] == 0xFE and pos + 1 < n:
            size = 8 + data[pos + 1]
        else:  # not a frame start: send the rest as it is
            break
        if pos + size - start > max_len and pos > start:
            out.append(data[start:pos])
            start = pos
        pos += size
    out.append(data[start:])
    return out


def _chunks(msg, text_id: int) -> list:
    """MAVLink 2 long STATUSTEXT: the same id on every chunk, chunk_seq counting up, ended by a
    chunk shorter than 50 bytes (an empty one if the text fills the last chunk exactly)."""
    data = msg.full_text.encode()[: 50 * 255]
    parts = [data[i:i + 50] for i in range(0, len(data), 50)]
    if len(parts[-1]) == 50:
        parts.append(b"")
    return [M.MAVLink_statustext_message(severity=msg.severity, text=p, id=text_id, chunk_seq=k)
            for k, p in enumerate(parts)]


class GroundLinks:
    def __init__(self, vehicle, signing: SigningPolicy | None = None):
        self.v = vehicle
        self.signing = signing if signing is not None else SigningPolicy()  # MAVLink 2 signing, as PX4
        self.telemetry = Telemetry(vehicle)
        if not getattr(vehicle, "ee_services", True):  # flight-controller role: common.xml streams only
            for mid in DIALECT_STREAMS:
                self.telemetry.builders.pop(mid, None)
        self.stream_service = StreamService(self.telemetry)
        self.links: list[Link] = []
        self._recent: dict[tuple, tuple[int, Result]] = {}  # (sender, command, params) -> (time, result)
        self._broadcast: list = []
        self._text_id = 0
        self.on_statustext = None  # (now_us, severity, text) for every STATUSTEXT sent

    def add_link(self, name: str, profile: str) -> Link:
        v = self.v
        sid, cid = v.system_id, v.component_id
        link = Link(name, profile, Codec(sid, cid), LinkStreams(profile, self.telemetry.builders.__contains__),
                    LogTransfer(LogFolder(getattr(v, "log_dir", None)), sid, cid),
                    FtpServer(getattr(v, "ftp_mounts", {}), sid, cid))
        self.links.append(link)
        self.signing.attach(name, link.codec)
        return link

    def poll_interval_us(self) -> int:
        """How often poll() should run: the shortest stream interval of any link, at most 10 ms."""
        return min([MAX_POLL_INTERVAL_US] + [lk.streams.shortest_interval_us() for lk in self.links])

    # -- incoming ----------------------------------------------------------------------------
    def receive(self, link: Link, data: bytes, now_us: int, final: bool = True) -> None:
        for msg in link.codec.parse(data, final=final):  # with a key: only frames signing let through
            link.received += 1
            if msg.get_msgId() == M.MAVLINK_MSG_ID_SETUP_SIGNING:  # the link layer's own message
                v = self.v
                self.signing.setup_signing(msg, link.name, v.commander.armed, v.system_id, v.component_id, now_us)
                continue
            try:
                replies = self._dispatch(link, msg, now_us)
            except Exception as e:  # a malformed but CRC-valid message must not take the vehicle down
                replies = [statustext(M.MAV_SEVERITY_ERROR, f"rejected {msg.get_type()}: {type(e).__name__}")]
            link.outbox.extend(r for r in replies if r is not None)

    def _for_us(self, msg, broadcast_ok: bool = False) -> bool:
        """Addressed to this vehicle; broadcasts (target system 0) only where `broadcast_ok`
        (PX4 takes them for a few requests only, never for actions)."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return (ts == self.v.system_id or (ts == 0 and broadcast_ok)) and tc in (0, self.v.component_id)

    def _dispatch(self, link: Link, msg, now_us: int) -> list:
        mid = msg.get_msgId()
        v = self.v
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.type in GCS_TYPES or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                v.commander.gcs_heartbeat(now_us)
            return []
        if mid == M.MAVLINK_MSG_ID_PING:
            if msg.target_system == 0:
                return [M.MAVLink_ping_message(time_usec=msg.time_usec, seq=msg.seq, target_system=msg.get_srcSystem(),
                                               target_component=msg.get_srcComponent())]
            return []
        if mid == M.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:  # our clock since boot, as PX4 answers (hrt) and as time_boot_ms counts
                return [M.MAVLink_timesync_message(tc1=max(1, now_us - v.boot_us) * 1000, ts1=msg.ts1)]
            return []
        if mid in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            if not self._for_us(msg, broadcast_ok=msg.command in BROADCAST_COMMANDS):
                return []
            return self._command(link, msg, now_us)
        if mid == M.MAVLINK_MSG_ID_SET_MODE:
            if msg.target_system != v.system_id:
                return []
            if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
                r = v.commander.set_mode(now_us, main, sub)
                return [] if r.result == M.MAV_RESULT_ACCEPTED else [statustext(M.MAV_SEVERITY_WARNING, r.reason)]
            return [statustext(M.MAV_SEVERITY_WARNING, "SET_MODE without a PX4 custom mode ignored")]
        if mid == M.MAVLINK_MSG_ID_SET_END_EFFECTOR_POSITION_TARGET and not getattr(v, "ee_services", True):
            return []  # a flight controller only: a message it does not know
        if mid in (M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
                   M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, M.MAVLINK_MSG_ID_SET_END_EFFECTOR_POSITION_TARGET):
            if not self._for_us(msg):
                return []
            return self._offboard(msg, now_us)
        if mid == M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            return link.ftp.handle(msg, now_us)
        if mid in LOG_MESSAGES:
            return link.logs.handle(msg, now_us)
        out = v.params_service.handle(msg, now_us)
        if out:
            if mid == M.MAVLINK_MSG_ID_PARAM_SET:  # a change is announced on every link, as PX4 does
                self._broadcast.extend(m for m in out if m.get_msgId() == M.MAVLINK_MSG_ID_PARAM_VALUE)
                return [m for m in out if m.get_msgId() != M.MAVLINK_MSG_ID_PARAM_VALUE]
            return out
        return v.missions.handle(msg, now_us)

    # -- commands ----------------------------------------------------------------------------
    def _command(self, link: Link, msg, now_us: int) -> list:
        is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_INT
        params = (msg.param1, msg.param2, msg.param3, msg.param4,
                  msg.x if is_int else msg.param5, msg.y if is_int else msg.param6, msg.z if is_int else msg.param7)
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.command,
               tuple(p if p == p else "nan" for p in params), getattr(msg, "frame", None))
        extra: list = []
        seen = self._recent.get(key)
        service = self._service_command(link, msg.command, params, now_us, extra)
        if service is not None:
            result = service  # a data request or setting: answered every time
        elif seen is not None and now_us - seen[0] <= RETRY_WINDOW_US:
            result = seen[1]  # a retransmission: acknowledge again, do not execute twice
        else:
            result = self._execute(msg.command, params, is_int, getattr(msg, "frame", None), now_us, extra)
            self._recent = {k: t for k, t in self._recent.items() if now_us - t[0] <= RETRY_WINDOW_US}
            if result.result in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS):
                # Only what was executed is remembered: a refusal did nothing, so a retry is a new try.
                self._recent[key] = (now_us, result)
        ack = M.MAVLink_command_ack_message(command=msg.command, result=result.result, progress=0, result_param2=0,
                                            target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent())
        out = extra + [ack]
        if result.reason and result.result != M.MAV_RESULT_ACCEPTED:
            self._broadcast.append(statustext(M.MAV_SEVERITY_WARNING if result.result != M.MAV_RESULT_UNSUPPORTED
                                              else M.MAV_SEVERITY_INFO, result.reason))
        return out

    def _service_command(self, link: Link, cmd: int, p: tuple, now_us: int, extra: list) -> Result | None:
        """Commands of the services (streams, message requests, failure injection); None for others."""
        r = self.stream_service.command(link.streams, cmd, p, now_us, extra)
        if r is not None:
            return r
        if cmd == M.MAV_CMD_INJECT_FAILURE:
            r = self.v.failures.inject(p[0], p[1], p[2], now_us)
            if r.result == M.MAV_RESULT_ACCEPTED:
                self._broadcast.append(statustext(M.MAV_SEVERITY_WARNING, r.reason))
                return ACCEPTED
            return r
        return None

    def _execute(self, cmd: int, p: tuple, is_int: bool, frame, now_us: int, extra: list) -> Result:
        v = self.v
        c = v.commander
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = round(p[1]) == FORCE_MAGIC if math.isfinite(p[1]) else False
            if p[0] == 1.0:
                return c.arm(now_us, force)
            if p[0] == 0.0:
                return c.disarm(now_us, force)
            return Result(M.MAV_RESULT_UNSUPPORTED, "arm/disarm: param1 must be 0 or 1")
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = p[6] if not is_int else p[6]
            return c.takeoff(now_us, alt if math.isfinite(alt) else math.nan)
        if cmd == M.MAV_CMD_NAV_LAND:
            return c.land(now_us)
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.rtl(now_us)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(x) for x in p[:3]):
                return Result(M.MAV_RESULT_DENIED, "set mode: non-finite parameters")
            if int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return c.set_mode(now_us, int(p[1]), int(p[2]))
            return Result(M.MAV_RESULT_UNSUPPORTED, "set mode: only PX4 custom modes are supported")
        if cmd == M.MAV_CMD_DO_REPOSITION:
            flags = int(p[1]) if math.isfinite(p[1]) else 0
            if not flags & 1 or flags & ~1:
                return Result(M.MAV_RESULT_UNSUPPORTED, "reposition: only MAV_DO_REPOSITION_FLAGS_CHANGE_MODE")
            pos = self._global_to_local(p[4], p[5], p[6], is_int, frame)
            if isinstance(pos, Result):
                return pos
            return c.reposition(now_us, pos, p[3])
        if cmd == M.MAV_CMD_MISSION_START:
            r = c.start_mission(now_us)
            if r.result == M.MAV_RESULT_ACCEPTED and not c.armed:
                c.arm(now_us)
            return r
        if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = int(p[0]) if math.isfinite(p[0]) else -1
            if not v.missions.set_current(seq):
                return Result(M.MAV_RESULT_DENIED, f"set mission current: {seq} out of range")
            return ACCEPTED
        if cmd == M.MAV_CMD_DO_SET_ACTUATOR:
            if math.isinf(p[6]) or (p[6] == p[6] and int(p[6]) != 0):
                return Result(M.MAV_RESULT_DENIED, "set actuator: only actuator set 0 (the arm: p1, p2)")
            return c.set_joints(now_us, p[0], p[1])
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if not (math.isfinite(p[1]) and 0 < p[1] <= 10):
                return Result(M.MAV_RESULT_DENIED, "change speed: speed must be in (0, 10] m/s")
            v.params.set("MPC_XY_CRUISE", p[1])
            v.core.apply_params()
            return ACCEPTED
        if cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
            return c.terminate(now_us) if p[0] > 0.5 else ACCEPTED
        if cmd == M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT and getattr(v, "ee_services", True):
            pos = self._ee_position(p[4], p[5], p[6], is_int, frame)
            if isinstance(pos, Result):
                return pos
            cur = v.core.bus.ee_target  # NaN keeps the current pitch / yaw, as the dialect says
            pitch = math.radians(p[2]) if math.isfinite(p[2]) else (cur.pitch_rad if cur else 0.0)
            yaw = math.radians(p[3]) if math.isfinite(p[3]) else (cur.yaw_rad if cur else v.commander._yaw())
            return c.ee_goto(now_us, EeTarget(pos, yaw, pitch))
        if cmd == M.MAV_CMD_PREFLIGHT_STORAGE:
            if p[0] == 1:
                v.params_service.save()
            return ACCEPTED
        if cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            return Result(M.MAV_RESULT_DENIED if c.armed else M.MAV_RESULT_UNSUPPORTED,
                          "reboot/shutdown: not available in simulation")
        return Result(M.MAV_RESULT_UNSUPPORTED, f"command {cmd} not supported")

    def _global_to_local(self, x, y, z, is_int: bool, frame):
        c = self.v.commander
        if c.origin is None:
            return Result(M.MAV_RESULT_DENIED, "no global position origin yet")
        lat = x * 1e-7 if is_int else x
        lon = y * 1e-7 if is_int else y
        if not all(math.isfinite(t) for t in (lat, lon, z)):
            return Result(M.MAV_RESULT_DENIED, "position must be finite")
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return Result(M.MAV_RESULT_DENIED, "latitude/longitude out of range")
        n, e, d = c.origin.to_local(lat, lon, z)
        if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            d = (c.home or (0.0, 0.0, 0.0))[2] - z
        return (n, e, d)

    def _ee_position(self, x, y, z, is_int: bool, frame):
        if frame == M.MAV_FRAME_LOCAL_NED or (frame is None and not is_int):
            pos = (x * 1e-4, y * 1e-4, z) if is_int else (x, y, z)
            if not all(math.isfinite(t) for t in pos):
                return Result(M.MAV_RESULT_DENIED, "end-effector target must be finite")
            return pos
        return self._global_to_local(x, y, z, is_int, frame)

    # -- offboard ----------------------------------------------------------------------------
    def _offboard(self, msg, now_us: int) -> list:
        mid = msg.get_msgId()
        c = self.v.commander
        if mid == M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            if msg.type_mask & 0b111 != 0b111:
                return [statustext(M.MAV_SEVERITY_WARNING, "Offboard: body-rate setpoints not supported")]
            q = tuple(msg.q)
            if not all(math.isfinite(x) for x in (*q, msg.thrust)) or not 0.0 <= msg.thrust <= 1.0:
                return [statustext(M.MAV_SEVERITY_WARNING, "Offboard: invalid attitude setpoint ignored")]
            yaw, pitch, roll = quat_to_euler_zyx(q)
            thrust_n = msg.thrust * 4.0 * self.v.params["CA_ROT_TMAX_N"]
            c.offboard_setpoint(now_us, OffboardSetpoint(now_us, "attitude", (roll, pitch, yaw, thrust_n)))
            return []
        if mid == M.MAVLINK_MSG_ID_SET_END_EFFECTOR_POSITION_TARGET:
            if msg.coordinate_frame == M.MAV_FRAME_LOCAL_NED:
                pos = (msg.x, msg.y, msg.z)
            elif msg.coordinate_frame in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                pos = self._global_to_local(msg.lat_int, msg.lon_int, msg.z, True, msg.coordinate_frame)
                if isinstance(pos, Result):
                    return [statustext(M.MAV_SEVERITY_WARNING, f"Offboard EE target: {pos.reason}")]
            else:
                return [statustext(M.MAV_SEVERITY_WARNING, f"Offboard EE target: frame {msg.coordinate_frame} unsupported")]
            cur = self.v.core.bus.ee_target
            yaw = (cur.yaw_rad if cur else 0.0) if msg.type_mask & 1 else msg.yaw
            pitch = (cur.pitch_rad if cur else 0.0) if msg.type_mask & 2 else msg.pitch
            target = EeTarget(tuple(pos), yaw, pitch)
            problem = c.ee_target_problem(target)
            if problem:
                return [statustext(M.MAV_SEVERITY_WARNING, f"Offboard EE target rejected: {problem}")]
            c.offboard_setpoint(now_us, OffboardSetpoint(now_us, "ee", target))
            return []
        mask = msg.type_mask
        if mask & FORCE_SET:
            return [statustext(M.MAV_SEVERITY_WARNING, "Offboard: force setpoints not supported")]
        if mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            if mask & POS_IGNORE == POS_IGNORE:
                return [statustext(M.MAV_SEVERITY_WARNING, "Offboard: global setpoints need a position")]
            pos = self._global_to_local(msg.lat_int, msg.lon_int, msg.alt, True, msg.coordinate_frame)
            if isinstance(pos, Result):
                return [statustext(M.MAV_SEVERITY_WARNING, f"Offboard: {pos.reason}")]
            kind, data = "position", pos
        else:
            if msg.coordinate_frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
                return [statustext(M.MAV_SEVERITY_WARNING, f"Offboard: frame {msg.coordinate_frame} not supported")]
            if mask & POS_IGNORE != POS_IGNORE:
                # Honour the mask, not the values: an ignored axis keeps the current target.
                here = c.offboard_position_reference()
                data = tuple(here[i] if mask & (1 << i) else (msg.x, msg.y, msg.z)[i] for i in range(3))
                kind = "position"
            elif mask & VEL_IGNORE != VEL_IGNORE:
                vel = (msg.vx, msg.vy, msg.vz)
                if msg.coordinate_frame == M.MAV_FRAME_BODY_NED:
                    yaw = self.v.core.bus.state.yaw_rad if self.v.core.bus.state else 0.0
                    cy, sy = math.cos(yaw), math.sin(yaw)
                    vel = (cy * vel[0] - sy * vel[1], sy * vel[0] + cy * vel[1], vel[2])
                kind, data = "velocity", vel
            else:
                return [statustext(M.MAV_SEVERITY_WARNING, "Offboard: acceleration-only setpoints not supported")]
        if not all(math.isfinite(x) for x in data):
            return [statustext(M.MAV_SEVERITY_WARNING, "Offboard: non-finite setpoint ignored")]
        if kind == "position" and c.geofence_violation(data):
            return [statustext(M.MAV_SEVERITY_WARNING, f"Offboard setpoint rejected: {c.geofence_violation(data)}")]
        yaw = msg.yaw if not mask & YAW_IGNORE and math.isfinite(msg.yaw) else math.nan
        c.offboard_setpoint(now_us, OffboardSetpoint(now_us, kind, tuple(data), yaw))
        return []

    # -- outgoing ----------------------------------------------------------------------------
    def broadcast(self, msg) -> None:
        self._broadcast.append(msg)

    def poll(self, now_us: int) -> dict[Link, bytes]:
        v = self.v
        extra = v.params_service.poll(now_us) + v.missions.poll(now_us) + self.signing.poll(now_us)
        nav = v.navigator
        reached = nav.reached
        if reached:
            nav.reached = []
            for seq in reached:
                self._broadcast.append(M.MAVLink_mission_item_reached_message(seq=seq))
            self._broadcast.append(self.telemetry.mission_current(now_us))
        out: dict[Link, bytes] = {}
        texts: dict[int, object] = {}
        build, sample = self.telemetry.build, self.telemetry.sample
        for link in self.links:
            msgs = link.outbox
            link.outbox = []
            msgs.extend(self._broadcast)
            msgs.extend(extra)  # param lists and mission retries go to every link (PX4 broadcasts them)
            msgs.extend(link.logs.poll(now_us))
            msgs.extend(link.ftp.poll(now_us))
            streams = link.streams
            for mid in streams.due(now_us):
                if streams.intervals_us[mid] < 0:  # unlimited: each new sample once
                    s = sample(mid)
                    if s is None or streams.last_sample.get(mid) is s:
                        continue
                    streams.last_sample[mid] = s
                m = build(mid, now_us)
                if m is not None:
                    msgs.append(m)
            if msgs:
                pack = link.codec.pack
                frames = []
                for m in msgs:
                    if m.__class__ is STATUSTEXT:
                        texts[id(m)] = m
                        if len(getattr(m, "full_text", "")) > 50:
                            self._text_id = self._text_id % 65535 + 1
                            frames.extend(pack(c) for c in _chunks(m, self._text_id))
                            continue
                    frames.append(pack(m))
                out[link] = b"".join(frames)
        self._broadcast = []
        if self.on_statustext is not None:
            for m in texts.values():
                text = getattr(m, "full_text", None)
                if text is None:
                    raw = m.text
                    text = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else raw
                    text = text.split("\0", 1)[0]
                self.on_statustext(now_us, m.severity, text)
        return out
