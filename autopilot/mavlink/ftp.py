"""MAVLink FTP (FILE_TRANSFER_PROTOCOL), served as PX4's mavlink_ftp. Sans-IO.

    ftp = FtpServer({"log": ulog_folder}, system_id, component_id)   # one per ground link
    replies = ftp.handle(msg, now_us)       # the ACK / NAK of each request
    out = ftp.poll(now_us)                  # a burst read's data, `per_poll` messages at a time

The payload is PX4's header (seq_number u16, session u8, opcode u8, size u8, req_opcode u8,
burst_complete u8, padding u8, offset u32) and up to 239 data bytes. Opcodes: 0 none, 1 terminate
session, 2 reset sessions, 3 list directory, 4 open read-only, 5 read, 6 create, 7 write, 8 remove
file, 9 create directory, 10 remove directory, 11 open write-only, 12 truncate, 13 rename,
14 CRC32, 15 burst read; replies 128 ACK and 129 NAK with the error in data[0] (1 fail, 2 fail
with errno in data[1], 3 invalid size, 4 invalid session, 5 no sessions available, 6 EOF,
7 unknown command, 8 file exists, 9 file protected, 10 file not found).

PX4's behaviour, kept here: one session (0) at a time; a reply has seq_number + 1 and carries the
request's opcode in req_opcode; a request with the sequence number just answered (the reply was
lost) gets the same reply again (here only if it also has the same sender and opcode: a new
client starting again at sequence 0 must not get an old reply); a list reply packs "F<name>\\t<size>\\0", "D<name>\\0" and "S\\0"
entries from `offset` and NAKs EOF past the last entry; a read at or past the end NAKs EOF; a
burst read streams the file from `offset` to its end in 239-byte ACKs and ends with a NAK EOF (as
PX4 on a link with room, such as UDP); a session unused for 10 s is closed.

The file system is a tree of mounts: "/" lists the mounted folders (PX4 SITL's root holds the
`log` folder of the ULogs); paths are resolved inside a mount and may not leave it ("..").
Reading works anywhere in a mount; writing too, as in PX4's storage (create, write, remove,
mkdir, rmdir, truncate, rename). The root itself is read-only (NAK 9, file protected).
"""

from __future__ import annotations

import errno
import os
import struct
import zlib
from pathlib import Path

from mavlink_dialect import mavlink as M

HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_LEN = 251
DATA_LEN = PAYLOAD_LEN - HEADER.size  # 239

NONE, TERMINATE, RESET, LIST, OPEN_RO, READ, CREATE, WRITE, REMOVE, MKDIR, RMDIR, OPEN_WO, TRUNCATE, RENAME, \
    CRC32, BURST = range(16)
ACK, NAK = 128, 129
ERR_FAIL, ERR_ERRNO, ERR_SIZE, ERR_SESSION, ERR_NO_SESSIONS, ERR_EOF, ERR_UNKNOWN, ERR_EXISTS, ERR_PROTECTED, \
    ERR_NOT_FOUND = range(1, 11)
SESSION_TIMEOUT_US = 10_000_000


class FtpError(Exception):
    def __init__(self, code: int, err: int = 0):
        super().__init__(code, err)
        self.code, self.errno = code, err


class FtpServer:
    def __init__(self, mounts: dict[str, Path], system_id: int = 1, component_id: int = 1, per_poll: int = 32):
        self.mounts = {k: Path(v) for k, v in mounts.items() if v is not None}
        self.system_id, self.component_id = system_id, component_id
        self.per_poll = per_poll
        self._file = None  # the session's file object
        self._size = 0
        self._writable = False
        self._used_us = 0
        self._last: tuple[int, object] | None = None  # (request seq, reply) for lost replies
        self._burst: dict | None = None

    # -- paths ---------------------------------------------------------------------------------
    def _resolve(self, path: str) -> Path | None:
        """The real path of a request's path, or None for the virtual root. Raises FtpError."""
        parts = [p for p in path.replace("\\", "/").split("/") if p not in ("", ".")]
        if not parts:
            return None
        base = self.mounts.get(parts[0])
        if base is None or ".." in parts:
            raise FtpError(ERR_NOT_FOUND, errno.ENOENT)
        real = base.joinpath(*parts[1:])
        return real

    def _writable_path(self, path: str) -> Path:
        """A path inside a mount (never the root or a mount itself), for the writing opcodes."""
        parts = [p for p in path.replace("\\", "/").split("/") if p not in ("", ".")]
        if len(parts) < 2 or (parts[0] not in self.mounts and ".." not in parts):
            raise FtpError(ERR_PROTECTED, errno.EROFS)  # the root and the mounts themselves
        return self._resolve(path)

    # -- protocol ------------------------------------------------------------------------------
    def handle(self, msg, now_us: int) -> list:
        if msg.get_msgId() != M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            return []
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, self.component_id):
            return []
        raw = bytes(msg.payload)
        if len(raw) < HEADER.size:
            raw = raw + bytes(HEADER.size - len(raw))
        seq, session, opcode, size, _req, _burst, _pad, offset = HEADER.unpack_from(raw)
        data = raw[HEADER.size:HEADER.size + min(size, DATA_LEN)]
        target = (msg.get_srcSystem(), msg.get_srcComponent())
        key = (target, seq, opcode)
        if self._last is not None and self._last[0] == key:
            return [self._last[1]]  # our reply was lost: the same reply again
        self._expire(now_us)
        self._used_us = now_us
        try:
            if size > DATA_LEN:
                raise FtpError(ERR_SIZE)
            out_data, out_session, out_size_offset = self._execute(opcode, session, offset, data, size, target, seq)
            reply = self._reply(target, seq + 1, out_session, ACK, opcode, out_data, offset if out_size_offset is None
                                else out_size_offset)
            if opcode == BURST:
                return []  # the data and its ACKs come from poll()
        except FtpError as e:
            body = bytes((e.code,)) + (bytes((e.errno & 0xFF,)) if e.code == ERR_ERRNO else b"")
            reply = self._reply(target, seq + 1, session, NAK, opcode, body, offset)
        self._last = (key, reply)
        return [reply]

    def _reply(self, target, seq: int, session: int, opcode: int, req: int, data: bytes, offset: int,
               burst_complete: int = 0):
        payload = HEADER.pack(seq & 0xFFFF, session, opcode, len(data), req, burst_complete, 0, offset & 0xFFFFFFFF)
        payload += data + bytes(PAYLOAD_LEN - len(payload) - len(data))
        return M.MAVLink_file_transfer_protocol_message(target_network=0, target_system=target[0],
                                                        target_component=target[1], payload=list(payload))

    def _expire(self, now_us: int) -> None:
        if self._file is not None and now_us - self._used_us > SESSION_TIMEOUT_US:
            self._close()

    def _close(self) -> None:
        if self._file is not None:
            self._file.close()
        self._file = None
        self._burst = None

    def _session(self, session: int):
        if session != 0 or self._file is None:
            raise FtpError(ERR_SESSION)
        return self._file

    def _execute(self, op: int, session: int, offset: int, data: bytes, size: int, target, seq: int):
        """(reply data, reply session, reply offset or None to echo the request's)."""
        path = data.split(b"\0", 1)[0].decode("utf-8", "replace")
        if op == NONE:
            return b"", session, None
        if op == TERMINATE:
            self._session(session)
            self._close()
            return b"", session, None
        if op == RESET:
            self._close()
            return b"", session, None
        if op == LIST:
            return self._list(path, offset), session, None
        if op in (OPEN_RO, OPEN_WO, CREATE):
            if self._file is not None:
                raise FtpError(ERR_NO_SESSIONS)
            if op == OPEN_RO:
                real = self._resolve(path)
                if real is None or not real.is_file():
                    raise FtpError(ERR_NOT_FOUND if real is None or not real.exists() else ERR_ERRNO,
                                   errno.ENOENT if real is None or not real.exists() else errno.EISDIR)
                f = self._open(real, "rb")
                self._writable = False
            else:
                real = self._writable_path(path)
                f = self._open(real, "wb" if op == CREATE else ("r+b" if real.exists() else "wb"))
                self._writable = True
            self._file = f
            self._size = os.fstat(f.fileno()).st_size
            return struct.pack("<I", self._size), 0, None
        if op == READ:
            f = self._session(session)
            if offset >= self._size:
                raise FtpError(ERR_EOF)
            f.seek(offset)
            return f.read(DATA_LEN), session, None
        if op == BURST:
            self._session(session)
            self._burst = {"offset": offset, "seq": seq + 1, "target": target}
            return b"", session, None
        if op == WRITE:
            f = self._session(session)
            if not self._writable:
                raise FtpError(ERR_ERRNO, errno.EBADF)
            f.seek(offset)
            f.write(data)
            f.flush()
            self._size = max(self._size, offset + len(data))
            return struct.pack("<I", len(data)), session, None
        if op == REMOVE:
            real = self._writable_path(path)
            self._os(os.unlink, real)
            return b"", session, None
        if op == MKDIR:
            self._os(os.mkdir, self._writable_path(path))
            return b"", session, None
        if op == RMDIR:
            self._os(os.rmdir, self._writable_path(path))
            return b"", session, None
        if op == TRUNCATE:
            self._os(os.truncate, self._writable_path(path), offset)
            return b"", session, None
        if op == RENAME:
            names = data[:size].split(b"\0")
            if len(names) < 2 or not names[1]:
                raise FtpError(ERR_ERRNO, errno.EINVAL)
            src = self._writable_path(names[0].decode("utf-8", "replace"))
            dst = self._writable_path(names[1].decode("utf-8", "replace"))
            self._os(os.rename, src, dst)
            return b"", session, None
        if op == CRC32:
            real = self._resolve(path)
            if real is None or not real.is_file():
                raise FtpError(ERR_NOT_FOUND, errno.ENOENT)
            crc = 0
            with self._open(real, "rb") as f:
                while chunk := f.read(65536):
                    crc = zlib.crc32(chunk, crc)
            return struct.pack("<I", crc & 0xFFFFFFFF), session, None
        raise FtpError(ERR_UNKNOWN)

    @staticmethod
    def _open(real: Path, mode: str):
        try:
            return open(real, mode)
        except FileNotFoundError:
            raise FtpError(ERR_NOT_FOUND, errno.ENOENT) from None
        except OSError as e:
            raise FtpError(ERR_EXISTS if e.errno == errno.EEXIST else ERR_ERRNO, e.errno or errno.EIO) from None

    @staticmethod
    def _os(fn, *args) -> None:
        try:
            fn(*args)
        except FileNotFoundError:
            raise FtpError(ERR_NOT_FOUND, errno.ENOENT) from None
        except OSError as e:
            raise FtpError(ERR_EXISTS if e.errno == errno.EEXIST else ERR_ERRNO, e.errno or errno.EIO) from None

    def _list(self, path: str, offset: int) -> bytes:
        real = self._resolve(path)
        if real is None:
            entries = [("D", name, 0) for name in sorted(self.mounts)]
        else:
            if not real.is_dir():
                raise FtpError(ERR_NOT_FOUND, errno.ENOENT)
            entries = []
            for p in sorted(real.iterdir()):
                try:
                    if p.is_dir():
                        entries.append(("D", p.name, 0))
                    elif p.is_file():
                        entries.append(("F", p.name, p.stat().st_size))
                    else:
                        entries.append(("S", "", 0))
                except OSError:
                    entries.append(("S", "", 0))
        if offset and offset >= len(entries):
            raise FtpError(ERR_EOF)
        out = b""
        for kind, name, size in entries[offset:]:
            item = (kind + (f"{name}\t{size}" if kind == "F" else name)).encode("utf-8", "replace") + b"\0"
            if len(out) + len(item) > DATA_LEN:
                break
            out += item
        return out

    def poll(self, now_us: int) -> list:
        b = self._burst
        if b is None:
            return []
        out = []
        f = self._file
        while len(out) < self.per_poll:
            target, seq, offset = b["target"], b["seq"], b["offset"]
            b["seq"] = seq + 1
            if f is None or offset >= self._size:
                out.append(self._reply(target, seq, 0, NAK, BURST, bytes((ERR_EOF,)), offset))
                self._burst = None
                break
            f.seek(offset)
            data = f.read(DATA_LEN)
            b["offset"] += len(data)
            out.append(self._reply(target, seq, 0, ACK, BURST, data, offset))
        self._used_us = now_us
        return out
