"""The MAVLink parameter protocol, served as PX4 serves it. Sans-IO.

    out = svc.handle(msg, now_us)   replies to PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET
                                    addressed to this component (target_system own or 0,
                                    target_component own or 0); [] for anything else
    out = svc.poll(now_us)          the queued list stream, at most `per_poll` PARAM_VALUE per call
    warnings = svc.load()           values from `save_path` (QGroundControl .params format)
    svc.save()                      the whole store to `save_path`, atomically (tmp + rename)

Wire rules (PX4 and the clients that talk to it, MAVSDK and QGroundControl):
- PARAM_VALUE: param_id NUL-padded to 16 bytes (no NUL when exactly 16 characters), param_count
  = len(store), param_index = declaration order 0..count-1 (stable), param_type REAL32 (9) or
  INT32 (6). Values are *bytewise*: an INT32 travels as the 4 bytes of the integer read as the
  float field; a REAL32 is the float itself. PARAM_SET is decoded the same way by its param_type.
- PARAM_REQUEST_READ: by index when param_index >= 0 (the name is then ignored), else by name
  (clients send -1). One PARAM_VALUE, or PARAM_ERROR DOES_NOT_EXIST for an unknown name or index
  (PX4 stays silent there; MAVSDK and QGC understand PARAM_ERROR and fail at once instead of
  timing out after their retries).
- PARAM_SET accepted: store.set, on_change(name, value), save() when there is a save_path, then
  PARAM_VALUE with the new value (PX4 broadcasts it; the link layer decides where it goes).
  Rejected (type other than the declared one -> TYPE_MISMATCH; NaN/inf, out of range ->
  VALUE_OUT_OF_RANGE): the store keeps its value and the replies are PARAM_ERROR (addressed to
  the sender, param_index -1 so clients match it by name), PARAM_VALUE with the old value (a
  client comparing the echo sees the failure) and a STATUSTEXT WARNING saying why, in that order.
  Unknown name: PARAM_ERROR DOES_NOT_EXIST only.
- A received REAL32 is stored as the shortest decimal that rounds to the same float32 (2.11,
  not 2.1099998950958252): the echo is bit-identical to what the client sent, a bound such as
  0.1 accepts float32(0.1), and the saved file reads naturally.
- PARAM_REQUEST_LIST queues every parameter; a new request restarts the stream from index 0;
  reads and sets interleave with it. Values are read when each message is emitted. PX4's
  _HASH_CHECK pseudo-parameter is not sent (QGC then simply downloads everything each time).

Limitation: int32 values whose bit pattern is a signalling NaN (-8388607..-4194305 and
2139095041..2143289343) do not survive Python's float conversion in pymavlink; no parameter here
has such a range.

File format (QGroundControl's .params): `#` comment lines, then one row per parameter,
tab-separated: `sysid compid name value type` with MAVLink type numbers (9 REAL32, 6 INT32).
Floats are written with the fewest digits that round-trip float32. `format_params_file` and
`parse_params_file` are module-level so a ground-station tool can reuse them.
"""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path
from typing import Callable

from mavlink_dialect import mavlink

from autopilot import params as _params
from autopilot.params import ParamError, ParamStore

PARAM_ID_LEN = 16

MAV_PARAM_TYPE_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32  # 9
MAV_PARAM_TYPE_INT32 = mavlink.MAV_PARAM_TYPE_INT32  # 6
_TYPE_OF = {"float": MAV_PARAM_TYPE_REAL32, "int32": MAV_PARAM_TYPE_INT32}
_TYPE_NAMES = {1: "UINT8", 2: "INT8", 3: "UINT16", 4: "INT16", 5: "UINT32", 6: "INT32", 7: "UINT64",
               8: "INT64", 9: "REAL32", 10: "REAL64"}
_INT_TYPES = frozenset(range(1, 9))
_FLOAT_TYPES = frozenset((9, 10))

# PARAM_ERROR.error (MAVLink's MAV_PARAM_ERROR). pymavlink 2.4.50's common.xml stops at READ_ONLY;
# the later entries are the upstream values.
PARAM_ERROR_DOES_NOT_EXIST = 1
PARAM_ERROR_VALUE_OUT_OF_RANGE = 2
PARAM_ERROR_PERMISSION_DENIED = 3
PARAM_ERROR_COMPONENT_NOT_FOUND = 4
PARAM_ERROR_READ_ONLY = 5
PARAM_ERROR_TYPE_UNSUPPORTED = 6
PARAM_ERROR_TYPE_MISMATCH = 7
PARAM_ERROR_READ_FAIL = 8

_STATUSTEXT_LEN = 50


# -- encoding helpers --------------------------------------------------------------------------

def encode_param_id(name: str) -> bytes:
    """The param_id field: ASCII (others as '?'), at most 16 bytes (pymavlink NUL-pads shorter names)."""
    raw = name.encode("ascii", "replace")
    if len(raw) > PARAM_ID_LEN:
        raise ValueError(f"parameter name {name!r} longer than {PARAM_ID_LEN} characters")
    return raw


def decode_param_id(field: str | bytes) -> str:
    """A received param_id (str from a parsed frame, bytes from a locally built message): up to
    the first NUL, at most 16 characters."""
    if isinstance(field, str):
        field = field.encode("latin-1", "replace")
    field = bytes(field[:PARAM_ID_LEN]).split(b"\x00", 1)[0]
    return field.decode("ascii", "replace")


def int32_to_wire(value: int) -> float:
    """Bytewise encoding: the int32's 4 bytes read as the float field."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def wire_to_int32(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


def to_float32(value: float) -> float:
    """`value` rounded to float32 (inf if it overflows), as a Python float."""
    try:
        return struct.unpack("<f", struct.pack("<f", value))[0]
    except OverflowError:
        return math.copysign(math.inf, value)


def format_float32(value: float) -> str:
    """The fewest significant digits that parse back to the same float32 as `value`."""
    f = to_float32(float(value))
    if not math.isfinite(f):
        return repr(f)
    for digits in range(1, 10):
        text = f"{f:.{digits}g}"
        if to_float32(float(text)) == f:
            return text
    return f"{f:.9g}"  # 9 significant digits always round-trip float32


def shortest_float32_decimal(value: float) -> float:
    """The double nearest the shortest decimal that rounds to float32(value), e.g. 2.11 for the
    float32 nearest 2.11; non-finite values pass through."""
    f = to_float32(value)
    return float(format_float32(f)) if math.isfinite(f) else f


# -- the .params file --------------------------------------------------------------------------

def format_params_file(store: ParamStore, sysid: int, compid: int) -> str:
    """The store in QGroundControl's .params text format, declaration order."""
    lines = [
        f"# Onboard parameters for Vehicle {sysid}",
        "#",
        "# Stack: PX4 Pro (aerial manipulation autopilot)",
        "# Vehicle: Multi-Rotor",
        "#",
        "# Vehicle-Id Component-Id Name Value Type",
    ]
    for name, value in store.items():
        ptype = _TYPE_OF[_params.DEFS_BY_NAME[name].type]
        text = str(int(value)) if ptype == MAV_PARAM_TYPE_INT32 else format_float32(value)
        lines.append(f"{sysid}\t{compid}\t{name}\t{text}\t{ptype}")
    return "\n".join(lines) + "\n"


def _parse_rows(text: str, errors: list[str]) -> list[tuple[int, str, float, int]]:
    rows: list[tuple[int, str, float, int]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.split()  # QGC writes tabs; tolerate any whitespace
        if len(fields) != 5:
            errors.append(f"line {lineno}: expected 5 fields 'sysid compid name value type', got {len(fields)}")
            continue
        _sys, _comp, name, value_text, type_text = fields
        try:
            int(_sys), int(_comp)
            ptype = int(type_text)
        except ValueError:
            errors.append(f"line {lineno}: bad sysid, compid or type in {stripped!r}")
            continue
        if len(name) > PARAM_ID_LEN:
            errors.append(f"line {lineno}: name {name!r} longer than {PARAM_ID_LEN} characters")
            continue
        try:
            if ptype in _INT_TYPES:
                num = float(value_text)
                if not num.is_integer():
                    raise ValueError
                value: float = int(num)
            elif ptype in _FLOAT_TYPES:
                value = float(value_text)
            else:
                errors.append(f"line {lineno}: {name}: unknown MAVLink parameter type {ptype}")
                continue
        except (ValueError, OverflowError):
            errors.append(f"line {lineno}: {name}: bad value {value_text!r} for type {_TYPE_NAMES.get(ptype, ptype)}")
            continue
        rows.append((lineno, name, value, ptype))
    return rows


def parse_params_file(text: str, errors: list[str] | None = None) -> list[tuple[str, float, int]]:
    """Rows (name, value, MAVLink type) of a .params text; values are int for integer types.

    Malformed lines raise ValueError, or are skipped with a message appended to `errors` when a
    list is given. The sysid/compid columns are checked for syntax only.
    """
    errs: list[str] = [] if errors is None else errors
    rows = _parse_rows(text, errs)
    if errors is None and errs:
        raise ValueError("; ".join(errs))
    return [(name, value, ptype) for _, name, value, ptype in rows]


# -- the service -------------------------------------------------------------------------------

class ParamService:
    def __init__(self, store: ParamStore, save_path: Path | None = None,
                 on_change: Callable[[str, float], None] | None = None,
                 per_poll: int = 10, system_id: int = 1, component_id: int = 1):
        if per_poll < 1:
            raise ValueError(f"per_poll must be >= 1, got {per_poll}")
        self.store = store
        self.save_path = Path(save_path) if save_path is not None else None
        self.on_change = on_change
        self.per_poll = per_poll
        self.system_id = system_id
        self.component_id = component_id
        self._names: list[str] = [name for name, _ in store.items()]
        self._index: dict[str, int] = {n: i for i, n in enumerate(self._names)}
        self._defs = [_params.DEFS_BY_NAME[n] for n in self._names]
        self._stream_next: int | None = None  # next index of the list stream, None when idle
        self._handlers = {
            "PARAM_REQUEST_LIST": self._on_request_list,
            "PARAM_REQUEST_READ": self._on_request_read,
            "PARAM_SET": self._on_set,
        }

    # -- public ----------------------------------------------------------------------------------

    @property
    def streaming(self) -> bool:
        """A list stream is in progress (poll() has more to send)."""
        return self._stream_next is not None

    def handle(self, msg, now_us: int) -> list:
        handler = self._handlers.get(msg.get_type())
        if handler is None or not self._for_us(msg):
            return []
        return handler(msg)

    def poll(self, now_us: int) -> list:
        if self._stream_next is None:
            return []
        start = self._stream_next
        stop = min(start + self.per_poll, len(self._names))
        out = [self._value_msg(i) for i in range(start, stop)]
        self._stream_next = stop if stop < len(self._names) else None
        return out

    def load(self) -> list[str]:
        """Apply `save_path` if it exists. Bad lines (syntax, unknown names, wrong types, values the
        store rejects) are skipped, keeping the old value, and returned as warnings. on_change is not
        called: load runs before the modules read their parameters."""
        if self.save_path is None or not self.save_path.exists():
            return []
        text = self.save_path.read_text(encoding="utf-8", errors="replace")
        errors: list[str] = []
        rows = _parse_rows(text, errors)
        warnings = [f"{self.save_path}: {e}" for e in errors]
        for lineno, name, value, ptype in rows:
            where = f"{self.save_path}: line {lineno}"
            i = self._index.get(name)
            if i is None:
                warnings.append(f"{where}: unknown parameter {name!r}, skipped")
                continue
            want = _TYPE_OF[self._defs[i].type]
            if ptype != want:
                warnings.append(f"{where}: {name}: type {_TYPE_NAMES.get(ptype, ptype)}, expected "
                                f"{_TYPE_NAMES[want]}, skipped")
                continue
            if want == MAV_PARAM_TYPE_REAL32:
                value = shortest_float32_decimal(value)
            try:
                self.store.set(name, value)
            except ParamError as exc:
                warnings.append(f"{where}: {exc}, kept {self._format_value(i, self.store.get(name))}")
        return warnings

    def save(self) -> None:
        """Write the store to `save_path` via a temporary file and an atomic rename."""
        if self.save_path is None:
            return
        path = self.save_path
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        data = format_params_file(self.store, self.system_id, self.component_id)
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)

    # -- handlers --------------------------------------------------------------------------------

    def _for_us(self, msg) -> bool:
        return (msg.target_system in (0, self.system_id)
                and msg.target_component in (0, self.component_id))

    def _on_request_list(self, msg) -> list:
        self._stream_next = 0 if self._names else None
        return []

    def _on_request_read(self, msg) -> list:
        index = msg.param_index
        if index >= 0:
            if index < len(self._names):
                return [self._value_msg(index)]
            return [self._error_msg(msg, "", index, PARAM_ERROR_DOES_NOT_EXIST)]
        name = decode_param_id(msg.param_id)
        i = self._index.get(name)
        if i is None:
            return [self._error_msg(msg, name, -1, PARAM_ERROR_DOES_NOT_EXIST)]
        return [self._value_msg(i)]

    def _on_set(self, msg) -> list:
        name = decode_param_id(msg.param_id)
        i = self._index.get(name)
        if i is None:
            return [self._error_msg(msg, name, -1, PARAM_ERROR_DOES_NOT_EXIST)]
        d = self._defs[i]
        want = _TYPE_OF[d.type]
        got = msg.param_type
        if got != want:
            return self._reject(msg, i, PARAM_ERROR_TYPE_MISMATCH,
                                f"type {_TYPE_NAMES.get(got, got)}, expected {_TYPE_NAMES[want]}")
        if want == MAV_PARAM_TYPE_INT32:
            value: float = wire_to_int32(msg.param_value)
        else:
            value = float(msg.param_value)
            if not math.isfinite(value):
                return self._reject(msg, i, PARAM_ERROR_VALUE_OUT_OF_RANGE, f"{value} not finite")
            value = shortest_float32_decimal(value)
        if not (d.min <= value <= d.max):
            return self._reject(msg, i, PARAM_ERROR_VALUE_OUT_OF_RANGE,
                                f"{value:g} outside [{d.min:g}, {d.max:g}]")
        try:
            new = self.store.set(name, value)
        except ParamError as exc:  # anything else the store refuses
            return self._reject(msg, i, PARAM_ERROR_VALUE_OUT_OF_RANGE, str(exc).removeprefix(f"{name}: "))
        out = []
        if self.on_change is not None:
            self.on_change(name, new)
        if self.save_path is not None:
            try:
                self.save()
            except OSError as exc:
                out.append(self._statustext(mavlink.MAV_SEVERITY_ERROR, f"param save failed: {exc.strerror or exc}"))
        return [self._value_msg(i), *out]

    def _reject(self, msg, i: int, error: int, why: str) -> list:
        name = self._names[i]
        return [self._error_msg(msg, name, -1, error), self._value_msg(i),
                self._statustext(mavlink.MAV_SEVERITY_WARNING, f"param {name}: {why}")]

    # -- message builders ------------------------------------------------------------------------

    def _format_value(self, i: int, value: float) -> str:
        return str(int(value)) if self._defs[i].type == "int32" else format_float32(value)

    def _value_msg(self, i: int):
        name = self._names[i]
        value = self.store.get(name)
        if self._defs[i].type == "int32":
            wire, ptype = int32_to_wire(int(value)), MAV_PARAM_TYPE_INT32
        else:
            wire, ptype = float(value), MAV_PARAM_TYPE_REAL32
        return mavlink.MAVLink_param_value_message(encode_param_id(name), wire, ptype, len(self._names), i)

    def _error_msg(self, req, name: str, index: int, error: int):
        return mavlink.MAVLink_param_error_message(
            req.get_srcSystem(), req.get_srcComponent(), encode_param_id(name[:PARAM_ID_LEN]), index, error)

    @staticmethod
    def _statustext(severity: int, text: str):
        raw = text.encode("ascii", "replace")[:_STATUSTEXT_LEN]
        return mavlink.MAVLink_statustext_message(severity, raw)
