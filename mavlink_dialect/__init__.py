"""The project's MAVLink dialect (``aerial_manipulation.xml``, which includes common.xml) and a sans-IO codec.

``mavlink`` is the pymavlink module mavgen generates from the XML at build time (``pip install -e .`` or a wheel
build runs ``mavlink_dialect/generate.py`` from the hatch build hook; the file is not committed). It holds every
common.xml message plus ARM_JOINT_STATE (45000), END_EFFECTOR_STATE (45001), SET_END_EFFECTOR_POSITION_TARGET
(45002), SIM_GROUND_TRUTH (45003) and MAV_CMD_NAV_END_EFFECTOR_WAYPOINT (45080).

``STANDALONE_XML`` is the self-contained copy (no ``<include>``) to give MAVSDK's
``MavlinkDirect.load_custom_xml()``.
"""

from __future__ import annotations

import os

# Before anything imports pymavlink: mavutil picks MAVLink 1 or 2 dialect modules when it is imported.
os.environ["MAVLINK20"] = "1"

import hashlib  # noqa: E402
import importlib  # noqa: E402
import struct  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Callable  # noqa: E402

DIALECT_NAME = "aerial_manipulation"
DIALECT_XML = Path(__file__).resolve().parent / f"{DIALECT_NAME}.xml"
STANDALONE_XML = Path(__file__).resolve().parent / f"{DIALECT_NAME}_standalone.xml"

_HINT = "run `make setup` (pip install -e .) to generate the MAVLink dialect"

try:
    mavlink = importlib.import_module(f"{__name__}.{DIALECT_NAME}")
except ModuleNotFoundError as _exc:
    if _exc.name != f"{__name__}.{DIALECT_NAME}":
        raise
    _missing: ModuleNotFoundError | None = _exc
else:
    _missing = None

__all__ = ["DIALECT_NAME", "DIALECT_XML", "STANDALONE_XML", "Codec", "mavlink", "register_with_mavutil",
           "signing_timestamp", "REJECT_UNSIGNED", "REJECT_BAD_SIGNATURE", "REJECT_REPLAY"]


def __getattr__(name: str) -> Any:
    # Reached only when the generated module is missing (otherwise `mavlink` is a plain attribute). The package
    # itself still imports, so that `python -m mavlink_dialect.generate` can create the module.
    if name == "mavlink":
        raise ImportError(f"mavlink_dialect.{DIALECT_NAME} is missing: {_HINT}") from _missing
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _dialect() -> Any:
    if _missing is not None:
        raise ImportError(f"mavlink_dialect.{DIALECT_NAME} is missing: {_HINT}") from _missing
    return mavlink


def register_with_mavutil() -> None:
    """Make ``mavutil.mavlink_connection(..., dialect="aerial_manipulation")`` (and ``set_dialect``) use ``mavlink``.

    mavutil imports ``pymavlink.dialects.v20.<name>`` and then reads that attribute, so both the ``sys.modules``
    entry and the package attribute are set.
    """
    module = _dialect()
    import pymavlink.dialects.v20 as v20

    sys.modules[f"pymavlink.dialects.v20.{DIALECT_NAME}"] = module
    setattr(v20, DIALECT_NAME, module)


# MAVLink 2 signing time: 10 us units since 2015-01-01 00:00 UTC (the Unix time of that instant).
SIGNING_EPOCH_UNIX_S = 1_420_070_400
# Why a frame was refused on a link that checks signatures (the keys of `Codec.rejected`).
REJECT_UNSIGNED = "unsigned"
REJECT_BAD_SIGNATURE = "bad_signature"
REJECT_REPLAY = "replay"  # right key, but not newer than its stream's last frame, or a new stream > 1 min old


def signing_timestamp(unix_s: float) -> int:
    """The MAVLink 2 signing timestamp of a Unix time: 10 us units since 2015-01-01 00:00 UTC."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


_MAGIC = re.compile(b"[\xfd\xfe]")
_MAGIC_V2 = 0xFD
_MAGIC_V1 = 0xFE
_IFLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13


class Codec:
    """pymavlink's generated MAVLink object used without a file: pack messages to bytes, parse bytes to messages.

    ``pack`` frames with MAVLink 2 (trailing zero bytes of the payload truncated, as pymavlink does) and advances
    the sequence number. ``parse`` is streaming: a partial frame is kept until the next call. It returns only
    messages whose CRC (with CRC_EXTRA) checked; it never raises.

    Resynchronisation differs from pymavlink's own ``parse_buffer`` (even with ``robust_parsing``): pymavlink
    drops a rejected frame's whole claimed length, so a truncated frame, a bad-CRC frame or a stray 0xFD in
    garbage swallows the valid frames that follow it, and it returns frames with an id outside the dialect as
    ``MAVLink_unknown`` without any CRC check. Here a rejected candidate frame costs one byte: the scan resumes at
    the next magic byte (0xFD/0xFE) after its start, so the next valid frame always decodes. Frames the dialect
    cannot check (unknown message id, unknown incompatibility flags) are rejected the same way.

    ``bad_frames`` counts the stretches of discarded bytes (garbage, bad-CRC and truncated frames; one stretch
    ends at the next good frame), ``stats()["bad_bytes"]`` their bytes. A stray magic byte near the end of the
    buffer is held until enough bytes arrive to disprove it (at most 280), which delays the frames behind it;
    pass ``final=True`` when the bytes end a datagram (UDP: no frame continues into the next one) to settle it
    at once.

    Signing (MAVLink 2, pymavlink's ``MAVLinkSigning``): after ``enable_signing(state, link_id, ...)`` every frame
    packed is signed (pymavlink's ``sign_packet``, with this codec's link id) and every frame parsed must be
    signed with ``state.secret_key`` and newer than the last one of its (link id, system, component) stream
    (pymavlink's ``check_signature``: a new stream may be at most 1 minute behind ``state.timestamp``). Frames
    that fail are dropped whole and counted in ``rejected`` by reason (REJECT_UNSIGNED, REJECT_BAD_SIGNATURE,
    REJECT_REPLAY), except those ``allow_unsigned(msg_id)`` lets through (decoded with ``_signed`` False).
    Verified frames have ``_signed`` True. Several codecs may share one ``state`` (one key, one timestamp, one
    table of streams: a frame accepted on one link cannot be replayed on another). The signature is checked
    before pymavlink's timestamp bookkeeping runs: pymavlink records a stream's timestamp before it compares
    the signature, so a forged frame with a far-future timestamp would otherwise lock the real sender's
    stream out. Without signing none of this runs (the unsigned fast paths are unchanged).
    """

    def __init__(self, system_id: int, component_id: int) -> None:
        module = _dialect()
        self.mav = module.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self._unknown_type = module.MAVLink_unknown
        # Message ids the owner never reads: their frames are CRC-checked and skipped, not decoded.
        self.ignore_ids: frozenset[int] = frozenset()
        self.ignored = 0
        self._buf = bytearray()
        self._in_bad_run = False
        self.bad_frames = 0
        self.bad_bytes = 0
        self.unknown_ids = 0
        self.packets_sent = 0
        self.bytes_sent = 0
        self.packets_received = 0
        self.bytes_received = 0
        self._signing = None  # the shared MAVLinkSigning while signing is on
        self._link_id = 0
        self._allow_unsigned: Callable[[int], bool] | None = None
        self._on_reject: Callable[[str, int, int, int], None] | None = None
        self._reader = None  # a key-less MAVLink object: decodes frames whose signature was already judged
        self.rejected = {REJECT_UNSIGNED: 0, REJECT_BAD_SIGNATURE: 0, REJECT_REPLAY: 0}
        self.signed_accepted = 0
        self.unsigned_accepted = 0  # let through by allow_unsigned while signing is on

    # -- signing -------------------------------------------------------------------------------
    def enable_signing(self, state: Any, link_id: int = 0, allow_unsigned: Callable[[int], bool] | None = None,
                       on_reject: Callable[[str, int, int, int], None] | None = None) -> None:
        """Sign and check with ``state`` (a pymavlink ``MAVLinkSigning`` with a 32-byte ``secret_key``).

        ``allow_unsigned(msg_id)``: accept this message although unsigned, wrongly signed or replayed.
        ``on_reject(reason, msg_id, src_system, src_component)``: called for every frame dropped.
        """
        key = state.secret_key
        if not isinstance(key, (bytes, bytearray)) or len(key) != 32:
            raise ValueError("a MAVLink 2 signing key is 32 bytes")
        if not 0 <= int(link_id) <= 255:
            raise ValueError(f"link id {link_id} outside 0..255")
        state.sign_outgoing = True
        self._signing = state
        self._link_id = int(link_id)
        self._allow_unsigned = allow_unsigned
        self._on_reject = on_reject
        self.mav.signing = state
        if self._reader is None:
            self._reader = _dialect().MAVLink(None)
            self._reader.robust_parsing = True

    def disable_signing(self) -> None:
        """Back to unsigned frames both ways (the shared state itself is left to its owner)."""
        self._signing = None
        self._allow_unsigned = None
        self._on_reject = None
        self.mav.signing = _dialect().MAVLinkSigning()

    @property
    def signing(self) -> bool:
        return self._signing is not None

    @property
    def system_id(self) -> int:
        return self.mav.srcSystem

    @property
    def component_id(self) -> int:
        return self.mav.srcComponent

    def pack(self, msg: Any) -> bytes:
        """One MAVLink 2 frame of ``msg`` (a generated ``MAVLink_*_message``) from this system/component."""
        mav = self.mav
        if self._signing is not None:
            self._signing.link_id = self._link_id  # one shared state, one link id per codec
            data = msg.pack(mav)
        else:
            framer = _framers.get(msg.__class__, _NOT_FAST)
            if framer is _NOT_FAST:
                framer = _framer(msg.__class__)
            if framer is not None and not mav.signing.sign_outgoing:
                data = framer(msg, mav.seq, mav.srcSystem, mav.srcComponent)
            else:
                data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self.packets_sent += 1
        self.bytes_sent += len(data)
        return data

    def parse(self, data: bytes, final: bool = False) -> list:
        """Decoded messages completed by ``data``, in order; partial frames wait for the next call.

        ``final=True``: no frame continues past ``data`` (end of a datagram), so an incomplete frame at the end is
        discarded (as bad) rather than kept.
        """
        buf = self._buf
        buf += data
        self.bytes_received += len(data)
        out: list = []
        pos = 0
        end = len(buf)
        while pos < end:
            magic = buf[pos]
            if magic != _MAGIC_V2 and magic != _MAGIC_V1:
                found = _MAGIC.search(buf, pos)
                nxt = found.start() if found is not None else end
                self._discard(nxt - pos)
                pos = nxt
                continue
            if magic == _MAGIC_V2:
                if end - pos < 3:  # magic, length, incompat_flags
                    if final:
                        self._discard(1)
                        pos += 1
                        continue
                    break
                flags = buf[pos + 2]
                if flags & ~_IFLAG_SIGNED:
                    self._discard(1)
                    pos += 1
                    continue
                size = 10 + buf[pos + 1] + 2 + (_SIGNATURE_LEN if flags & _IFLAG_SIGNED else 0)
            else:
                if end - pos < 2:
                    if final:
                        self._discard(1)
                        pos += 1
                        continue
                    break
                size = 6 + buf[pos + 1] + 2
            if end - pos < size:
                if final:
                    self._discard(1)
                    pos += 1
                    continue
                break
            if magic == _MAGIC_V2 and self.ignore_ids:
                mid = buf[pos + 7] | (buf[pos + 8] << 8) | (buf[pos + 9] << 16)
                if mid in self.ignore_ids and self._checks(buf, pos, size, mid):
                    self._in_bad_run = False
                    self.ignored += 1
                    pos += size
                    continue
            msg = self._decode(buf[pos : pos + size])
            if msg is None:
                self._discard(1)
                pos += 1
                continue
            if msg is _REJECTED:  # a well-formed frame refused by the signing check: skip it whole
                self._in_bad_run = False
                pos += size
                continue
            self._in_bad_run = False
            self.packets_received += 1
            out.append(msg)
            pos += size
        del buf[:pos]
        return out

    def _checks(self, buf: bytearray, pos: int, size: int, msg_id: int) -> bool:
        """CRC of an unsigned MAVLink 2 frame of a known id, without decoding it."""
        lay = _layout(msg_id)
        if not lay or buf[pos + 2] & _IFLAG_SIGNED:
            return False
        crc = buf[pos + size - 2] | (buf[pos + size - 1] << 8)
        return crc == _crc16(bytes(buf[pos + 1 : pos + size - 2]), lay[1])

    def _decode(self, frame: bytearray) -> Any:
        if self._signing is not None:
            return self._decode_signed(frame)
        if frame[0] == _MAGIC_V2 and not frame[2] & _IFLAG_SIGNED and self.mav.signing.secret_key is None:
            fast = _fast_decode(frame)
            if fast is not _NOT_FAST:
                return fast
        try:
            msg = self.mav.decode(frame)
        except Exception:  # MAVError (CRC, length, signature) or anything a hostile frame provokes
            return None
        if isinstance(msg, self._unknown_type):  # no CRC_EXTRA for it: cannot be checked
            self.unknown_ids += 1
            return None
        return msg

    def _decode_signed(self, frame: bytearray) -> Any:
        """The message of a frame on a signing link, _REJECTED if its signature does not pass, None if the frame
        itself is bad (CRC, length, unknown id)."""
        v2 = frame[0] == _MAGIC_V2
        signed = v2 and frame[2] & _IFLAG_SIGNED
        if v2:
            msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
            src_system, src_component = frame[5], frame[6]
        else:
            msg_id, src_system, src_component = frame[5], frame[3], frame[4]
        msgtype = mavlink.mavlink_map.get(msg_id)
        if msgtype is None:
            self.unknown_ids += 1
            return None
        end = len(frame) - (_SIGNATURE_LEN if signed else 0)
        if frame[end - 2] | (frame[end - 1] << 8) != _crc16(bytes(frame[1:end - 2]), msgtype.crc_extra):
            return None  # noise, not an attempt: handled as any bad frame
        state = self._signing
        reason = None
        if not signed:
            reason = REJECT_UNSIGNED
        elif hashlib.sha256(state.secret_key + bytes(frame[:-6])).digest()[:6] != frame[-6:]:
            reason = REJECT_BAD_SIGNATURE
        elif not self.mav.check_signature(frame, src_system, src_component):
            reason = REJECT_REPLAY
        if reason is not None:
            allow = self._allow_unsigned
            if allow is None or not allow(msg_id):
                self.rejected[reason] += 1
                if self._on_reject is not None:
                    self._on_reject(reason, msg_id, src_system, src_component)
                return _REJECTED
        try:
            msg = self._reader.decode(frame)
        except Exception:
            return None
        if reason is None:
            msg._signed = True
            msg._link_id = frame[-13]
            self.signed_accepted += 1
        else:
            msg._signed = False
            self.unsigned_accepted += 1
        return msg

    def _discard(self, count: int) -> None:
        if count <= 0:
            return
        if not self._in_bad_run:
            self._in_bad_run = True
            self.bad_frames += 1
        self.bad_bytes += count

    def stats(self) -> dict:
        return {
            "packets_sent": self.packets_sent,
            "bytes_sent": self.bytes_sent,
            "packets_received": self.packets_received,
            "bytes_received": self.bytes_received,
            "bad_frames": self.bad_frames,
            "bad_bytes": self.bad_bytes,
            "unknown_ids": self.unknown_ids,
            "ignored": self.ignored,
            "pending_bytes": len(self._buf),
            "signed_accepted": self.signed_accepted,
            "unsigned_accepted": self.unsigned_accepted,
            **{f"rejected_{k}": n for k, n in self.rejected.items()},
        }


# -- fast paths -------------------------------------------------------------------------------------
# pymavlink's MAVLink.decode and MAVLink_message._pack are generic: they re-derive each message's
# field layout (orders, array slices) and rebuild header objects on every call, which dominates
# the cost of the lockstep link (thousands of frames per second each way). The fast paths below do
# the same work with each message type's layout compiled once from the generated tables
# (`orders`, `lengths`, `ordered_fieldnames`, `unpacker`, `crc_extra`) and build the same
# generated message objects; an unsigned frame is packed by one function per type (`_framer`), the
# ground links' telemetry included. Signed frames, MAVLink 1, unknown ids and messages with char arrays
# go through pymavlink. tests/mavlink_dialect checks both paths agree, byte for byte and field for
# field, on every message type.

_NOT_FAST = object()
_REJECTED = object()
_layouts: dict = {}
_framers: dict = {}
_HEADER_V2 = struct.Struct("<BBBBBBHB")  # len, incompat, compat, seq, sysid, compid, msgid (24 bit)
_CRC = struct.Struct("<H")


_EXTRA_BYTES = [bytes((i,)) for i in range(256)]


def frame_crc(body, extra: bytes) -> int:
    """MAVLink's CRC of `body` (a frame after its magic byte, up to its CRC) and the message's
    CRC_EXTRA as one byte `extra`: the C mcrf4xx continued over it (no concatenated copy)."""
    m = mavlink
    if m.mcrf4xx is not None:
        return m.mcrf4xx(extra, m.mcrf4xx(body, 0xFFFF))
    return m.x25crc(bytearray(body) + bytearray(extra)).crc


def _crc16(body: bytes, crc_extra: int) -> int:
    return frame_crc(body, _EXTRA_BYTES[crc_extra])


def _layout(msg_id: int):
    lay = _layouts.get(msg_id)
    if lay is None:
        msgtype = mavlink.mavlink_map.get(msg_id)
        if msgtype is None or b"c" in bytes(msgtype.native_format):
            lay = False
        else:
            lengths = msgtype.lengths
            starts = [sum(lengths[:i]) for i in range(len(lengths))]
            plan = tuple((starts[o], lengths[o]) for o in msgtype.orders)  # per constructor argument
            lay = (msgtype, msgtype.crc_extra, msgtype.unpacker, msgtype.unpacker.size, plan,
                   any(L != 1 for L in lengths))
        _layouts[msg_id] = lay
    return lay


def _fast_decode(frame: bytearray):
    """The generated message object for a complete unsigned MAVLink 2 frame; None for a bad CRC,
    length or payload; _NOT_FAST to let pymavlink decide."""
    mlen = frame[1]
    if len(frame) != mlen + 12:
        return None
    msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    lay = _layout(msg_id)
    if not lay:
        return _NOT_FAST
    msgtype, crc_extra, unpacker, csize, plan, has_arrays = lay
    crc = frame[-2] | (frame[-1] << 8)
    if crc != _crc16(bytes(frame[1:-2]), crc_extra):
        return None
    payload = frame[10:-2]
    if len(payload) < csize:
        payload = payload + bytes(csize - len(payload))
    elif len(payload) > csize:
        payload = payload[:csize]
    t = unpacker.unpack(payload)
    if has_arrays:
        args = [t[a] if L == 1 else list(t[a:a + L]) for a, L in plan]
    else:
        args = [t[a] for a, _ in plan]
    try:
        msg = msgtype(*args)
    except Exception:
        return None
    msg._signed = False
    msg._msgbuf = frame
    msg._payload = frame[6:-2]
    msg._crc = crc
    msg._header = mavlink.MAVLink_header(msg_id, frame[2], frame[3], mlen, frame[4], frame[5], frame[6])
    return msg


def _framer(msgtype):
    """The unsigned MAVLink 2 frame of a `msgtype` message, as one function compiled from the
    generated tables: `framer(msg, seq, sysid, compid) -> bytes`, the fields read in wire order,
    trailing zero bytes of the payload dropped (at least one byte stays, as pymavlink keeps it).
    None for types with char fields (pymavlink packs those)."""
    fn = None
    if b"c" not in bytes(msgtype.native_format):
        args = []
        for name, length in zip(msgtype.ordered_fieldnames, msgtype.lengths):
            if length == 1:
                args.append(f"m.{name}")
            else:
                args.extend(f"m.{name}[{i}]" for i in range(length))
        msg_id = msgtype.id
        src = (f"def framer(m, seq, sysid, compid, _p=_s.pack, _h=_h, _c=_c, _crc=_crc, _x=_x):\n"
               f"    payload = _p({', '.join(args)}).rstrip(b'\\0') or b'\\0'\n"
               f"    body = _h(len(payload), 0, 0, seq, sysid, compid, {msg_id & 0xFFFF}, {msg_id >> 16}) + payload\n"
               f"    return b'\\xfd' + body + _c(_crc(body, _x))\n")
        ns = {"_s": msgtype.unpacker, "_h": _HEADER_V2.pack, "_c": _CRC.pack, "_crc": frame_crc,
              "_x": _EXTRA_BYTES[msgtype.crc_extra]}
        exec(src, ns)  # noqa: S102 - the source is built from the generated field tables only
        fn = ns["framer"]
    _framers[msgtype] = fn
    return fn
