"""Telemetry logs (.tlog), the format of QGroundControl, MAVProxy and pymavlink's tools.

A .tlog is a sequence of records, each an 8-byte **big-endian** unsigned count of microseconds since
the Unix epoch followed by one raw MAVLink frame (v1 or v2, signed or not). Like pymavlink, the writer
clears the low two bits of the timestamp; like MAVProxy, it uses them for the direction: 0 for a frame
received from the link, 3 (``LINK_SENT``) for a frame this ground station sent. pymavlink's readers
(`mavutil.mavlink_connection(path)`, `mavlogdump.py`) hand those bits back as ``msg._link``.

    with TlogWriter(path) as w:
        w.write(frame_bytes, sent=False)             # timestamp now
    for rec in read_tlog(path): rec.time_us, rec.sent, rec.msg
"""

from __future__ import annotations

import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from mavlink_dialect import Codec

LINK_RECEIVED = 0
LINK_SENT = 3
_TS = struct.Struct(">Q")
_MAGIC_V2, _MAGIC_V1 = 0xFD, 0xFE
# Plausible timestamps: 1990 .. 2200. Anything else is not a tlog (or a lost sync).
_MIN_US, _MAX_US = 631_152_000 * 10**6, 7_258_118_400 * 10**6
_MAX_GAP_US = 3 * 24 * 3600 * 10**6  # as pymavlink's scan_timestamp


class TlogError(ValueError):
    """Not a readable telemetry log."""


def frame_length(buf: bytes | bytearray, pos: int) -> int | None:
    """Length of the MAVLink frame starting at ``buf[pos]`` from its header, None if no magic byte there
    or the header is incomplete."""
    if pos >= len(buf):
        return None
    magic = buf[pos]
    if magic == _MAGIC_V2:
        if pos + 3 > len(buf):
            return None
        return 12 + buf[pos + 1] + (13 if buf[pos + 2] & 0x01 else 0)
    if magic == _MAGIC_V1:
        if pos + 2 > len(buf):
            return None
        return 8 + buf[pos + 1]
    return None


class TlogWriter:
    """Appends timestamped frames; flushes at most every ``flush_s`` so a crash leaves a usable log."""

    def __init__(self, path: str | Path, append: bool = False, flush_s: float = 0.5):
        self.path = Path(path)
        try:
            self._f = open(self.path, "ab" if append else "wb")
        except OSError as e:
            raise TlogError(f"cannot write {self.path}: {e.strerror or e}") from None
        self.flush_s = flush_s
        self._last_flush = time.monotonic()
        self.records = 0
        self.sent = 0

    def write(self, frame: bytes | bytearray, sent: bool = False, time_us: int | None = None) -> None:
        t = int(time.time() * 1e6) if time_us is None else int(time_us)
        self._f.write(_TS.pack((t & ~3) | (LINK_SENT if sent else LINK_RECEIVED)) + bytes(frame))
        self.records += 1
        self.sent += bool(sent)
        now = time.monotonic()
        if now - self._last_flush >= self.flush_s:
            self._f.flush()
            self._last_flush = now

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class TlogRecord:
    time_us: int  # with the direction bits cleared
    sent: bool  # written as sent by the recording ground station (link bits 3)
    msg: object  # the decoded pymavlink message


def _plausible(buf: bytes, pos: int, last_us: int | None) -> bool:
    if pos + 9 > len(buf):
        return False
    (t,) = _TS.unpack_from(buf, pos)
    if not _MIN_US <= t <= _MAX_US:
        return False
    if last_us is not None and abs(t - last_us) > _MAX_GAP_US:
        return False
    return buf[pos + 8] in (_MAGIC_V2, _MAGIC_V1)


def read_tlog(path: str | Path) -> Iterator[TlogRecord]:
    """Every decodable record of a .tlog in file order.

    Raises TlogError if the file cannot be read or does not start like a tlog. Frames with a bad CRC or
    an id outside the dialect are skipped; after garbage the reader resynchronises on the next plausible
    timestamp + magic byte (as pymavlink does).
    """
    path = Path(path)
    try:
        buf = path.read_bytes()
    except IsADirectoryError:
        raise TlogError(f"{path}: is a directory, not a telemetry log") from None
    except OSError as e:
        raise TlogError(f"cannot read {path}: {e.strerror or e}") from None
    if not buf:
        raise TlogError(f"{path}: empty file, not a telemetry log")
    if not _plausible(buf, 0, None):
        raise TlogError(f"{path}: not a MAVLink telemetry log (.tlog: 8-byte big-endian microsecond "
                        "timestamp + MAVLink frame per record)")
    codec = Codec(255, 190)
    pos, last_us, n = 0, None, len(buf)
    while pos + 9 <= n:
        if not _plausible(buf, pos, last_us):
            pos += 1
            continue
        (t,) = _TS.unpack_from(buf, pos)
        size = frame_length(buf, pos + 8)
        if size is None or pos + 8 + size > n:
            break  # truncated last record
        msgs = codec.parse(buf[pos + 8: pos + 8 + size], final=True)
        if not msgs:
            pos += 1  # not a frame after all: resync
            continue
        last_us = t
        for m in msgs:
            yield TlogRecord(t & ~3, (t & 3) == LINK_SENT, m)
        pos += 8 + size
