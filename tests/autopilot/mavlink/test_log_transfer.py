"""The MAVLink log protocol (autopilot.mavlink.log_transfer), sans-IO, with the request messages
built by pymavlink as a ground station sends them.

Pinned (PX4's mavlink_log_handler): ids 0..n-1 oldest first with num_logs / last_log_num; an
empty folder answers one LOG_ENTRY with num_logs 0; LOG_DATA carries 90 bytes with ofs and count
and the concatenation is the file; a request at the end gets one LOG_DATA with count 0; a new
request replaces the running one; LOG_ERASE deletes every log; LOG_REQUEST_END stops; requests
for another vehicle are ignored; an unknown id gets a STATUSTEXT (PX4 stays silent).
"""

from __future__ import annotations

import os

import pytest

from mavlink_dialect import mavlink as M

from autopilot.mavlink.log_transfer import LogFolder, LogTransfer


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "log"
    d.mkdir()
    (d / "flight_001.ulg").write_bytes(bytes(range(256)) * 4 + b"tail")  # 1028 bytes
    (d / "flight_002.ulg").write_bytes(b"ULog" * 50)  # 200 bytes
    (d / "notes.txt").write_text("not a log")
    os.utime(d / "flight_001.ulg", (1_700_000_000, 1_700_000_000))
    os.utime(d / "flight_002.ulg", (1_700_000_100, 1_700_000_100))
    return d


def text(msg) -> str:
    t = msg.text
    return t.decode() if isinstance(t, bytes) else t


def drain(svc: LogTransfer) -> list:
    out = []
    for _ in range(100):
        got = svc.poll(0)
        if not got:
            return out
        out += got
    raise AssertionError("the transfer never ends")


def test_list_gives_every_ulog_oldest_first(folder):
    svc = LogTransfer(LogFolder(folder), 1, 1)
    assert svc.handle(M.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF), 0) == []
    entries = drain(svc)
    assert [(e.id, e.num_logs, e.last_log_num, e.size, e.time_utc) for e in entries] == [
        (0, 2, 1, 1028, 1_700_000_000), (1, 2, 1, 200, 1_700_000_100)]
    # a range: just the second
    svc.handle(M.MAVLink_log_request_list_message(1, 1, 1, 1), 0)
    assert [e.id for e in drain(svc)] == [1]


def test_an_empty_folder_says_so_with_num_logs_zero(tmp_path):
    svc = LogTransfer(LogFolder(tmp_path / "none"), 1, 1)
    svc.handle(M.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF), 0)
    entries = drain(svc)
    assert len(entries) == 1 and entries[0].num_logs == 0 and entries[0].size == 0


def test_data_is_the_file_in_90_byte_pieces(folder):
    svc = LogTransfer(LogFolder(folder), 1, 1, per_poll=5)  # several polls per file
    svc.handle(M.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF), 0)
    drain(svc)
    svc.handle(M.MAVLink_log_request_data_message(1, 1, 0, 0, 0xFFFFFFFF), 0)
    data = drain(svc)
    assert all(d.id == 0 and d.count <= 90 for d in data)
    assert [d.ofs for d in data] == list(range(0, 1028, 90))
    assert b"".join(bytes(d.data[:d.count]) for d in data) == (folder / "flight_001.ulg").read_bytes()
    # a piece from the middle, as a client re-requesting what it missed
    svc.handle(M.MAVLink_log_request_data_message(1, 1, 0, 500, 100), 0)
    part = drain(svc)
    assert [(d.ofs, d.count) for d in part] == [(500, 90), (590, 10)]
    assert bytes(part[1].data[:10]) == (folder / "flight_001.ulg").read_bytes()[590:600]
    # at the end: one LOG_DATA with count 0
    svc.handle(M.MAVLink_log_request_data_message(1, 1, 1, 200, 90), 0)
    end = drain(svc)
    assert [(d.id, d.ofs, d.count) for d in end] == [(1, 200, 0)]


def test_a_new_request_replaces_the_running_one_and_end_stops(folder):
    svc = LogTransfer(LogFolder(folder), 1, 1, per_poll=2)
    svc.handle(M.MAVLink_log_request_data_message(1, 1, 0, 0, 0xFFFFFFFF), 0)
    assert [d.ofs for d in svc.poll(0)] == [0, 90]
    svc.handle(M.MAVLink_log_request_data_message(1, 1, 1, 0, 0xFFFFFFFF), 0)
    assert [(d.id, d.ofs) for d in svc.poll(0)] == [(1, 0), (1, 90)]
    svc.handle(M.MAVLink_log_request_end_message(1, 1), 0)
    assert svc.poll(0) == [] and not svc.busy


def test_unknown_id_gets_a_reason_and_other_vehicles_are_ignored(folder):
    svc = LogTransfer(LogFolder(folder), 1, 1)
    out = svc.handle(M.MAVLink_log_request_data_message(1, 1, 7, 0, 90), 0)
    assert len(out) == 1 and out[0].get_type() == "STATUSTEXT" and "log 7" in text(out[0])
    assert svc.handle(M.MAVLink_log_request_list_message(2, 1, 0, 0xFFFF), 0) == []
    assert svc.poll(0) == []


def test_erase_deletes_every_log(folder):
    svc = LogTransfer(LogFolder(folder), 1, 1)
    out = svc.handle(M.MAVLink_log_erase_message(1, 1), 0)
    assert "2 logs erased" in text(out[0])
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]
    svc.handle(M.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF), 0)
    assert drain(svc)[0].num_logs == 0
