"""The ground station's side of the MAVLink microservices, sans-IO: commands, missions, parameters.

Each exchange is a `Transaction`, a state machine driven by the messages the vehicle sends and by the
time the caller passes in (seconds, any monotonic clock, so tests use fake time):

    t = MissionUpload(target_system=1, target_component=1, items=items)
    out = t.start(now)          # messages to send (pymavlink message objects, unpacked)
    out = t.handle(msg, now)    # for every message from the target system
    out = t.poll(now)           # call at t.deadline or sooner: timeouts and retransmissions
    t.done, t.ok, t.error       # error: one line for the user, None on success

The caller (`gcs.session.Session`) packs and sends the messages from sysid 255 / compid 190 (what
QGroundControl uses), feeds every message from the vehicle's system and calls `poll`.

Timing follows MAVSDK: a command waits 0.5 s for its COMMAND_ACK and is sent 3 more times
(``confirmation`` counting up, as the MAVLink command protocol asks), so it fails after 2 s of
silence; ``MAV_RESULT_IN_PROGRESS`` stops the retransmissions and allows 3 s to each next ACK. A
refusal waits a little (``linger_s``) for the STATUSTEXT that explains it, since vehicles send it
just before or just after the ACK. Mission and parameter requests use the same 0.5 s x 3 retries
per step; a transfer restarts the count after every step that makes progress.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from mavlink_dialect import mavlink

from autopilot.mavlink.mission_service import MissionItem  # the same MISSION_ITEM_INT fields as the vehicle stores
from autopilot.mavlink.param_service import format_float32 as format_shortest_float32
from autopilot.mavlink.param_service import to_float32 as float32

M = mavlink
GCS_SYSID = 255  # QGroundControl's
GCS_COMPID = M.MAV_COMP_ID_MISSIONPLANNER  # 190
AUTOPILOT_COMPID = M.MAV_COMP_ID_AUTOPILOT1  # 1
ACK_TIMEOUT_S = 0.5
RETRIES = 3
IN_PROGRESS_TIMEOUT_S = 3.0
LINGER_S = 0.3
MAX_WARNING_SEVERITY = M.MAV_SEVERITY_WARNING  # STATUSTEXTs at least this severe explain refusals


def enum_name(enum: str, value: int | None) -> str:
    """``MAV_RESULT_DENIED`` for (``MAV_RESULT``, 2); ``MAV_RESULT 42`` for values outside the enum."""
    if value is None:
        return "none"
    entry = M.enums.get(enum, {}).get(int(value))
    return entry.name if entry is not None else f"{enum} {value}"


def statustext_of(msg) -> str:
    text = msg.text
    if isinstance(text, (bytes, bytearray)):
        text = bytes(text).split(b"\0", 1)[0].decode("utf-8", "replace")
    return text.split("\0", 1)[0].strip()


class Transaction:
    """Base: STATUSTEXT collection, the done/ok/error bookkeeping and the deadline."""

    what = "request"

    def __init__(self, target_system: int, target_component: int = AUTOPILOT_COMPID):
        self.target_system = target_system
        self.target_component = target_component
        self.done = False
        self.error: str | None = None
        self.deadline: float | None = None
        self.statustexts: list[tuple[int, str]] = []  # (severity, text) from the target since start

    @property
    def ok(self) -> bool:
        return self.done and self.error is None

    def start(self, now: float) -> list:
        raise NotImplementedError

    def handle(self, msg, now: float) -> list:
        if msg.get_srcSystem() != self.target_system or self.done:
            return []
        if msg.get_msgId() == M.MAVLINK_MSG_ID_STATUSTEXT:
            self.statustexts.append((msg.severity, statustext_of(msg)))
            return []
        return self._handle(msg, now)

    def _handle(self, msg, now: float) -> list:
        return []

    def poll(self, now: float) -> list:
        return []

    def reason(self) -> str:
        """The most relevant STATUSTEXT since the start: the first warning or worse, else the first one."""
        for sev, text in self.statustexts:
            if sev <= MAX_WARNING_SEVERITY and text:
                return text
        return ""

    def _finish(self, error: str | None = None) -> list:
        self.done = True
        self.error = error
        self.deadline = None
        return []

    def _from_target_component(self, msg) -> bool:
        return self.target_component == 0 or msg.get_srcComponent() == self.target_component

    @staticmethod
    def _for_us(msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        return ts in (0, GCS_SYSID)


def _with_reason(text: str, reason: str) -> str:
    return f"{text} ({reason})" if reason else text


# -- commands ---------------------------------------------------------------------------------------

class CommandTransaction(Transaction):
    """COMMAND_LONG (or COMMAND_INT with ``frame``) until its COMMAND_ACK.

    ``params`` are the seven parameters (NaN for unused ones, as PX4 expects). For COMMAND_INT,
    params 5 and 6 are the int32 ``x`` and ``y`` already scaled by the caller.
    """

    def __init__(self, target_system: int, target_component: int, command: int, params, name: str = "",
                 frame: int | None = None, timeout_s: float = ACK_TIMEOUT_S, retries: int = RETRIES,
                 in_progress_timeout_s: float = IN_PROGRESS_TIMEOUT_S, linger_s: float = LINGER_S):
        super().__init__(target_system, target_component)
        p = [math.nan if v is None else float(v) for v in params]
        if len(p) != 7:
            raise ValueError(f"a command has 7 parameters, got {len(p)}")
        self.command = int(command)
        self.params = p
        self.frame = frame
        self.what = name or enum_name("MAV_CMD", command)
        self.timeout_s = timeout_s
        self.retries = retries
        self.in_progress_timeout_s = in_progress_timeout_s
        self.linger_s = linger_s
        self.attempts = 0
        self.result: int | None = None
        self.progress: int | None = None
        self.ack = None
        self._phase = "idle"  # wait_ack, in_progress, linger

    def message(self):
        p = self.params
        if self.frame is None:
            return M.MAVLink_command_long_message(self.target_system, self.target_component, self.command,
                                                  min(self.attempts - 1, 255), *p)
        return M.MAVLink_command_int_message(self.target_system, self.target_component, self.frame, self.command,
                                             0, 0, p[0], p[1], p[2], p[3], int(p[4]), int(p[5]), p[6])

    def start(self, now: float) -> list:
        return self._send(now)

    def _send(self, now: float) -> list:
        self.attempts += 1
        self._phase = "wait_ack"
        self.deadline = now + self.timeout_s
        return [self.message()]

    def _handle(self, msg, now: float) -> list:
        if (msg.get_msgId() != M.MAVLINK_MSG_ID_COMMAND_ACK or msg.command != self.command
                or not self._from_target_component(msg) or not self._for_us(msg)):
            return []
        if self._phase not in ("wait_ack", "in_progress"):
            return []
        self.ack = msg
        if msg.result == M.MAV_RESULT_IN_PROGRESS:
            self._phase = "in_progress"
            self.progress = msg.progress
            self.deadline = now + self.in_progress_timeout_s
            return []
        self.result = msg.result
        if msg.result == M.MAV_RESULT_ACCEPTED:
            return self._finish()
        if self.reason():
            return self._finish(self._denied_text())
        self._phase = "linger"
        self.deadline = now + self.linger_s
        return []

    def _denied_text(self) -> str:
        return _with_reason(f"{self.what}: command denied: {enum_name('MAV_RESULT', self.result)}", self.reason())

    def poll(self, now: float) -> list:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self._phase == "linger":
            return self._finish(self._denied_text())
        if self._phase == "in_progress":
            return self._finish(f"{self.what}: no final COMMAND_ACK within {self.in_progress_timeout_s:g} s "
                                "of the last IN_PROGRESS")
        if self.attempts <= self.retries:
            return self._send(now)
        return self._finish(f"{self.what}: no COMMAND_ACK from vehicle {self.target_system} after "
                            f"{self.attempts} attempts ({self.attempts * self.timeout_s:g} s)")

    def handle(self, msg, now: float) -> list:
        out = super().handle(msg, now)
        if self._phase == "linger" and not self.done and self.reason():
            self._finish(self._denied_text())
        return out


# -- missions ---------------------------------------------------------------------------------------

GLOBAL_FRAMES = frozenset((M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_INT,
                           M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                           M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT))
MISSION_FRAME = M.MAV_FRAME_MISSION


def xy_scale(frame: int) -> float:
    """MISSION_ITEM_INT / COMMAND_INT x, y: degrees * 1e7 in global frames, metres * 1e4 in local frames,
    the plain (rounded) value in MAV_FRAME_MISSION."""
    if frame in GLOBAL_FRAMES:
        return 1e7
    if frame == MISSION_FRAME:
        return 1.0
    return 1e4


def _mission_ack(target_system, target_component, result, mission_type):
    return M.MAVLink_mission_ack_message(target_system, target_component, result, mission_type)


class _MissionTransaction(Transaction):
    def __init__(self, target_system: int, target_component: int = AUTOPILOT_COMPID, mission_type: int = 0,
                 timeout_s: float = ACK_TIMEOUT_S, retries: int = RETRIES, linger_s: float = LINGER_S):
        super().__init__(target_system, target_component)
        self.mission_type = mission_type
        self.timeout_s = timeout_s
        self.retries = retries
        self.linger_s = linger_s
        self._tries = 0
        self._last: list = []  # what to resend on a timeout
        self._linger_error: str | None = None

    def _ours(self, msg) -> bool:
        return (self._from_target_component(msg) and self._for_us(msg)
                and getattr(msg, "mission_type", 0) == self.mission_type)

    def _send(self, now: float, msgs: list, progress: bool) -> list:
        self._tries = 0 if progress else self._tries + 1
        self._last = msgs
        self.deadline = now + self.timeout_s
        return list(msgs)

    def _fail_after_reason(self, now: float, text: str) -> list:
        """Fail with ``text``, once a STATUSTEXT explaining it arrived or ``linger_s`` passed."""
        if self.reason():
            return self._finish(_with_reason(text, self.reason()))
        self._linger_error = text
        self._last = []
        self.deadline = now + self.linger_s
        return []

    def handle(self, msg, now: float) -> list:
        out = super().handle(msg, now)
        if self._linger_error is not None and not self.done and self.reason():
            self._finish(_with_reason(self._linger_error, self.reason()))
        return out

    def poll(self, now: float) -> list:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self._linger_error is not None:
            return self._finish(_with_reason(self._linger_error, self.reason()))
        if self._tries < self.retries:
            return self._send(now, self._last, progress=False)
        return self._finish(self._timeout_text())

    def _timeout_text(self) -> str:
        return f"{self.what}: no answer from vehicle {self.target_system} after {self.retries + 1} attempts"


class MissionUpload(_MissionTransaction):
    """MISSION_COUNT, then the MISSION_ITEM_INT the vehicle requests, until its MISSION_ACK."""

    what = "mission upload"

    def __init__(self, target_system: int, target_component: int = AUTOPILOT_COMPID, items=(), **kw):
        super().__init__(target_system, target_component, **kw)
        self.items = [it for it in items]
        for i, it in enumerate(self.items):
            if it.seq != i:
                raise ValueError(f"mission item {i} has seq {it.seq}")
        self.requested: set[int] = set()
        self.result: int | None = None

    @property
    def progress(self) -> float:
        return len(self.requested) / len(self.items) if self.items else 1.0

    def start(self, now: float) -> list:
        count = M.MAVLink_mission_count_message(self.target_system, self.target_component, len(self.items),
                                                self.mission_type)
        return self._send(now, [count], progress=True)

    def _handle(self, msg, now: float) -> list:
        mid = msg.get_msgId()
        if self._linger_error is not None or not self._ours(msg):
            return []
        if mid in (M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_REQUEST):
            seq = msg.seq
            if not 0 <= seq < len(self.items):
                out = [_mission_ack(self.target_system, self.target_component,
                                    M.MAV_MISSION_INVALID_SEQUENCE, self.mission_type)]
                self._finish(f"{self.what}: the vehicle requested item {seq} of {len(self.items)}")
                return out
            new = seq not in self.requested
            self.requested.add(seq)
            return self._send(now, [self.items[seq].to_message(self.target_system, self.target_component)],
                              progress=new)
        if mid == M.MAVLINK_MSG_ID_MISSION_ACK:
            self.result = msg.type
            if msg.type == M.MAV_MISSION_ACCEPTED:
                return self._finish()
            return self._fail_after_reason(
                now, f"{self.what}: rejected: {enum_name('MAV_MISSION_RESULT', msg.type)}")
        return []


class MissionDownload(_MissionTransaction):
    """MISSION_REQUEST_LIST, MISSION_COUNT, then MISSION_REQUEST_INT for each item; MISSION_ACK at the end."""

    what = "mission download"

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.count: int | None = None
        self.items: list[MissionItem] = []

    @property
    def progress(self) -> float:
        return len(self.items) / self.count if self.count else 0.0

    def _request(self, seq: int):
        return M.MAVLink_mission_request_int_message(self.target_system, self.target_component, seq,
                                                     self.mission_type)

    def start(self, now: float) -> list:
        req = M.MAVLink_mission_request_list_message(self.target_system, self.target_component, self.mission_type)
        return self._send(now, [req], progress=True)

    def _handle(self, msg, now: float) -> list:
        mid = msg.get_msgId()
        if self._linger_error is not None or not self._ours(msg):
            return []
        if mid == M.MAVLINK_MSG_ID_MISSION_COUNT and self.count is None:
            self.count = msg.count
            if msg.count == 0:
                out = [_mission_ack(self.target_system, self.target_component, M.MAV_MISSION_ACCEPTED,
                                    self.mission_type)]
                self._finish()
                return out
            return self._send(now, [self._request(0)], progress=True)
        if mid == M.MAVLINK_MSG_ID_MISSION_ITEM_INT and self.count is not None:
            if msg.seq != len(self.items):
                return []  # a duplicate or out of order: the retry asks again
            self.items.append(MissionItem.from_message(msg))
            if len(self.items) == self.count:
                out = [_mission_ack(self.target_system, self.target_component, M.MAV_MISSION_ACCEPTED,
                                    self.mission_type)]
                self._finish()
                return out
            return self._send(now, [self._request(len(self.items))], progress=True)
        if mid == M.MAVLINK_MSG_ID_MISSION_ACK:
            return self._fail_after_reason(
                now, f"{self.what}: the vehicle ended it: {enum_name('MAV_MISSION_RESULT', msg.type)}")
        return []


class MissionClear(_MissionTransaction):
    """MISSION_CLEAR_ALL until its MISSION_ACK."""

    what = "mission clear"

    def start(self, now: float) -> list:
        msg = M.MAVLink_mission_clear_all_message(self.target_system, self.target_component, self.mission_type)
        return self._send(now, [msg], progress=True)

    def _handle(self, msg, now: float) -> list:
        if self._linger_error is not None or msg.get_msgId() != M.MAVLINK_MSG_ID_MISSION_ACK or not self._ours(msg):
            return []
        if msg.type == M.MAV_MISSION_ACCEPTED:
            return self._finish()
        return self._fail_after_reason(now, f"{self.what}: rejected: {enum_name('MAV_MISSION_RESULT', msg.type)}")


# -- parameters -------------------------------------------------------------------------------------

PARAM_ID_LEN = 16
_INT_FORMATS = {M.MAV_PARAM_TYPE_UINT8: "<B", M.MAV_PARAM_TYPE_INT8: "<b", M.MAV_PARAM_TYPE_UINT16: "<H",
                M.MAV_PARAM_TYPE_INT16: "<h", M.MAV_PARAM_TYPE_UINT32: "<I", M.MAV_PARAM_TYPE_INT32: "<i"}
TYPE_NAMES = {1: "UINT8", 2: "INT8", 3: "UINT16", 4: "INT16", 5: "UINT32", 6: "INT32", 7: "UINT64", 8: "INT64",
              9: "REAL32", 10: "REAL64"}
PARAM_ERROR_NAMES = {1: "does not exist", 2: "value out of range", 3: "permission denied",
                     4: "component not found", 5: "read only", 6: "type unsupported", 7: "type mismatch",
                     8: "read failed"}


def param_name(field) -> str:
    if isinstance(field, (bytes, bytearray)):
        field = bytes(field).decode("ascii", "replace")
    return field[:PARAM_ID_LEN].split("\0", 1)[0]


def encode_param(value: float | int, ptype: int, bytewise: bool = True) -> float:
    """The PARAM_SET / PARAM_VALUE float field for ``value`` of MAVLink type ``ptype``.

    PX4 (and MAVSDK and QGC talking to it) use the *bytewise* encoding: an integer's bytes, little
    endian and zero-padded to 4, read as a float32. ArduPilot casts (``bytewise=False``).
    """
    if ptype == M.MAV_PARAM_TYPE_REAL32:
        return float(value)
    fmt = _INT_FORMATS.get(ptype)
    if fmt is None:
        raise ValueError(f"parameter type {TYPE_NAMES.get(ptype, ptype)} is not supported")
    if not bytewise:
        return float(int(value))
    raw = struct.pack(fmt, int(value)).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def decode_param(wire: float, ptype: int, bytewise: bool = True) -> float | int:
    if ptype == M.MAV_PARAM_TYPE_REAL32:
        return float(wire)
    fmt = _INT_FORMATS.get(ptype)
    if fmt is None:
        return float(wire)
    if not bytewise:
        return int(wire) if math.isfinite(wire) else 0
    raw = struct.pack("<f", wire)
    return struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0]


def int_range(ptype: int) -> tuple[int, int] | None:
    fmt = _INT_FORMATS.get(ptype)
    if fmt is None:
        return None
    bits = struct.calcsize(fmt) * 8
    return (0, 2**bits - 1) if fmt[1].isupper() else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)


@dataclass
class Param:
    name: str
    value: float | int
    ptype: int
    index: int = -1
    count: int = 0


class _ParamTransaction(Transaction):
    def __init__(self, target_system: int, target_component: int = AUTOPILOT_COMPID, bytewise: bool = True,
                 timeout_s: float = ACK_TIMEOUT_S, retries: int = RETRIES, linger_s: float = LINGER_S):
        super().__init__(target_system, target_component)
        self.bytewise = bytewise
        self.timeout_s = timeout_s
        self.retries = retries
        self.linger_s = linger_s
        self._tries = 0

    def _value(self, msg) -> Param:
        return Param(param_name(msg.param_id), decode_param(msg.param_value, msg.param_type, self.bytewise),
                     msg.param_type, msg.param_index, msg.param_count)

    def _error_of(self, msg, name: str) -> str | None:
        if msg.get_msgId() != M.MAVLINK_MSG_ID_PARAM_ERROR or param_name(msg.param_id) != name:
            return None
        return PARAM_ERROR_NAMES.get(msg.error, f"error {msg.error}")


class ParamRead(_ParamTransaction):
    """PARAM_REQUEST_READ by name (index -1) until the PARAM_VALUE of that name or a PARAM_ERROR."""

    def __init__(self, target_system: int, target_component: int = AUTOPILOT_COMPID, name: str = "", **kw):
        super().__init__(target_system, target_component, **kw)
        if not name or len(name) > PARAM_ID_LEN:
            raise ValueError(f"parameter name {name!r}: 1 to {PARAM_ID_LEN} characters")
        self.name = name
        self.what = f"get {name}"
        self.param: Param | None = None

    def _request(self, now: float) -> list:
        self.deadline = now + self.timeout_s
        return [M.MAVLink_param_request_read_message(self.target_system, self.target_component,
                                                     self.name.encode("ascii"), -1)]

    def start(self, now: float) -> list:
        return self._request(now)

    def _handle(self, msg, now: float) -> list:
        if not self._from_target_component(msg):
            return []
        if msg.get_msgId() == M.MAVLINK_MSG_ID_PARAM_VALUE and param_name(msg.param_id) == self.name:
            self.param = self._value(msg)
            return self._finish()
        err = self._error_of(msg, self.name)
        if err is not None and self._for_us(msg):
            return self._finish(f"parameter {self.name}: {err}")
        return []

    def poll(self, now: float) -> list:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        self._tries += 1
        if self._tries <= self.retries:
            return self._request(now)
        return self._finish(f"parameter {self.name}: no answer from vehicle {self.target_system} after "
                            f"{self._tries} requests")


class ParamList(_ParamTransaction):
    """PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for whatever the stream missed."""

    what = "parameter list"
    CHUNK = 10

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.count: int | None = None
        self.params: dict[int, Param] = {}

    @property
    def progress(self) -> float:
        return len(self.params) / self.count if self.count else 0.0

    def start(self, now: float) -> list:
        self.deadline = now + self.timeout_s
        return [M.MAVLink_param_request_list_message(self.target_system, self.target_component)]

    def _handle(self, msg, now: float) -> list:
        if msg.get_msgId() != M.MAVLINK_MSG_ID_PARAM_VALUE or not self._from_target_component(msg):
            return []
        if msg.param_index == 65535 or msg.param_index < 0:  # PX4's _HASH_CHECK, or an unindexed echo
            return []
        if self.count is None:
            self.count = msg.param_count
        if msg.param_index < self.count and msg.param_index not in self.params:
            self.params[msg.param_index] = self._value(msg)
            self._tries = 0
            self.deadline = now + self.timeout_s
        if self.count == 0 or len(self.params) >= self.count:
            return self._finish()
        return []

    def missing(self) -> list[int]:
        return [] if self.count is None else [i for i in range(self.count) if i not in self.params]

    def poll(self, now: float) -> list:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        self._tries += 1
        if self._tries > self.retries:
            if self.count is None:
                return self._finish(f"{self.what}: no PARAM_VALUE from vehicle {self.target_system}")
            return self._finish(f"{self.what}: {len(self.missing())} of {self.count} parameters missing after "
                                f"{self.retries} re-requests")
        self.deadline = now + self.timeout_s
        if self.count is None:
            return [M.MAVLink_param_request_list_message(self.target_system, self.target_component)]
        return [M.MAVLink_param_request_read_message(self.target_system, self.target_component, b"", i)
                for i in self.missing()[: self.CHUNK]]

    def sorted(self) -> list[Param]:
        return [self.params[i] for i in sorted(self.params)]


class ParamSet(_ParamTransaction):
    """PARAM_SET until the vehicle echoes the new value (PARAM_VALUE of that name and type).

    An echo with another value, or a PARAM_ERROR, is a refusal; the STATUSTEXT explaining it (if any
    arrives within ``linger_s``) is added to the error.
    """

    def __init__(self, target_system: int, target_component: int = AUTOPILOT_COMPID, name: str = "",
                 value: float | int = 0, ptype: int = M.MAV_PARAM_TYPE_REAL32, **kw):
        super().__init__(target_system, target_component, **kw)
        if not name or len(name) > PARAM_ID_LEN:
            raise ValueError(f"parameter name {name!r}: 1 to {PARAM_ID_LEN} characters")
        self.name, self.value, self.ptype = name, value, ptype
        self.wire = encode_param(value, ptype, self.bytewise)
        self.what = f"set {name}"
        self.param: Param | None = None
        self._refusal: str | None = None

    def _send(self, now: float) -> list:
        self.deadline = now + self.timeout_s
        return [M.MAVLink_param_set_message(self.target_system, self.target_component, self.name.encode("ascii"),
                                            self.wire, self.ptype)]

    def start(self, now: float) -> list:
        return self._send(now)

    def matches(self, p: Param) -> bool:
        if p.ptype != self.ptype:
            return False
        if self.ptype == M.MAV_PARAM_TYPE_REAL32:
            a, b = float32(float(p.value)), float32(float(self.value))
            return a == b or (a != a and b != b)
        return int(p.value) == int(self.value)

    def _handle(self, msg, now: float) -> list:
        if not self._from_target_component(msg):
            return []
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_PARAM_VALUE and param_name(msg.param_id) == self.name:
            p = self._value(msg)
            self.param = p
            if self.matches(p):
                return self._finish()
            if self._refusal is None:
                self._refusal = (f"parameter {self.name}: the vehicle kept {format_param(p)}"
                                 + (f" ({TYPE_NAMES.get(p.ptype, p.ptype)})" if p.ptype != self.ptype else ""))
                self.deadline = now + self.linger_s
            return self._maybe_refused()
        err = self._error_of(msg, self.name) if self._for_us(msg) else None
        if err is not None:
            self._refusal = f"parameter {self.name}: {err}"
            self.deadline = now + self.linger_s
            return self._maybe_refused()
        return []

    def _maybe_refused(self) -> list:
        if self._refusal is not None and self.reason():
            return self._finish(_with_reason(self._refusal, self.reason()))
        return []

    def handle(self, msg, now: float) -> list:
        out = super().handle(msg, now)
        if not self.done:
            self._maybe_refused()
        return out

    def poll(self, now: float) -> list:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self._refusal is not None:
            return self._finish(_with_reason(self._refusal, self.reason()))
        self._tries += 1
        if self._tries <= self.retries:
            return self._send(now)
        return self._finish(f"parameter {self.name}: no answer from vehicle {self.target_system} after "
                            f"{self._tries} attempts")


def format_float32(value: float) -> str:
    """The shortest decimal that reads back as the same float32 (the parameter file's digits),
    written without needless exponents: 10 (not 1e+01), 2.11, 1e-05, 0.5."""
    text = format_shortest_float32(value)
    v = float(text)
    if not math.isfinite(v):
        return text
    if v.is_integer() and abs(v) < 1e16:
        return str(int(v))
    return repr(v)


def value_text(p: Param) -> str:
    return format_float32(float(p.value)) if p.ptype == M.MAV_PARAM_TYPE_REAL32 else str(int(p.value))


def format_param(p: Param) -> str:
    return f"{p.name} = {value_text(p)}"
