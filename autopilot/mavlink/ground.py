"""The ground links: the autopilot is PX4 to MAVSDK, QGroundControl and pymavlink tools. Sans-IO.

    ground = GroundLinks(vehicle)
    link = ground.add_link("api", "onboard")      # one per UDP link (PX4: API 14580 -> 14540, GCS 18570 -> 14550)
    ground.receive(link, datagram, now_us)        # every message handled; replies queued
    out = ground.poll(now_us)                     # {link: bytes}: replies, streams, broadcasts

Routing: HEARTBEAT from a ground station feeds the data-link-loss failsafe; PING and TIMESYNC are
answered; COMMAND_LONG / COMMAND_INT go to the services' commands (streams, message requests,
failure injection) or else to the command table (autopilot.mavlink.commands); SET_MODE to the
commander; PARAM_* to the parameter service; MISSION_* to the mission server; LOG_* to the link's
log service (`log_transfer`); FILE_TRANSFER_PROTOCOL to the link's FTP server (`ftp`);
SET_POSITION_TARGET_*, SET_ATTITUDE_TARGET and the dialect's SET_END_EFFECTOR_POSITION_TARGET are
offboard setpoints, MANUAL_CONTROL the pilot's sticks and FOLLOW_TARGET the target to follow (all
parsed in autopilot.mavlink.offboard).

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

import struct
from dataclasses import dataclass, field

from mavlink_dialect import Codec, mavlink

from autopilot.commander import ACCEPTED, Result
from autopilot.mavlink.commands import COMMANDS, Command
from autopilot.mavlink.ftp import FtpServer
from autopilot.mavlink.log_transfer import LogFolder, LogTransfer
from autopilot.mavlink.offboard import SETPOINT_MESSAGES, parse_follow_target, parse_manual_control, parse_setpoint
from autopilot.mavlink.signing import SigningPolicy
from autopilot.mavlink.streams import LinkStreams, StreamService
from autopilot.mavlink.telemetry import Telemetry, saturate

M = mavlink
RETRY_WINDOW_US = 1_000_000
MAX_POLL_INTERVAL_US = 10_000  # the ground links are serviced at least every 10 ms
# Commands PX4 accepts when sent to every system (evaluate_target_ok): capability requests only.
BROADCAST_COMMANDS = (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION)
GCS_TYPES = (M.MAV_TYPE_GCS,)
SILENT_STREAMS = (M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS)  # what is sent without sensor data
STATUSTEXT = M.MAVLink_statustext_message
LOG_MESSAGES = frozenset((M.MAVLINK_MSG_ID_LOG_REQUEST_LIST, M.MAVLINK_MSG_ID_LOG_REQUEST_DATA,
                          M.MAVLINK_MSG_ID_LOG_ERASE, M.MAVLINK_MSG_ID_LOG_REQUEST_END))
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

    def restart_clock(self) -> None:
        """The vehicle's clock started again (a re-initialisation): every stream is due from the
        next poll on, and no earlier command counts as a retransmission."""
        for link in self.links:
            link.streams.restart()
        self._recent = {}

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
                self.v.core.incidents.contained(f"ground link {link.name} {msg.get_type()}", e, now_us)
                replies = []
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
        if mid in SETPOINT_MESSAGES:
            if not self._for_us(msg):
                return []
            sp = parse_setpoint(msg, v, now_us)
            if isinstance(sp, str):
                return [statustext(M.MAV_SEVERITY_WARNING, sp)]
            v.commander.offboard_setpoint(now_us, sp)
            return []
        if mid == M.MAVLINK_MSG_ID_MANUAL_CONTROL:
            if msg.target in (0, v.system_id):
                v.commander.manual_control(now_us, parse_manual_control(msg, now_us))
            return []
        if mid == M.MAVLINK_MSG_ID_FOLLOW_TARGET:
            fix = parse_follow_target(msg, v, now_us)
            if isinstance(fix, str):
                return [statustext(M.MAV_SEVERITY_WARNING, fix)]
            v.commander.follow_target(now_us, fix)
            return []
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
        handler = COMMANDS.get(cmd)
        if handler is None:
            return Result(M.MAV_RESULT_UNSUPPORTED, f"command {cmd} not supported")
        return handler(self, Command(cmd, p, is_int, frame, extra), now_us)

    def _pack(self, pack, m, now_us: int) -> bytes:
        """One frame of a message its codec refused: a value its field cannot carry is saturated
        (`telemetry.saturate`) and it is packed again (poll tries `pack` first)."""
        saturate(m)
        try:
            return pack(m)
        except Exception as e:
            self.v.core.incidents.contained(f"packing {m.get_type()}", e, now_us)
            return b""

    def broadcast(self, msg) -> None:
        self._broadcast.append(msg)

    def poll(self, now_us: int, silent: bool = False, heartbeat: bool = True) -> dict[Link, bytes]:
        """Everything to send now, per link. `silent`: the sensor clock stands still (no sensor data),
        so the streams (due on that clock) are not sent; with `heartbeat` the call carries one
        HEARTBEAT and one SYS_STATUS per link instead (the process shell asks for that once a
        wall-clock second while the data is lost)."""
        v = self.v
        for severity, text in v.core.incidents.take_texts(now_us):  # bad input dropped, failures contained
            self._broadcast.append(statustext(severity, text))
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
        builders, sample = self.telemetry.builders, self.telemetry.sample
        broadcast = self._broadcast
        for link in self.links:
            msgs = link.outbox
            link.outbox = []
            msgs += broadcast
            msgs += extra  # param lists and mission retries go to every link (PX4 broadcasts them)
            msgs += link.logs.poll(now_us)
            msgs += link.ftp.poll(now_us)
            streams = link.streams
            intervals = streams.intervals_us
            for mid in streams.due(now_us) if not silent else (SILENT_STREAMS if heartbeat else ()):
                if intervals.get(mid, 0) < 0:  # unlimited: each new sample once
                    s = sample(mid)
                    if s is None or streams.last_sample.get(mid) is s:
                        continue
                    streams.last_sample[mid] = s
                b = builders.get(mid)
                if b is None:
                    continue
                try:
                    m = b(now_us)
                except Exception as e:  # a builder bug must not stop the link: that stream skips this turn
                    self.v.core.incidents.contained(f"telemetry {M.mavlink_map[mid].msgname}", e, now_us)
                    continue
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
                    try:
                        frames.append(pack(m))
                    except (struct.error, OverflowError, TypeError, ValueError):
                        frames.append(self._pack(pack, m, now_us))
                out[link] = b"".join(frames)  # a message that could not be packed at all is b""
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
