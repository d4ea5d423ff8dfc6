"""The log and FTP services behind the ground links: each link has its own, replies go to the link
that asked, in datagrams a 2 KiB receive buffer takes whole (in-process vehicle, fake clock)."""

from __future__ import annotations

import struct

from mavlink_dialect import mavlink as M

from autopilot.mavlink.ground import datagrams


def test_log_list_and_data_answer_on_the_asking_link_only(make_sim, tmp_path):
    (tmp_path / "flight_001.ulg").write_bytes(b"U" * 5000)
    sim = make_sim("ground", log_dir=tmp_path)
    sim.fly(0.1)
    mark = sim.send(M.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF), "gcs")
    sim.fly(0.05)
    entries = sim.replies("LOG_ENTRY", mark, "gcs")
    assert [(e.id, e.num_logs, e.size) for e in entries] == [(0, 1, 5000)]
    assert not sim.replies("LOG_ENTRY", mark, "api")
    mark = sim.send(M.MAVLink_log_request_data_message(1, 1, 0, 0, 0xFFFFFFFF), "gcs")
    sim.fly(0.2)
    data = sim.replies("LOG_DATA", mark, "gcs")
    assert b"".join(bytes(d.data[:d.count]) for d in data) == b"U" * 5000
    assert not sim.replies("LOG_DATA", mark, "api")


def test_ftp_lists_the_log_folder_as_px4_sitls_root(make_sim, tmp_path):
    (tmp_path / "flight_001.ulg").write_bytes(b"x" * 10)
    sim = make_sim("ground", log_dir=tmp_path)
    sim.fly(0.1)
    payload = struct.pack("<HBBBBBBI", 1, 0, 3, 5, 0, 0, 0, 0) + b"/log\0"
    mark = sim.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(payload + bytes(251 - len(payload)))))
    sim.fly(0.03)
    [reply] = sim.replies("FILE_TRANSFER_PROTOCOL", mark)
    raw = bytes(reply.payload)
    assert raw[3] == 128 and raw[12:12 + raw[4]] == b"Fflight_001.ulg\t10\0"
    assert (reply.target_system, reply.target_component) == (245, 190)


def test_datagrams_split_at_frame_boundaries(ground_sim):
    sim = ground_sim
    frames = [sim.ground.links[0].codec.pack(M.MAVLink_log_data_message(0, 90 * k, 90, [k % 256] * 90))
              for k in range(40)]
    data = b"".join(frames)
    parts = datagrams(data)
    assert len(parts) > 1 and all(len(p) <= 1400 for p in parts) and b"".join(parts) == data
    # every part parses on its own into whole frames
    from mavlink_dialect import Codec

    rx = Codec(245, 190)
    got = [m for p in parts for m in rx.parse(p, final=True)]
    assert [m.ofs for m in got] == [90 * k for k in range(40)] and rx.bad_frames == 0
