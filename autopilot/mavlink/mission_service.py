"""The MAVLink mission protocol, served as PX4 serves it (the vehicle side). Sans-IO.

    srv = MissionServer(1, 1, validate=..., on_change=...)
    out = srv.handle(msg, now_us)   replies to one received message ([] if it is not a mission message or
                                    not addressed to us)
    out = srv.poll(now_us)          re-requests and timeouts of the transfer in progress (call it often)
    srv.items(t), srv.current_seq, srv.set_current(seq), srv.replace(t, items), srv.mission_current_message()

The items, mission types, result codes and frames are autopilot.mavlink.mission_items'.

Every reply is a pymavlink message object; replies to a request are addressed to its sender (target_system /
target_component = the sender's ids); STATUSTEXT and MISSION_CURRENT carry no target. The owner sends them.

Behaviour. "PX4" = PX4-Autopilot src/modules/mavlink/mavlink_mission.cpp / .h (main branch, read through the
reference search tool); where this server deliberately differs it says so ("differs").

Addressing
- Accepted: target_system == ours and target_component in (ours, MAV_COMP_ID_MISSIONPLANNER 190, 0) (PX4's
  CHECK_SYSID_COMPID_MISSION). target_system 0 (broadcast) is accepted only for the read-only requests
  MISSION_REQUEST_LIST / MISSION_REQUEST_INT / MISSION_REQUEST (differs: PX4 accepts no broadcast).
- The transfer partner is (sysid, compid) of the message that started it.

Upload (MISSION_COUNT -> MISSION_REQUEST_INT 0..N-1 -> MISSION_ITEM_INT each -> MISSION_ACK)
- One transfer at a time (upload or download). MISSION_COUNT from another sender while one runs ->
  MISSION_ACK MAV_MISSION_DENIED (differs: PX4 answers MAV_MISSION_ERROR). From the same sender -> the transfer
  restarts with the new count (PX4 does that only while it still waits for item 0 and answers ERROR "Busy" later;
  ArduPilot restarts like this).
- mission_type other than 0/1/2 -> ACK MAV_MISSION_INVALID; count > max_count -> ACK MAV_MISSION_NO_SPACE;
  count 0 -> that type cleared, on_change, ACK ACCEPTED (all as PX4).
- An item whose seq is not the expected one is ignored, no reply (PX4 "Item sequence not expected, ignore item");
  the retry timer then requests the expected one again.
- An item of another mission_type than the transfer -> ACK MAV_MISSION_ERROR and the transfer goes on (PX4).
- Per-item checks before storing, each failure -> ACK with the code, a STATUSTEXT saying why, transfer aborted,
  old mission kept (PX4 aborts the same way when its item parser fails):
    frame not in SUPPORTED_FRAMES -> MAV_MISSION_UNSUPPORTED_FRAME (PX4 takes only global and mission frames;
    here local NED 1 is accepted too);
    +-inf in param1..4 -> MAV_MISSION_INVALID_PARAM1..4, in z -> INVALID_PARAM7; NaN in z of an item with a
    position frame (anything but MAV_FRAME_MISSION) -> INVALID_PARAM7; x/y not representable as int32 (float
    MISSION_ITEM only) -> INVALID_PARAM5_X / INVALID_PARAM6_Y.
    NaN in param1..4 and in z of a MAV_FRAME_MISSION item is *accepted*: MAVLink uses NaN for "default /
    unchanged" and MAVSDK's Mission plugin sends it (NAV_TAKEOFF / NAV_LAND / RTL params 1-4, waypoint yaw,
    DO_CHANGE_SPEED z). `reject_nan=True` rejects every NaN as well (PX4 does not check finiteness at all).
- After the last item: validate(mission_type, items). ACCEPTED -> the stored list is replaced at once, on_change,
  ACK ACCEPTED. Anything else -> ACK with that code, a STATUSTEXT with the reason (if any), old list kept. A
  validator that raises counts as MAV_MISSION_ERROR. An accepted upload identical to the stored list changes
  nothing (no on_change, current item kept), as PX4 skips the update when the mission CRC is unchanged.
  Type 0: current_seq = the first item sent with current = 1, else 0.
- The same last item again after completion (the client missed the final ACK) -> the final ACK again (PX4).
  Any other item with no upload running -> STATUSTEXT + ACK MAV_MISSION_ERROR (PX4 "No transfer").
- Retries: no expected item within timeout_s of the last request -> the request is sent again, at most `retries`
  times in a row (each received item starts the count again); one more timeout_s without it -> the upload is
  abandoned with STATUSTEXT CRITICAL "Operation timeout" and NO MISSION_ACK, old mission kept (PX4 sends that
  STATUSTEXT and goes idle silently; it re-requests every 0.25 s until 5 s without traffic).
- MISSION_ACK from the partner during an upload: OPERATION_CANCELLED -> upload abandoned, no reply;
  UNSUPPORTED -> switch between MISSION_REQUEST_INT and MISSION_REQUEST and request again (PX4).
- MISSION_ITEM (float, msg 39) is accepted like MISSION_ITEM_INT: x/y are converted to the stored int form
  (global frames degrees * 1e7, local NED metres * 1e4, MAV_FRAME_MISSION rounded), and, as PX4 does, the
  following requests of that upload are MISSION_REQUEST (float) until a MISSION_ITEM_INT arrives.

Download (MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT k -> MISSION_ITEM_INT k ... -> MISSION_ACK)
- MISSION_COUNT(count, mission_type[, opaque_id = mission_id(t) when pymavlink has the field]). Empty (fence and
  rally of QGC's initial connect) -> COUNT 0 and nothing else. The list is snapshotted at the request.
- Items are sent as stored; for type 0 `current` = 1 exactly on current_seq (PX4), for fence/rally as stored.
  MISSION_REQUEST (float, msg 40) is answered with MISSION_ITEM_INT too (MAVLink deprecated the float messages
  in 2020 and asks for _INT replies; differs: PX4 answers MISSION_ITEM).
- Any in-range seq may be requested, in any order (differs: PX4 accepts only the next or the repeated one);
  out of range -> ACK MAV_MISSION_INVALID_SEQUENCE and the download ends (PX4: ERROR).
- The client's MISSION_ACK (same type) ends it. A new MISSION_REQUEST_LIST from the same client restarts it; from
  another client while it runs -> STATUSTEXT "Mission download request ignored, already active" (PX4), unless
  every item was already sent (then the old download counts as finished, as PX4's "maybe_completed").
- No request from the client for protocol_timeout_s (PX4: 5 s) -> download dropped with STATUSTEXT
  "Operation timeout" (silently when every item had been sent).
- MISSION_REQUEST(_INT) with no transfer running is ignored silently (PX4).

Other messages
- MISSION_CLEAR_ALL(t; 255 = all three): cleared, on_change per type, ACK ACCEPTED with mission_type t; other
  types -> ACK MAV_MISSION_INVALID; while a transfer runs -> STATUSTEXT "Busy", no ACK (PX4).
- MISSION_SET_CURRENT(seq): in range -> current_seq = seq and MISSION_CURRENT (seq, total, mission_state,
  mission_mode and whichever id fields pymavlink has); out of range -> STATUSTEXT CRITICAL
  "WPM: WP CURR CMD: Not in list", no ACK, unchanged; during a transfer -> STATUSTEXT "Busy" (all PX4).
- MISSION_CURRENT.total = item count, 65535 when there is no mission (PX4).

Onboard API: `replace(t, items)` stores a list (seq renumbered 0.., mission_type set to t) and calls on_change like
an upload; `set_current(seq)` -> False if out of range. `mission_state` / `mission_mode` may be set by the
navigator for MISSION_CURRENT (MAV_MISSION_STATE; default: NO_MISSION when empty, else UNKNOWN).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

from mavlink_dialect import mavlink

from autopilot.mavlink.mission_items import (  # noqa: F401  (the protocol's names, importable from here as before)
    ACCEPTED, DENIED, ERROR, GLOBAL_FRAMES, INVALID, INVALID_PARAM1, INVALID_PARAM5_X,
    INVALID_PARAM6_Y, INVALID_PARAM7, INVALID_SEQUENCE, LOCAL_FRAMES, MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, MAV_FRAME_LOCAL_NED, MAV_FRAME_MISSION, MAV_MISSION_TYPE_ALL,
    MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_MISSION, MAV_MISSION_TYPE_RALLY, MISSION_TYPES, NO_SPACE,
    OPERATION_CANCELLED, SUPPORTED_FRAMES, UNSUPPORTED, UNSUPPORTED_FRAME, MissionItem, mission_crc32)
from autopilot.mavlink.mission_items import INT32_MAX as _INT32_MAX, INT32_MIN as _INT32_MIN
from autopilot.mavlink.mission_items import build_message as _build, item_key as _item_key, scale_xy as _scale_xy

MAV_COMP_ID_MISSIONPLANNER = 190
# MAV_MISSION_STATE (MISSION_CURRENT.mission_state)
MISSION_STATE_UNKNOWN = 0
MISSION_STATE_NO_MISSION = 1

MAX_COUNT = 2000  # items per mission type (PX4's dataman holds a few hundred to thousands, board dependent)
PROTOCOL_TIMEOUT_S = 5.0  # PX4 MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT
STATUSTEXT_LEN = 50

_SEV_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
_SEV_WARNING = mavlink.MAV_SEVERITY_WARNING
_SEV_INFO = mavlink.MAV_SEVERITY_INFO

_ID_ITEM = mavlink.MAVLINK_MSG_ID_MISSION_ITEM  # 39
_ID_REQUEST = mavlink.MAVLINK_MSG_ID_MISSION_REQUEST  # 40
_ID_SET_CURRENT = mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT  # 41
_ID_REQUEST_LIST = mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST  # 43
_ID_COUNT = mavlink.MAVLINK_MSG_ID_MISSION_COUNT  # 44
_ID_CLEAR_ALL = mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL  # 45
_ID_ACK = mavlink.MAVLINK_MSG_ID_MISSION_ACK  # 47
_ID_REQUEST_INT = mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT  # 51
_ID_ITEM_INT = mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT  # 73
_BROADCAST_OK = frozenset((_ID_REQUEST_LIST, _ID_REQUEST_INT, _ID_REQUEST))

Validator = Callable[[int, "list[MissionItem]"], "tuple[int, str]"]
OnChange = Callable[[int, "list[MissionItem]"], None]


def _statustext(severity: int, text: str):
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:STATUSTEXT_LEN])


@dataclass
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    last_sent_us: int
    items: list = dataclasses.field(default_factory=list)
    int_mode: bool = True
    resends: int = 0

    @property
    def next_seq(self) -> int:
        return len(self.items)


@dataclass
class _Download:
    partner: tuple[int, int]
    mission_type: int
    items: tuple
    last_recv_us: int
    sent: set = dataclasses.field(default_factory=set)

    @property
    def complete(self) -> bool:
        return len(self.sent) >= len(self.items)


class MissionServer:
    """PX4's mission manager as a sans-IO state machine; see the module docstring for the exact behaviour."""

    def __init__(self, system_id: int, component_id: int, validate: Validator | None = None,
                 on_change: OnChange | None = None, timeout_s: float = 0.5, retries: int = 5, *,
                 protocol_timeout_s: float = PROTOCOL_TIMEOUT_S, max_count: int = MAX_COUNT,
                 reject_nan: bool = False) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.validate = validate
        self.on_change = on_change
        self.timeout_us = int(round(timeout_s * 1e6))
        self.retries = int(retries)
        self.protocol_timeout_us = int(round(protocol_timeout_s * 1e6))
        self.max_count = int(max_count)
        self.reject_nan = reject_nan
        self.mission_state: int | None = None  # MAV_MISSION_STATE set by the navigator; None = derived
        self.mission_mode: int = 0
        # (result, reason) of the last finished upload (or count-0 clear); None before any
        self.last_upload_result: tuple[int, str] | None = None
        self._lists: dict[int, tuple[MissionItem, ...]] = {t: () for t in MISSION_TYPES}
        self._ids: dict[int, int] = {t: 0 for t in MISSION_TYPES}
        self._current_seq = 0
        self._xfer: _Upload | _Download | None = None
        # (partner, mission_type, count, ack type, opaque id) of the last completed upload, for a repeated last item
        self._last_upload: tuple | None = None
        self._handlers = {
            _ID_COUNT: self._on_count,
            _ID_ITEM_INT: lambda m, s, t: self._on_item(m, s, t, True),
            _ID_ITEM: lambda m, s, t: self._on_item(m, s, t, False),
            _ID_REQUEST_LIST: self._on_request_list,
            _ID_REQUEST_INT: self._on_request,
            _ID_REQUEST: self._on_request,
            _ID_ACK: self._on_ack,
            _ID_CLEAR_ALL: self._on_clear_all,
            _ID_SET_CURRENT: self._on_set_current,
        }

    # -- public API ------------------------------------------------------------------------------

    def scale_timeouts(self, factor: float) -> None:
        """Stretch the retry and protocol timeouts (sensor time) by `factor`: a simulation whose
        sensor clock runs `factor` times the wall clock keeps their wall-clock length."""
        self.timeout_us = int(round(self.timeout_us * factor))
        self.protocol_timeout_us = int(round(self.protocol_timeout_us * factor))

    def handle(self, msg, now_us: int) -> list:
        """Replies to one received message; [] if it is not a mission message or not addressed to us."""
        try:
            mid = msg.get_msgId()
        except AttributeError:
            return []
        handler = self._handlers.get(mid)
        if handler is None:
            return []
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if ts != self.system_id and not (ts == 0 and mid in _BROADCAST_OK):
            return []
        if tc not in (self.component_id, MAV_COMP_ID_MISSIONPLANNER, 0):
            return []
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        return handler(msg, src, now_us)

    def poll(self, now_us: int) -> list:
        """Re-requests a missing upload item, abandons a stalled transfer."""
        x = self._xfer
        if isinstance(x, _Upload):
            if now_us - x.last_sent_us < self.timeout_us:
                return []
            if x.resends < self.retries:
                x.resends += 1
                x.last_sent_us = now_us
                return [self._request(x)]
            self._xfer = None
            return [_statustext(_SEV_CRITICAL, "Operation timeout")]
        if isinstance(x, _Download):
            if now_us - x.last_recv_us < self.protocol_timeout_us:
                return []
            self._xfer = None
            return [] if x.complete else [_statustext(_SEV_CRITICAL, "Operation timeout")]
        return []

    def items(self, mission_type: int = MAV_MISSION_TYPE_MISSION) -> list[MissionItem]:
        return list(self._lists.get(mission_type, ()))

    def mission_id(self, mission_type: int = MAV_MISSION_TYPE_MISSION) -> int:
        """CRC32 of the stored list (the protocol's opaque_id / MISSION_CURRENT.mission_id); 0 when empty."""
        return self._ids.get(mission_type, 0)

    @property
    def busy(self) -> bool:
        """A transfer is in progress."""
        return self._xfer is not None

    @property
    def current_seq(self) -> int:
        return self._current_seq

    @current_seq.setter
    def current_seq(self, seq: int) -> None:
        if not self.set_current(seq):
            raise ValueError(f"mission item {seq} out of range (count {len(self._lists[0])})")

    def set_current(self, seq: int) -> bool:
        """Make `seq` the current item of the mission (type 0); False (unchanged) if out of range."""
        if not 0 <= seq < len(self._lists[MAV_MISSION_TYPE_MISSION]):
            return False
        self._current_seq = int(seq)
        return True

    def replace(self, mission_type: int, items: list[MissionItem]) -> None:
        """Store `items` as the list of `mission_type` (onboard change); seq renumbered 0.., on_change called."""
        if mission_type not in MISSION_TYPES:
            raise ValueError(f"mission_type {mission_type} is not 0, 1 or 2")
        fixed = [dataclasses.replace(it, seq=i, mission_type=mission_type) for i, it in enumerate(items)]
        self._commit(mission_type, fixed)

    def mission_current_message(self):
        """MISSION_CURRENT as PX4 sends it (1 Hz and on change): total = count or 65535 when empty."""
        count = len(self._lists[MAV_MISSION_TYPE_MISSION])
        state = self.mission_state
        if state is None:
            state = MISSION_STATE_NO_MISSION if count == 0 else MISSION_STATE_UNKNOWN
        return _build(mavlink.MAVLink_mission_current_message, seq=self._current_seq,
                      total=count if count > 0 else 0xFFFF, mission_state=state, mission_mode=self.mission_mode,
                      mission_id=self._ids[0], fence_id=self._ids[1], rally_points_id=self._ids[2])

    # -- storage ---------------------------------------------------------------------------------

    def _commit(self, mission_type: int, items: list[MissionItem]) -> None:
        self._lists[mission_type] = tuple(items)
        self._ids[mission_type] = mission_crc32(items)
        if mission_type == MAV_MISSION_TYPE_MISSION:
            self._current_seq = next((it.seq for it in items if it.current), 0)
        if self.on_change is not None:
            self.on_change(mission_type, list(items))

    # -- message builders ------------------------------------------------------------------------

    def _ack(self, target: tuple[int, int], result: int, mission_type: int, opaque_id: int = 0):
        return _build(mavlink.MAVLink_mission_ack_message, target_system=target[0], target_component=target[1],
                      type=result, mission_type=mission_type, opaque_id=opaque_id)

    def _request(self, x: _Upload):
        cls = mavlink.MAVLink_mission_request_int_message if x.int_mode else mavlink.MAVLink_mission_request_message
        return _build(cls, target_system=x.partner[0], target_component=x.partner[1], seq=x.next_seq,
                      mission_type=x.mission_type)

    # -- upload ----------------------------------------------------------------------------------

    def _on_count(self, msg, src, now_us: int) -> list:
        mt = getattr(msg, "mission_type", 0)
        x = self._xfer
        if x is not None and x.partner != src:
            return [self._ack(src, DENIED, mt)]
        self._xfer = None  # the same sender starts over
        if mt not in MISSION_TYPES:
            return [self._ack(src, INVALID, mt)]
        if msg.count > self.max_count:
            return [_statustext(_SEV_CRITICAL, f"Mission rejected: {msg.count} items, max {self.max_count}"),
                    self._ack(src, NO_SPACE, mt)]
        if msg.count == 0:
            self._commit(mt, [])
            self.last_upload_result = (ACCEPTED, "")
            self._last_upload = None
            return [self._ack(src, ACCEPTED, mt, 0)]
        up = _Upload(partner=src, mission_type=mt, count=msg.count, last_sent_us=now_us)
        self._xfer = up
        return [self._request(up)]

    def _on_item(self, msg, src, now_us: int, is_int: bool) -> list:
        mt = getattr(msg, "mission_type", 0)
        x = self._xfer
        if not isinstance(x, _Upload):
            if isinstance(x, _Download):
                if x.partner != src:
                    return [_statustext(_SEV_CRITICAL, "REJ. MIS ITEM: partner id mismatch")]
                return [_statustext(_SEV_CRITICAL, "IGN MISSION_ITEM: Busy"), self._ack(src, ERROR, x.mission_type)]
            last = self._last_upload
            if last is not None and last[0] == src and last[1] == mt and msg.seq + 1 == last[2]:
                return [self._ack(src, last[3], mt, last[4])]  # the client missed our final ACK
            return [_statustext(_SEV_CRITICAL, "IGN MISSION_ITEM: No transfer"), self._ack(src, ERROR, mt)]
        if x.partner != src:
            return [_statustext(_SEV_CRITICAL, "REJ. MIS ITEM: partner id mismatch")]
        if mt != x.mission_type:
            return [self._ack(src, ERROR, x.mission_type)]  # PX4: error reply, the transfer continues
        if msg.seq != x.next_seq:
            return []  # PX4 ignores it; poll() requests the expected one again
        x.int_mode = is_int
        item, error, why = self._parse_item(msg, is_int)
        if item is None:
            self._xfer = None
            self.last_upload_result = (error, why)
            self._last_upload = None
            return [_statustext(_SEV_CRITICAL, why), self._ack(src, error, mt)]
        x.items.append(item)
        x.resends = 0
        x.last_sent_us = now_us
        if x.next_seq < x.count:
            return [self._request(x)]
        return self._finish_upload(x)

    def _parse_item(self, msg, is_int: bool) -> tuple[MissionItem | None, int, str]:
        seq = msg.seq
        frame = msg.frame
        if frame not in SUPPORTED_FRAMES:
            return None, UNSUPPORTED_FRAME, f"Mission item {seq}: frame {frame} unsupported"
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        for i, p in enumerate(params):
            if math.isinf(p) or (self.reject_nan and math.isnan(p)):
                return None, INVALID_PARAM1 + i, f"Mission item {seq}: param{i + 1} is {p}"
        z = msg.z
        if math.isinf(z) or (math.isnan(z) and (self.reject_nan or frame != MAV_FRAME_MISSION)):
            return None, INVALID_PARAM7, f"Mission item {seq}: z (param7) is {z}"
        xy = []
        for value, code, name in ((msg.x, INVALID_PARAM5_X, "x (param5)"), (msg.y, INVALID_PARAM6_Y, "y (param6)")):
            if not is_int:
                scaled = value * _scale_xy(frame)
                if not math.isfinite(scaled) or not _INT32_MIN <= round(scaled) <= _INT32_MAX:
                    return None, code, f"Mission item {seq}: {name} is {value}"
                value = int(round(scaled))
            xy.append(int(value))
        return MissionItem(seq=seq, frame=frame, command=msg.command, current=msg.current,
                           autocontinue=msg.autocontinue, param1=params[0], param2=params[1], param3=params[2],
                           param4=params[3], x=xy[0], y=xy[1], z=z, mission_type=msg.mission_type), ACCEPTED, ""

    def _finish_upload(self, x: _Upload) -> list:
        self._xfer = None
        items = list(x.items)
        result, reason = ACCEPTED, ""
        if self.validate is not None:
            try:
                result, reason = self.validate(x.mission_type, list(items))
                result = int(result)
            except Exception as exc:  # a broken validator must not take the link down
                result, reason = ERROR, f"Mission check failed: {exc}"
        out = []
        opaque = 0
        if result == ACCEPTED:
            # PX4 keeps an unchanged mission (and its progress); compared bitwise so NaN params match
            if list(map(_item_key, items)) != list(map(_item_key, self._lists[x.mission_type])):
                self._commit(x.mission_type, items)
            opaque = self._ids[x.mission_type]
        elif reason:
            out.append(_statustext(_SEV_CRITICAL, reason))
        self.last_upload_result = (result, reason)
        self._last_upload = (x.partner, x.mission_type, x.count, result, opaque)
        out.append(self._ack(x.partner, result, x.mission_type, opaque))
        return out

    def _on_ack(self, msg, src, now_us: int) -> list:
        x = self._xfer
        if x is None or x.partner != src:
            return []
        mt = getattr(msg, "mission_type", 0)
        if isinstance(x, _Download):
            if mt == x.mission_type:
                self._xfer = None  # download finished (or the client gave up)
            return []
        if msg.type == OPERATION_CANCELLED:
            self._xfer = None
            return []
        if msg.type == UNSUPPORTED:  # the client cannot take this request flavour: try the other one
            x.int_mode = not x.int_mode
            x.last_sent_us = now_us
            return [self._request(x)]
        return []

    # -- download --------------------------------------------------------------------------------

    def _on_request_list(self, msg, src, now_us: int) -> list:
        mt = getattr(msg, "mission_type", 0)
        x = self._xfer
        if isinstance(x, _Download) and (x.complete or x.partner == src):
            self._xfer = x = None
        if x is not None:
            return [_statustext(_SEV_INFO, "Mission download request ignored, already active")]
        items = self._lists.get(mt, ())
        if items:
            self._xfer = _Download(partner=src, mission_type=mt, items=items, last_recv_us=now_us)
        return [_build(mavlink.MAVLink_mission_count_message, target_system=src[0], target_component=src[1],
                       count=len(items), mission_type=mt, opaque_id=self._ids.get(mt, 0))]

    def _on_request(self, msg, src, now_us: int) -> list:
        x = self._xfer
        if x is None:
            return []  # PX4: silently ignored (buggy OSDs)
        if isinstance(x, _Upload):
            return [_statustext(_SEV_CRITICAL, "WPM: REJ. CMD: Busy")]
        if x.partner != src:
            return [_statustext(_SEV_CRITICAL, "WPM: REJ. CMD: partner id mismatch")]
        if getattr(msg, "mission_type", 0) != x.mission_type:
            return []
        x.last_recv_us = now_us
        seq = msg.seq
        if not 0 <= seq < len(x.items):
            self._xfer = None
            return [_statustext(_SEV_CRITICAL, f"Mission request {seq} out of range"),
                    self._ack(src, INVALID_SEQUENCE, x.mission_type)]
        x.sent.add(seq)
        item = x.items[seq]
        current = int(seq == self._current_seq) if x.mission_type == MAV_MISSION_TYPE_MISSION else None
        return [item.to_message(src[0], src[1], current=current)]

    # -- other -----------------------------------------------------------------------------------

    def _idle_or_finished(self) -> bool:
        x = self._xfer
        if isinstance(x, _Download) and x.complete:
            self._xfer = None
        return self._xfer is None

    def _on_clear_all(self, msg, src, now_us: int) -> list:
        mt = getattr(msg, "mission_type", 0)
        if not self._idle_or_finished():
            return [_statustext(_SEV_CRITICAL, "WPM: IGN CLEAR CMD: Busy")]
        if mt == MAV_MISSION_TYPE_ALL:
            types = MISSION_TYPES
        elif mt in MISSION_TYPES:
            types = (mt,)
        else:
            return [self._ack(src, INVALID, mt)]
        for t in types:
            self._commit(t, [])
        self._last_upload = None
        return [self._ack(src, ACCEPTED, mt)]

    def _on_set_current(self, msg, src, now_us: int) -> list:
        if not self._idle_or_finished():
            return [_statustext(_SEV_CRITICAL, "WPM: IGN WP CURR CMD: Busy")]
        if not self.set_current(msg.seq):
            return [_statustext(_SEV_CRITICAL, "WPM: WP CURR CMD: Not in list")]
        return [self.mission_current_message()]
