"""Fixed-layout frames for the simulator link: the messages exchanged every lockstep step packed
from field values and parsed to light tuples, beside a `Codec` that handles everything else.

The simulator link carries a few message types thousands of times per second each way (HIL_SENSOR,
HIL_ACTUATOR_CONTROLS, ARM_JOINT_STATE, ODOMETRY, SIM_GROUND_TRUTH...). Building pymavlink's
message objects for them is most of the link's cost. `SimFrames` packs those from their field
values and parses them into a named tuple per type whose attributes are the pymavlink message's
field names and which answers `get_msgId()`, `get_type()`, `get_srcSystem()` and
`get_srcComponent()` like one, so the code that reads messages reads both alike.

The wire format is the `Codec`'s, byte for byte: MAVLink 2, unsigned, trailing zero bytes of
the payload dropped, the Codec's sequence counter and ids (tests/mavlink_dialect check the two
produce identical frames and fields). Whenever the Codec would do something else (it signs its
frames, or checks signatures on what it receives), or the bytes are not a complete unsigned
MAVLink 2 frame of a fast type with a good CRC, the Codec does the work: it also keeps its
partial frames and its resynchronisation after garbage, so the robustness is the Codec's; while
it holds a partial frame, every byte goes to it.
"""

from __future__ import annotations

import keyword
import struct
from collections import namedtuple
from typing import Any, Callable, Iterable

from mavlink_dialect import Codec, frame_crc, mavlink

_HEADER = struct.Struct("<BBBBBBHB")  # len, incompat, compat, seq, sysid, compid, msgid (24 bit)
_CRC = struct.Struct("<H")
_MAGIC_V2 = 0xFD


class _Layout:
    """One message type: its payload struct, and functions from declared field order to the wire
    order and back, compiled once from pymavlink's generated tables."""

    def __init__(self, msg_id: int):
        msgtype = mavlink.mavlink_map[msg_id]
        if b"c" in bytes(msgtype.native_format):
            raise ValueError(f"{msgtype.msgname}: char fields are not supported by SimFrames")
        self.msg_id = msg_id
        self.name = msgtype.msgname
        self.crc_extra = msgtype.crc_extra
        self.extra = bytes((msgtype.crc_extra,))
        self.struct = msgtype.unpacker
        self.size = msgtype.unpacker.size
        names = list(msgtype.fieldnames)
        lengths = msgtype.lengths  # per wire-ordered field
        starts = [sum(lengths[:i]) for i in range(len(lengths))]
        wire_of = msgtype.orders  # declared field k is wire field wire_of[k]
        declared_of = {w: k for k, w in enumerate(wire_of)}
        args = [n if not keyword.iskeyword(n) else f"{n}_" for n in names]
        # SimFrames.packer's parameters (the declared fields) and its payload's struct arguments
        # (the same fields in wire order, arrays spread)
        spread = []
        for w in range(len(lengths)):
            a = args[declared_of[w]]
            spread.append(a if lengths[w] == 1 else f"*{a}")
        self.params, self.spread = ", ".join(args), ", ".join(spread)
        # unpack(payload tuple) -> declared fields (arrays as tuples)
        parts = []
        for k in range(len(names)):
            w = wire_of[k]
            parts.append(f"t[{starts[w]}]" if lengths[w] == 1 else f"t[{starts[w]}:{starts[w] + lengths[w]}]")
        src = f"def fields(t):\n    return ({', '.join(parts)},)\n"
        # make(payload tuple, sysid, compid) -> the message tuple, built without namedtuple's
        # keyword-handling constructor (tuple.__new__ directly: this runs thousands of times a second)
        src += f"def make(t, s, c):\n    return _new(_M, ({', '.join(parts)}, s, c))\n"
        ns: dict[str, Any] = {"_new": tuple.__new__}
        # the sender's ids ride along as two trailing fields (a tuple subclass has no other room)
        base = namedtuple(self.name.title().replace("_", ""), [*args, "src_system_", "src_component_"])  # noqa: PYI024
        msg_id_, name_ = msg_id, self.name

        class Message(base):
            __slots__ = ()

            def get_msgId(self) -> int:  # noqa: N802 - pymavlink's names
                return msg_id_

            def get_type(self) -> str:
                return name_

            def get_srcSystem(self) -> int:  # noqa: N802
                return self[-2]

            def get_srcComponent(self) -> int:  # noqa: N802
                return self[-1]

        Message.__name__ = base.__name__
        self.message = Message
        ns["_M"] = Message
        exec(src, ns)  # noqa: S102 - the source is built from the generated field tables only
        self.fields: Callable[[tuple], tuple] = ns["fields"]
        self.make: Callable[[tuple, int, int], tuple] = ns["make"]
        # zero bytes that restore a payload MAVLink 2 truncated to `n` bytes
        self.padding = [bytes(self.size - n) for n in range(self.size + 1)]


class SimFrames:
    """Fast frames of `ids` over `codec` (module docstring)."""

    def __init__(self, codec: Codec, ids: Iterable[int]):
        self.codec = codec
        self._layouts = {i: _Layout(i) for i in ids}
        self._buf = bytearray()
        self._codec_holds = False  # the Codec may keep a partial frame from our last hand-over
        self.fast_packed = 0
        self.fast_parsed = 0

    def packer(self, msg_id: int) -> Callable[..., bytes]:
        """A function of the message's fields (pymavlink's names and order, by position or by name)
        returning its frame: payload, header and CRC in that one function (compiled from the layout:
        no forwarding of *args/**kwargs to a payload packer, every frame of every step)."""
        lay = self._layouts[msg_id]
        ns: dict[str, Any] = {"_p": lay.struct.pack, "_mav": self.codec.mav, "_codec": self.codec, "_frames": self,
                              "_cls": mavlink.mavlink_map[msg_id], "_header": _HEADER.pack, "_crc_pack": _CRC.pack,
                              "_crc": frame_crc, "_extra": lay.extra}
        src = (f"def pack({lay.params}):\n"
               "    mav = _mav\n"
               "    if mav.signing.sign_outgoing:  # the Codec signs: let it build the frame\n"
               f"        return _codec.pack(_cls({lay.params}))\n"
               f"    payload = _p({lay.spread}).rstrip(b'\\0') or b'\\0'  # MAVLink 2 drops trailing zeros\n"
               "    seq = mav.seq\n"
               f"    body = _header(len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent, {msg_id & 0xFFFF}, "
               f"{msg_id >> 16}) + payload\n"
               "    frame = b'\\xfd' + body + _crc_pack(_crc(body, _extra))\n"
               "    mav.seq = (seq + 1) % 256\n"
               "    _codec.packets_sent += 1\n"
               "    _codec.bytes_sent += len(frame)\n"
               "    _frames.fast_packed += 1\n"
               "    return frame\n")
        exec(src, ns)  # noqa: S102 - the source is built from the generated field tables only
        return ns["pack"]

    def parse(self, data: bytes) -> list:
        """Messages completed by `data`, in order: fast types as their named tuples, the rest as
        the Codec returns them."""
        codec = self.codec
        if getattr(codec, "signing", False):  # a signing link checks every frame: all of it is the Codec's
            return self._to_codec(data)
        if self._codec_holds:
            if codec.stats()["pending_bytes"]:
                return self._to_codec(data)
            self._codec_holds = False
        buf = self._buf
        if buf:  # the start of a fast frame held from the last call
            buf += data
            data = bytes(buf)
            del buf[:]
        out: list = []
        pos, end = 0, len(data)
        layouts = self._layouts
        ignore = codec.ignore_ids
        crc16 = frame_crc
        while pos < end:
            if data[pos] != _MAGIC_V2 or (end - pos >= 3 and data[pos + 2] != 0):
                break  # not an unsigned MAVLink 2 frame: the Codec's
            if end - pos < 10:
                break  # header incomplete: wait (below)
            lay = layouts.get(data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16))
            if lay is None:
                break
            mlen = data[pos + 1]
            crc_at = pos + mlen + 10
            if end < crc_at + 2:
                break
            if data[crc_at] | (data[crc_at + 1] << 8) != crc16(data[pos + 1 : crc_at], lay.extra):
                break
            codec.packets_received += 1
            codec.bytes_received += mlen + 12
            if lay.msg_id in ignore:
                codec.ignored += 1
            else:
                t = lay.struct.unpack_from(data, pos + 10) if mlen >= lay.size else \
                    lay.struct.unpack(data[pos + 10 : crc_at] + lay.padding[mlen])
                out.append(lay.make(t, data[pos + 5], data[pos + 6]))
                self.fast_parsed += 1
            pos = crc_at + 2
        if pos == end:
            return out
        rest = data[pos:]
        if rest[0] == _MAGIC_V2 and len(rest) < 280 and self._may_be_partial_fast(rest):
            buf += rest  # the start of a fast frame: wait for the rest of it
            return out
        return out + self._to_codec(rest)

    def _to_codec(self, data: bytes) -> list:
        self._codec_holds = True
        return self.codec.parse(data)

    def _may_be_partial_fast(self, rest: bytes) -> bool:
        """An unsigned frame of a fast type whose bytes have not all arrived yet."""
        if len(rest) >= 3 and rest[2] != 0:
            return False
        if len(rest) >= 10:
            msg_id = rest[7] | (rest[8] << 8) | (rest[9] << 16)
            return msg_id in self._layouts and len(rest) < rest[1] + 12
        return True
