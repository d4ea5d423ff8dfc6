"""MAVLink FTP (autopilot.mavlink.ftp), sans-IO: requests packed as the protocol defines them
(the header pymavlink's mavftp_op and MAVSDK use), replies checked field by field.

Pinned (PX4's mavlink_ftp): reply seq = request seq + 1, req_opcode echoed; list entries
"F<name>\\t<size>", "D<name>" from the offset, EOF past the last; open answers the file size in
session 0, one session at a time (NAK 5); read past the end NAK 6; a burst streams the whole
file then NAKs EOF; a repeated request gets the same reply (a lost reply); writing inside the
log folder works, the root is protected (NAK 9); ".." does not leave a mount (NAK 10); an
unknown opcode NAKs 7; CRC32 is zlib's; an idle session closes after 10 s.
"""

from __future__ import annotations

import struct
import zlib

import pytest

from mavlink_dialect import mavlink as M

from autopilot.mavlink import ftp as F

HDR = struct.Struct("<HBBBBBBI")


class Client:
    def __init__(self, server: F.FtpServer):
        self.server = server
        self.seq = 0

    def request(self, opcode: int, data: bytes = b"", offset: int = 0, session: int = 0, size: int | None = None,
                seq: int | None = None, now_us: int = 0):
        if seq is None:
            self.seq += 1
            seq = self.seq
        payload = HDR.pack(seq, session, opcode, len(data) if size is None else size, 0, 0, 0, offset) + data
        payload += bytes(251 - len(payload))
        msg = M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(payload))
        msg._header.srcSystem, msg._header.srcComponent = 245, 190
        return [decode(m) for m in self.server.handle(msg, now_us)]


def decode(m):
    raw = bytes(m.payload)
    seq, session, opcode, size, req, burst, _, offset = HDR.unpack_from(raw)
    return {"seq": seq, "session": session, "opcode": opcode, "size": size, "req": req, "burst": burst,
            "offset": offset, "data": raw[12:12 + size], "target": (m.target_system, m.target_component)}


@pytest.fixture
def ftp(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "flight_001.ulg").write_bytes(bytes(range(256)) * 3)  # 768 bytes
    (logs / "old").mkdir()
    return Client(F.FtpServer({"log": logs}, 1, 1)), logs


def nak(reply) -> int:
    assert reply["opcode"] == F.NAK, reply
    return reply["data"][0]


def test_list_root_and_log_folder(ftp):
    c, _ = ftp
    [r] = c.request(F.LIST, b"/\0")
    assert r["opcode"] == F.ACK and r["req"] == F.LIST and r["seq"] == c.seq + 1 and r["target"] == (245, 190)
    assert r["data"].split(b"\0")[:-1] == [b"Dlog"]
    [r] = c.request(F.LIST, b"/log\0")
    assert sorted(r["data"].split(b"\0")[:-1]) == [b"Dold", b"Fflight_001.ulg\t768"]
    [r] = c.request(F.LIST, b"/log\0", offset=2)
    assert nak(r) == F.ERR_EOF
    [r] = c.request(F.LIST, b"/nowhere\0")
    assert nak(r) == F.ERR_NOT_FOUND


def test_open_read_to_eof_and_terminate(ftp):
    c, logs = ftp
    [r] = c.request(F.OPEN_RO, b"/log/flight_001.ulg\0")
    assert r["opcode"] == F.ACK and r["session"] == 0 and struct.unpack("<I", r["data"])[0] == 768
    [busy] = c.request(F.OPEN_RO, b"/log/flight_001.ulg\0")
    assert nak(busy) == F.ERR_NO_SESSIONS
    got = b""
    while True:
        [r] = c.request(F.READ, offset=len(got), size=239)
        if r["opcode"] == F.NAK:
            assert r["data"][0] == F.ERR_EOF
            break
        assert r["offset"] == len(got)
        got += r["data"]
    assert got == (logs / "flight_001.ulg").read_bytes()
    [r] = c.request(F.TERMINATE)
    assert r["opcode"] == F.ACK
    [r] = c.request(F.READ, offset=0, size=239)
    assert nak(r) == F.ERR_SESSION
    [r] = c.request(F.OPEN_RO, b"/log/missing.ulg\0")
    assert nak(r) == F.ERR_NOT_FOUND


def test_burst_read_streams_the_file_then_eof(ftp):
    c, logs = ftp
    c.request(F.OPEN_RO, b"/log/flight_001.ulg\0")
    assert c.request(F.BURST, offset=0) == []  # the data comes from poll()
    replies = [decode(m) for m in c.server.poll(0)]
    data = [r for r in replies if r["opcode"] == F.ACK]
    assert b"".join(r["data"] for r in data) == (logs / "flight_001.ulg").read_bytes()
    assert [r["offset"] for r in data] == [0, 239, 478, 717]
    assert nak(replies[-1]) == F.ERR_EOF and all(r["req"] == F.BURST for r in replies)
    seqs = [r["seq"] for r in replies]
    assert seqs == list(range(c.seq + 1, c.seq + 1 + len(replies)))
    assert c.server.poll(0) == []


def test_a_repeated_request_gets_the_same_reply(ftp):
    c, _ = ftp
    [first] = c.request(F.OPEN_RO, b"/log/flight_001.ulg\0")
    [again] = c.request(F.OPEN_RO, b"/log/flight_001.ulg\0", seq=c.seq)  # the reply was lost
    assert again == first  # not "no sessions available"


def test_writing_in_the_log_folder_and_the_protected_root(ftp):
    c, logs = ftp
    [r] = c.request(F.CREATE, b"/log/notes.txt\0")
    assert r["opcode"] == F.ACK
    [r] = c.request(F.WRITE, b"hello world", offset=0)
    assert r["opcode"] == F.ACK and struct.unpack("<I", r["data"])[0] == 11
    c.request(F.TERMINATE)
    assert (logs / "notes.txt").read_bytes() == b"hello world"
    [r] = c.request(F.TRUNCATE, b"/log/notes.txt\0", offset=5)
    assert r["opcode"] == F.ACK and (logs / "notes.txt").read_bytes() == b"hello"
    [r] = c.request(F.RENAME, b"/log/notes.txt\0/log/old/n.txt\0")
    assert r["opcode"] == F.ACK and (logs / "old" / "n.txt").exists()
    [r] = c.request(F.CRC32, b"/log/old/n.txt\0")
    assert struct.unpack("<I", r["data"])[0] == zlib.crc32(b"hello")
    [r] = c.request(F.REMOVE, b"/log/old/n.txt\0")
    assert r["opcode"] == F.ACK and not (logs / "old" / "n.txt").exists()
    [r] = c.request(F.MKDIR, b"/log/new\0")
    assert r["opcode"] == F.ACK and (logs / "new").is_dir()
    [r] = c.request(F.RMDIR, b"/log/new\0")
    assert r["opcode"] == F.ACK and not (logs / "new").exists()
    for op, path in ((F.CREATE, b"/x.txt\0"), (F.MKDIR, b"/etc\0"), (F.RMDIR, b"/log\0"), (F.REMOVE, b"/log\0")):
        [r] = c.request(op, path)
        assert nak(r) == F.ERR_PROTECTED, (op, path)


def test_paths_do_not_leave_a_mount(ftp, tmp_path):
    c, _ = ftp
    (tmp_path / "secret.txt").write_text("x")
    for op in (F.OPEN_RO, F.LIST, F.REMOVE):
        [r] = c.request(op, b"/log/../secret.txt\0")
        assert nak(r) == F.ERR_NOT_FOUND, op
    assert (tmp_path / "secret.txt").exists()


def test_bad_requests_get_their_nak(ftp):
    c, _ = ftp
    [r] = c.request(42)
    assert nak(r) == F.ERR_UNKNOWN and r["req"] == 42
    [r] = c.request(F.LIST, b"/\0", size=250)
    assert nak(r) == F.ERR_SIZE
    [r] = c.request(F.WRITE, b"x")
    assert nak(r) == F.ERR_SESSION


def test_an_idle_session_is_closed_after_10_s(ftp):
    c, _ = ftp
    c.request(F.OPEN_RO, b"/log/flight_001.ulg\0", now_us=0)
    [r] = c.request(F.OPEN_RO, b"/log/flight_001.ulg\0", now_us=10_500_000)
    assert r["opcode"] == F.ACK  # the old session timed out, a new one opens
