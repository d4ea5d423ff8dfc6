"""The mission protocol server (autopilot/mavlink/mission_service.py), driven like MAVSDK's mission-transfer
client tests: a fake clock, every message packed by the sender's Codec and parsed by the receiver's (real
sender ids, real wire encoding both ways), timeouts crossed with timeout * 1.1 steps.

Pinned: the module docstring (PX4 mavlink_mission.cpp behaviour and the listed differences).
"""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest

from mavlink_dialect import Codec, mavlink

from autopilot.mavlink.mission_service import (ACCEPTED, DENIED, ERROR, INVALID, INVALID_PARAM1, INVALID_PARAM5_X,
                                               INVALID_PARAM7, INVALID_SEQUENCE, NO_SPACE, OPERATION_CANCELLED,
                                               UNSUPPORTED, UNSUPPORTED_FRAME, MissionItem, MissionServer)

TIMEOUT_S = 0.5
RETRIES = 5
STEP_S = TIMEOUT_S * 1.1
EE_WAYPOINT = mavlink.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT  # 45080, our dialect
NAN = float("nan")


class Bench:
    """One server (sysid 1 / compid 1) and a fake clock shared by any number of clients."""

    def __init__(self, **kw):
        self.changes: list[tuple[int, list[MissionItem]]] = []
        kw.setdefault("on_change", lambda t, items: self.changes.append((t, items)))
        kw.setdefault("timeout_s", TIMEOUT_S)
        kw.setdefault("retries", RETRIES)
        self.server = MissionServer(1, 1, **kw)
        self.vehicle = Codec(1, 1)
        self.now_us = 1_000_000

    def client(self, sysid: int = 245, compid: int = 190) -> "Client":
        return Client(self, Codec(sysid, compid))

    def advance(self, seconds: float, client: "Client") -> list:
        self.now_us += int(seconds * 1e6)
        return client.receive(self.server.poll(self.now_us))


class Client:
    def __init__(self, bench: Bench, codec: Codec):
        self.bench = bench
        self.codec = codec

    def send(self, msg) -> list:
        """Pack msg as this client, parse it as the vehicle, hand it to the server; the replies as this
        client receives them."""
        parsed = self.bench.vehicle.parse(self.codec.pack(msg), final=True)
        assert len(parsed) == 1
        return self.receive(self.bench.server.handle(parsed[0], self.bench.now_us))

    def receive(self, replies: list) -> list:
        out = []
        for r in replies:
            got = self.codec.parse(self.bench.vehicle.pack(r), final=True)
            assert len(got) == 1, r
            out += got
        return out

    # -- message shorthands (target 1/1 unless told) --
    def count(self, n, mission_type=0, ts=1, tc=1):
        return self.send(mavlink.MAVLink_mission_count_message(ts, tc, n, mission_type))

    def item(self, it: MissionItem, ts=1, tc=1, **override):
        fields = dict(seq=it.seq, frame=it.frame, command=it.command, current=it.current,
                      autocontinue=it.autocontinue, param1=it.param1, param2=it.param2, param3=it.param3,
                      param4=it.param4, x=it.x, y=it.y, z=it.z, mission_type=it.mission_type)
        fields.update(override)
        return self.send(mavlink.MAVLink_mission_item_int_message(ts, tc, **fields))

    def request_list(self, mission_type=0, ts=1, tc=1):
        return self.send(mavlink.MAVLink_mission_request_list_message(ts, tc, mission_type))

    def request_int(self, seq, mission_type=0, ts=1, tc=1):
        return self.send(mavlink.MAVLink_mission_request_int_message(ts, tc, seq, mission_type))

    def ack(self, result=ACCEPTED, mission_type=0):
        return self.send(mavlink.MAVLink_mission_ack_message(1, 1, result, mission_type))

    def upload(self, items: list[MissionItem], mission_type=0) -> list:
        """A full upload as MAVSDK does it; asserts the request sequence, returns the final replies."""
        out = self.count(len(items), mission_type)
        for it in items:
            assert _types(out) == ["MISSION_REQUEST_INT"]
            assert (out[0].seq, out[0].mission_type) == (it.seq, mission_type)
            out = self.item(it)
        return out

    def download(self, mission_type=0) -> list:
        out = self.request_list(mission_type)
        assert _types(out) == ["MISSION_COUNT"] and out[0].mission_type == mission_type
        got = []
        for seq in range(out[0].count):
            reply = self.request_int(seq, mission_type)
            assert _types(reply) == ["MISSION_ITEM_INT"]
            got.append(reply[0])
        if got:
            assert self.ack(ACCEPTED, mission_type) == []
        return got


def _f32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _types(msgs) -> list[str]:
    return [m.get_type() for m in msgs]


def _only(msgs, name):
    found = [m for m in msgs if m.get_type() == name]
    assert len(found) == 1, _types(msgs)
    return found[0]


def _as_item(msg) -> MissionItem:
    return MissionItem(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                       msg.param3, msg.param4, msg.x, msg.y, msg.z, msg.mission_type)


def _same(a: MissionItem, b: MissionItem) -> bool:
    """Field equality with NaN == NaN (float32 wire values)."""
    for f in a.__dataclass_fields__:
        va, vb = getattr(a, f), getattr(b, f)
        if isinstance(va, float) and math.isnan(va):
            if not (isinstance(vb, float) and math.isnan(vb)):
                return False
        elif va != vb:
            return False
    return True


def three_items(mission_type=0) -> list[MissionItem]:
    """Takeoff (global relative, MAVSDK's NaN params), an end-effector waypoint in local NED (x, y = metres*1e4),
    a waypoint in frame GLOBAL_RELATIVE_ALT_INT. Values exact in float32."""
    return [
        MissionItem(0, 3, 22, 1, 1, NAN, NAN, NAN, NAN, 473977418, 85455939, 2.5, mission_type),
        MissionItem(1, 1, EE_WAYPOINT, 0, 1, 0.5, 0.25, 0.0, 90.0, 12500, -30000, -1.5, mission_type),
        MissionItem(2, 6, 16, 0, 1, 0.0, 1.0, 0.0, NAN, 473977500, 85456000, 10.0, mission_type),
    ]


def waypoints(n, mission_type=0) -> list[MissionItem]:
    return [MissionItem(i, 6, 16, int(i == 0), 1, 0.0, 1.0, 0.0, 0.0, 473977418 + i, 85455939, 5.0 + i,
                        mission_type) for i in range(n)]


# -- upload ------------------------------------------------------------------------------------

def test_upload_of_three_items_requests_each_in_order_and_ends_with_accepted():
    bench = Bench()
    gcs = bench.client()
    wire = []
    out = gcs.count(3)
    for it in three_items():
        wire += [(m.get_type(), m.seq) for m in out]
        out = gcs.item(it)
    assert wire == [("MISSION_REQUEST_INT", 0), ("MISSION_REQUEST_INT", 1), ("MISSION_REQUEST_INT", 2)]
    ack = _only(out, "MISSION_ACK")
    assert _types(out) == ["MISSION_ACK"]
    assert (ack.type, ack.mission_type, ack.target_system, ack.target_component) == (ACCEPTED, 0, 245, 190)
    stored = bench.server.items(0)
    assert len(stored) == 3 and all(_same(a, b) for a, b in zip(stored, three_items()))
    assert stored[1].command == EE_WAYPOINT and stored[1].frame == 1 and (stored[1].x, stored[1].y) == (12500, -30000)
    assert bench.server.current_seq == 0
    assert len(bench.changes) == 1 and bench.changes[0][0] == 0 and len(bench.changes[0][1]) == 3
    assert not bench.server.busy


def test_requests_are_addressed_to_the_uploading_sender_with_the_transfer_mission_type():
    bench = Bench()
    gcs = bench.client(245, 190)
    out = gcs.count(2, mission_type=2)
    req = _only(out, "MISSION_REQUEST_INT")
    assert (req.target_system, req.target_component, req.seq, req.mission_type) == (245, 190, 0, 2)
    assert req.get_srcSystem() == 1 and req.get_srcComponent() == 1


def test_every_supported_frame_is_stored_and_returned_as_received():
    bench = Bench()
    gcs = bench.client()
    frames = [0, 3, 5, 6, 10, 11, 1, 2]
    items = [MissionItem(i, f, 16 if f != 2 else 178, int(i == 0), 1, 0.0, 1.0, 0.0, 0.0, 100 + i, 200 + i,
                         3.0 if f != 2 else NAN) for i, f in enumerate(frames)]
    assert _only(gcs.upload(items), "MISSION_ACK").type == ACCEPTED
    assert [it.frame for it in gcs.download()] == frames


def test_validator_sees_the_mission_type_and_all_items_once():
    seen = []
    bench = Bench(validate=lambda t, items: (seen.append((t, items)), (ACCEPTED, ""))[1])
    bench.client().upload(waypoints(4, 1), mission_type=1)
    assert len(seen) == 1 and seen[0][0] == 1 and [it.seq for it in seen[0][1]] == [0, 1, 2, 3]


def test_validator_rejection_keeps_the_old_mission_and_returns_its_code_and_reason():
    verdict = [(ACCEPTED, "")]
    bench = Bench(validate=lambda t, items: verdict[0])
    gcs = bench.client()
    gcs.upload(waypoints(2))
    old = bench.server.items(0)
    verdict[0] = (mavlink.MAV_MISSION_INVALID_PARAM2, "item 1: acceptance radius too small")
    out = gcs.upload(three_items())
    assert _only(out, "MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_PARAM2
    assert "acceptance radius" in _only(out, "STATUSTEXT").text
    assert bench.server.items(0) == old
    assert len(bench.changes) == 1
    assert bench.server.last_upload_result == verdict[0]


def test_a_validator_that_raises_is_an_error_and_keeps_the_old_mission():
    def boom(t, items):
        raise RuntimeError("bug")
    bench = Bench(validate=boom)
    assert _only(bench.client().upload(waypoints(1)), "MISSION_ACK").type == ERROR
    assert bench.server.items(0) == []


def test_count_zero_clears_that_type_and_acks_accepted():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(3))
    gcs.upload(waypoints(2, 1), mission_type=1)
    out = gcs.count(0)
    assert _types(out) == ["MISSION_ACK"] and (out[0].type, out[0].mission_type) == (ACCEPTED, 0)
    assert bench.server.items(0) == [] and len(bench.server.items(1)) == 2
    assert bench.changes[-1] == (0, [])


def test_count_above_the_maximum_is_no_space():
    bench = Bench(max_count=10)
    assert _only(bench.client().count(11), "MISSION_ACK").type == NO_SPACE
    assert not bench.server.busy


def test_count_for_an_unknown_mission_type_is_invalid():
    bench = Bench()
    assert _only(bench.client().count(1, mission_type=7), "MISSION_ACK").type == INVALID


def test_an_item_with_the_wrong_seq_is_ignored_and_the_expected_one_requested_again_after_timeout():
    bench = Bench()
    gcs = bench.client()
    items = waypoints(3)
    gcs.count(3)
    assert _types(gcs.item(items[0])) == ["MISSION_REQUEST_INT"]
    assert gcs.item(items[2]) == []  # ahead of the expected seq 1: PX4 ignores it
    assert gcs.item(items[0]) == []  # a repeat of seq 0: ignored too
    out = bench.advance(STEP_S, gcs)
    assert _types(out) == ["MISSION_REQUEST_INT"] and out[0].seq == 1
    gcs.item(items[1])
    assert _only(gcs.item(items[2]), "MISSION_ACK").type == ACCEPTED
    assert [it.seq for it in bench.server.items(0)] == [0, 1, 2]


def test_an_item_of_another_mission_type_is_answered_with_error_and_the_upload_goes_on():
    bench = Bench()
    gcs = bench.client()
    items = waypoints(2)
    gcs.count(2)
    out = gcs.item(items[0], mission_type=1)
    ack = _only(out, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (ERROR, 0)
    assert bench.server.busy
    assert _types(gcs.item(items[0])) == ["MISSION_REQUEST_INT"]
    assert _only(gcs.item(items[1]), "MISSION_ACK").type == ACCEPTED


def test_a_missing_item_is_requested_again_retries_times_then_the_upload_is_cancelled():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(1))
    old = bench.server.items(0)
    items = waypoints(3)
    gcs.count(3)
    gcs.item(items[0])  # -> request 1, then silence
    resent = []
    for _ in range(RETRIES):
        out = bench.advance(STEP_S, gcs)
        assert _types(out) == ["MISSION_REQUEST_INT"]
        resent.append(out[0].seq)
    assert resent == [1] * RETRIES
    out = bench.advance(STEP_S, gcs)
    assert _types(out) == ["STATUSTEXT"] and "timeout" in out[0].text.lower()  # PX4: no MISSION_ACK
    assert not bench.server.busy
    assert bench.advance(STEP_S, gcs) == []
    assert bench.server.items(0) == old
    # a late item now belongs to no transfer
    assert _only(gcs.item(items[1]), "MISSION_ACK").type == ERROR


def test_no_request_is_resent_before_the_timeout():
    bench = Bench()
    gcs = bench.client()
    gcs.count(2)
    assert bench.advance(TIMEOUT_S * 0.9, gcs) == []
    assert _types(bench.advance(TIMEOUT_S * 0.2, gcs)) == ["MISSION_REQUEST_INT"]


def test_scaled_timeouts_keep_their_wall_clock_length_on_a_faster_sensor_clock():
    """A simulation at speed factor 20 (Vehicle.scale_failsafe_timeouts): the retry waits 20 x as
    much sensor time, the abandoned upload 20 x later."""
    bench = Bench()
    bench.server.scale_timeouts(20.0)
    gcs = bench.client()
    gcs.count(2)
    assert bench.advance(TIMEOUT_S * 0.9 * 20, gcs) == []
    assert _types(bench.advance(TIMEOUT_S * 0.2 * 20, gcs)) == ["MISSION_REQUEST_INT"]


def test_each_received_item_gives_the_next_one_a_fresh_set_of_retries():
    bench = Bench()
    gcs = bench.client()
    items = waypoints(3)
    gcs.count(3)
    for _ in range(RETRIES):
        assert _types(bench.advance(STEP_S, gcs)) == ["MISSION_REQUEST_INT"]
    gcs.item(items[0])
    for _ in range(RETRIES):
        out = bench.advance(STEP_S, gcs)
        assert _types(out) == ["MISSION_REQUEST_INT"] and out[0].seq == 1
    gcs.item(items[1])
    assert _only(gcs.item(items[2]), "MISSION_ACK").type == ACCEPTED


def test_an_upload_from_another_sender_while_one_is_running_is_denied():
    bench = Bench()
    mavsdk, qgc = bench.client(245, 190), bench.client(255, 190)
    items = waypoints(2)
    mavsdk.count(2)
    out = qgc.count(5)
    ack = _only(out, "MISSION_ACK")
    assert (ack.type, ack.target_system, ack.target_component) == (DENIED, 255, 190)
    assert _types(mavsdk.item(items[0])) == ["MISSION_REQUEST_INT"]
    assert _only(mavsdk.item(items[1]), "MISSION_ACK").type == ACCEPTED
    assert len(bench.server.items(0)) == 2


def test_a_new_count_from_the_same_sender_restarts_the_upload():
    bench = Bench()
    gcs = bench.client()
    gcs.count(3)
    gcs.item(waypoints(3)[0])
    out = gcs.count(2)
    assert _types(out) == ["MISSION_REQUEST_INT"] and out[0].seq == 0
    items = waypoints(2)
    gcs.item(items[0])
    assert _only(gcs.item(items[1]), "MISSION_ACK").type == ACCEPTED
    assert len(bench.server.items(0)) == 2


def test_the_client_can_cancel_an_upload():
    bench = Bench()
    gcs = bench.client()
    gcs.count(2)
    assert gcs.ack(OPERATION_CANCELLED) == []
    assert not bench.server.busy and bench.advance(STEP_S, gcs) == []


def test_the_last_item_again_after_completion_gets_the_final_ack_again():
    bench = Bench()
    gcs = bench.client()
    items = waypoints(2)
    first = _only(gcs.upload(items), "MISSION_ACK")
    again = gcs.item(items[1])
    assert _types(again) == ["MISSION_ACK"] and again[0].type == ACCEPTED
    assert len(bench.changes) == 1
    assert first.type == ACCEPTED


def test_an_identical_upload_keeps_the_current_item_and_does_not_notify():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(3))
    assert bench.server.set_current(2)
    assert _only(gcs.upload(waypoints(3)), "MISSION_ACK").type == ACCEPTED
    assert bench.server.current_seq == 2 and len(bench.changes) == 1


def test_an_identical_upload_with_nan_params_is_recognised_as_unchanged():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(three_items())
    bench.server.set_current(1)
    gcs.upload(three_items())
    assert bench.server.current_seq == 1 and len(bench.changes) == 1


def test_current_seq_follows_the_item_flagged_current():
    bench = Bench()
    items = [MissionItem(i, 6, 16, int(i == 1), 1, 0.0, 1.0, 0.0, 0.0, 1, 2, 3.0) for i in range(3)]
    bench.client().upload(items)
    assert bench.server.current_seq == 1


# -- per-item checks ---------------------------------------------------------------------------

@pytest.mark.parametrize("field,code", [("param1", INVALID_PARAM1), ("param2", INVALID_PARAM1 + 1),
                                        ("param3", INVALID_PARAM1 + 2), ("param4", INVALID_PARAM1 + 3),
                                        ("z", INVALID_PARAM7)])
def test_a_nan_field_is_rejected_with_its_invalid_param_code_when_nan_is_rejected(field, code):
    bench = Bench(reject_nan=True)
    gcs = bench.client()
    gcs.upload(waypoints(1))
    old = bench.server.items(0)
    items = waypoints(3)
    gcs.count(3)
    gcs.item(items[0])
    out = gcs.item(items[1], **{field: NAN})
    assert _only(out, "MISSION_ACK").type == code
    assert "item 1" in _only(out, "STATUSTEXT").text
    assert not bench.server.busy and bench.server.items(0) == old


@pytest.mark.parametrize("field,code", [("param1", INVALID_PARAM1), ("param2", INVALID_PARAM1 + 1),
                                        ("param4", INVALID_PARAM1 + 3), ("z", INVALID_PARAM7)])
def test_an_infinite_field_is_always_rejected_with_its_invalid_param_code(field, code):
    bench = Bench()
    gcs = bench.client()
    gcs.count(1)
    assert _only(gcs.item(waypoints(1)[0], **{field: math.inf}), "MISSION_ACK").type == code
    assert bench.server.items(0) == []


def test_a_nan_altitude_of_a_position_item_is_invalid_param7():
    bench = Bench()
    gcs = bench.client()
    gcs.count(1)
    assert _only(gcs.item(waypoints(1)[0], z=NAN), "MISSION_ACK").type == INVALID_PARAM7


def test_mavsdk_nan_params_and_a_nan_z_in_the_mission_frame_are_accepted():
    """MAVSDK's Mission plugin: NAV_TAKEOFF params 1-4 NaN, waypoint yaw NaN, DO_CHANGE_SPEED z NaN (frame 2)."""
    bench = Bench()
    items = three_items() + [MissionItem(3, 2, 178, 0, 1, 1.0, 5.0, -1.0, 0.0, 0, 0, NAN)]
    assert _only(bench.client().upload(items), "MISSION_ACK").type == ACCEPTED
    assert math.isnan(bench.server.items(0)[3].z)


def test_an_unsupported_frame_is_rejected():
    bench = Bench()
    gcs = bench.client()
    gcs.count(1)
    assert _only(gcs.item(waypoints(1)[0], frame=8), "MISSION_ACK").type == UNSUPPORTED_FRAME


# -- float MISSION_ITEM / MISSION_REQUEST ------------------------------------------------------

def test_a_float_mission_item_upload_is_stored_in_int_form_and_continued_with_float_requests():
    bench = Bench()
    gcs = bench.client()
    gcs.count(3)
    out = gcs.send(mavlink.MAVLink_mission_item_message(1, 1, 0, 3, 22, 1, 1, 0.0, 0.0, 0.0, 0.0,
                                                        47.3977418, 8.5455939, 2.5, 0))
    assert _types(out) == ["MISSION_REQUEST"] and out[0].seq == 1  # PX4 switches to float requests
    out = gcs.send(mavlink.MAVLink_mission_item_message(1, 1, 1, 1, EE_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                                                        1.25, -3.0, -1.5, 0))
    assert _types(out) == ["MISSION_REQUEST"]
    out = gcs.send(mavlink.MAVLink_mission_item_message(1, 1, 2, 2, 178, 0, 1, 1.0, 5.0, -1.0, 0.0,
                                                        0.0, 0.0, 0.0, 0))
    assert _only(out, "MISSION_ACK").type == ACCEPTED
    stored = bench.server.items(0)
    assert (stored[0].x, stored[0].y) == (round(_f32(47.3977418) * 1e7), round(_f32(8.5455939) * 1e7))
    assert (stored[1].frame, stored[1].x, stored[1].y) == (1, 12500, -30000)
    assert (stored[2].x, stored[2].y) == (0, 0)


def test_a_float_item_with_nan_x_is_invalid_param5_x():
    bench = Bench()
    gcs = bench.client()
    gcs.count(1)
    out = gcs.send(mavlink.MAVLink_mission_item_message(1, 1, 0, 2, 178, 1, 1, 1.0, 5.0, -1.0, 0.0,
                                                        NAN, 0.0, 0.0, 0))
    assert _only(out, "MISSION_ACK").type == INVALID_PARAM5_X


def test_a_client_answering_unsupported_gets_the_other_request_flavour():
    bench = Bench()
    gcs = bench.client()
    gcs.count(1)
    out = gcs.ack(UNSUPPORTED)
    assert _types(out) == ["MISSION_REQUEST"] and out[0].seq == 0


def test_mission_request_non_int_is_answered_with_mission_item_int():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(three_items())
    gcs.request_list()
    out = gcs.send(mavlink.MAVLink_mission_request_message(1, 1, 1, 0))
    assert _types(out) == ["MISSION_ITEM_INT"]
    assert _same(_as_item(out[0]), three_items()[1])


# -- download ----------------------------------------------------------------------------------

def test_download_returns_exactly_the_uploaded_items():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(three_items())
    got = gcs.download()
    assert len(got) == 3
    assert all(_same(_as_item(m), it) for m, it in zip(got, three_items()))
    assert all((m.target_system, m.target_component) == (245, 190) for m in got)
    assert not bench.server.busy


def test_download_count_is_addressed_to_the_requester():
    bench = Bench()
    bench.client().upload(waypoints(2))
    out = bench.client(255, 190).request_list()
    cnt = _only(out, "MISSION_COUNT")
    assert (cnt.count, cnt.mission_type, cnt.target_system, cnt.target_component) == (2, 0, 255, 190)
    if "opaque_id" in cnt.fieldnames:
        assert cnt.opaque_id == bench.server.mission_id(0) != 0


def test_download_flags_only_the_current_seq_as_current():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(4))
    assert bench.server.set_current(2)
    assert [m.current for m in gcs.download()] == [0, 0, 1, 0]


def test_download_of_an_out_of_range_seq_is_invalid_sequence():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(2))
    gcs.request_list()
    out = gcs.request_int(2)
    ack = _only(out, "MISSION_ACK")
    assert (ack.type, ack.target_system) == (INVALID_SEQUENCE, 245)
    assert not bench.server.busy


def test_qgc_initial_download_of_empty_mission_fence_and_rally_gives_count_zero():
    bench = Bench()
    qgc = bench.client(255, 190)
    for t in (0, 1, 2):
        out = qgc.request_list(t)
        assert _types(out) == ["MISSION_COUNT"]
        assert (out[0].count, out[0].mission_type, out[0].target_system) == (0, t, 255)
        assert not bench.server.busy


def test_fence_and_rally_are_stored_apart_and_round_trip():
    bench = Bench()
    gcs = bench.client()
    fence = [MissionItem(i, 0, 5001, 0, 1, 4.0, 0.0, 0.0, 0.0, 473977418 + i * 1000, 85455939, 0.0, 1)
             for i in range(4)]
    rally = [MissionItem(0, 3, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, 473977418, 85455939, 20.0, 2)]
    assert _only(gcs.upload(fence, 1), "MISSION_ACK").type == ACCEPTED
    assert _only(gcs.upload(rally, 2), "MISSION_ACK").type == ACCEPTED
    assert bench.server.items(0) == []
    assert [_as_item(m) for m in gcs.download(1)] == fence
    assert [_as_item(m) for m in gcs.download(2)] == rally


def test_a_download_request_from_another_client_while_one_runs_is_ignored_with_a_statustext():
    bench = Bench()
    mavsdk, qgc = bench.client(245, 190), bench.client(255, 190)
    mavsdk.upload(waypoints(2))
    mavsdk.request_list()
    out = qgc.request_list()
    assert _types(out) == ["STATUSTEXT"]
    assert _only(qgc.count(1), "MISSION_ACK").type == DENIED
    mavsdk.request_int(0)
    mavsdk.request_int(1)
    assert _only(qgc.request_list(), "MISSION_COUNT").count == 2  # every item sent: the old download is over


def test_a_stalled_download_is_dropped_after_the_protocol_timeout():
    bench = Bench(protocol_timeout_s=2.0)
    gcs = bench.client()
    gcs.upload(waypoints(2))
    gcs.request_list()
    assert bench.advance(1.9, gcs) == []
    assert _types(bench.advance(0.2, gcs)) == ["STATUSTEXT"]
    assert not bench.server.busy


def test_a_request_with_no_transfer_is_ignored():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(2))
    assert gcs.request_int(0) == []


# -- clear, set current --------------------------------------------------------------------------

def test_clear_all_of_one_type_clears_it_and_acks_accepted():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(2))
    gcs.upload(waypoints(2, 2), mission_type=2)
    out = gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    assert _types(out) == ["MISSION_ACK"] and (out[0].type, out[0].mission_type) == (ACCEPTED, 0)
    assert bench.server.items(0) == [] and len(bench.server.items(2)) == 2
    assert bench.changes[-1] == (0, [])
    assert _only(gcs.request_list(), "MISSION_COUNT").count == 0


def test_clear_all_with_type_255_clears_mission_fence_and_rally():
    bench = Bench()
    gcs = bench.client()
    for t in (0, 1, 2):
        gcs.upload(waypoints(2, t), mission_type=t)
    bench.changes.clear()
    out = gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 255))
    assert (out[0].type, out[0].mission_type) == (ACCEPTED, 255)
    assert all(bench.server.items(t) == [] for t in (0, 1, 2))
    assert sorted(t for t, _ in bench.changes) == [0, 1, 2]


def test_clear_all_during_an_upload_is_refused_as_busy():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(1))
    gcs.count(2)
    out = gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    assert _types(out) == ["STATUSTEXT"] and len(bench.server.items(0)) == 1


def test_set_current_in_range_replies_mission_current():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(4))
    out = gcs.send(mavlink.MAVLink_mission_set_current_message(1, 1, 3))
    cur = _only(out, "MISSION_CURRENT")
    assert (cur.seq, cur.total) == (3, 4)
    assert bench.server.current_seq == 3


def test_set_current_out_of_range_leaves_it_and_says_not_in_list():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(2))
    bench.server.set_current(1)
    out = gcs.send(mavlink.MAVLink_mission_set_current_message(1, 1, 2))
    assert _types(out) == ["STATUSTEXT"] and "Not in list" in out[0].text
    assert bench.server.current_seq == 1
    assert bench.server.set_current(2) is False and bench.server.set_current(-1) is False
    with pytest.raises(ValueError):
        bench.server.current_seq = 5


def test_mission_current_reports_65535_total_without_a_mission():
    bench = Bench()
    msg = bench.server.mission_current_message()
    assert (msg.seq, msg.total, msg.mission_state) == (0, 65535, 1)


# -- addressing --------------------------------------------------------------------------------

def test_messages_for_another_system_or_component_are_ignored():
    bench = Bench()
    gcs = bench.client()
    gcs.upload(waypoints(2))
    assert gcs.count(1, ts=2) == []
    assert gcs.count(1, tc=50) == []
    assert gcs.request_list(ts=2) == []
    assert gcs.send(mavlink.MAVLink_mission_clear_all_message(3, 1, 255)) == []
    assert gcs.send(mavlink.MAVLink_mission_set_current_message(2, 1, 1)) == []
    assert not bench.server.busy and len(bench.server.items(0)) == 2 and bench.server.current_seq == 0


def test_broadcast_is_answered_for_a_download_but_not_for_an_upload():
    bench = Bench()
    gcs = bench.client()
    assert _types(gcs.request_list(ts=0, tc=0)) == ["MISSION_COUNT"]
    assert gcs.count(1, ts=0) == []
    assert _types(gcs.count(1, tc=190)) == ["MISSION_REQUEST_INT"]  # MAV_COMP_ID_MISSIONPLANNER, as PX4


def test_non_mission_messages_are_ignored():
    bench = Bench()
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    assert bench.client().send(hb) == []


# -- onboard API -------------------------------------------------------------------------------

def test_replace_renumbers_stores_and_notifies():
    bench = Bench()
    items = [dataclasses.replace(it, seq=9, mission_type=0) for it in waypoints(3, 1)]
    bench.server.replace(1, items)
    stored = bench.server.items(1)
    assert [it.seq for it in stored] == [0, 1, 2] and {it.mission_type for it in stored} == {1}
    assert bench.changes == [(1, stored)]
    assert [_as_item(m) for m in bench.client().download(1)] == stored
    with pytest.raises(ValueError):
        bench.server.replace(5, [])

