"""gcs.protocol without sockets: the client state machines driven by messages and fake time, against
the autopilot's own sans-IO services (MissionServer, ParamService) where those exist."""

from __future__ import annotations

import math
import struct

import pytest

from autopilot.mavlink.mission_service import MissionServer
from autopilot.mavlink.param_service import ParamService
from autopilot.params import DEFS_BY_NAME, ParamStore
from gcs.plan import read_plan, to_mission_items
from gcs.protocol import (CommandTransaction, MissionClear, MissionDownload, MissionItem, MissionUpload, ParamList,
                          ParamRead, ParamSet, decode_param, encode_param, format_float32)
from mavlink_dialect import Codec, mavlink as M

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
VEHICLE = 7
NAN = math.nan


class Wire:
    """Messages through real MAVLink framing both ways (so they carry source ids), with optional loss."""

    def __init__(self, sysid: int = VEHICLE):
        self.gcs = Codec(255, 190)
        self.vehicle = Codec(sysid, 1)
        self.sent_to_vehicle: list = []

    def up(self, msgs, drop=lambda m: False) -> list:
        out = []
        for m in msgs:
            parsed = self.vehicle.parse(self.gcs.pack(m), final=True)
            self.sent_to_vehicle.extend(parsed)
            out.extend(p for p in parsed if not drop(p))
        return out

    def down(self, msgs, drop=lambda m: False) -> list:
        out = []
        for m in msgs:
            out.extend(p for p in self.gcs.parse(self.vehicle.pack(m), final=True) if not drop(p))
        return out


def drive(txn, server, *, drop_up=lambda m: False, drop_down=lambda m: False, t_max_s: float = 30.0,
          step_s: float = 0.01):
    """Run a transaction against a sans-IO vehicle service (handle(msg, now_us) / poll(now_us)) on fake time."""
    wire = Wire()
    now = 100.0
    to_vehicle = wire.up(txn.start(now), drop_up)
    while not txn.done and now < 100.0 + t_max_s:
        replies = []
        for m in to_vehicle:
            replies += server.handle(m, int(now * 1e6))
        replies += server.poll(int(now * 1e6))
        to_vehicle = []
        for m in wire.down(replies, drop_down):
            to_vehicle += wire.up(txn.handle(m, now), drop_up)
            if txn.done:
                break
        now += step_s
        to_vehicle += wire.up(txn.poll(now), drop_up)
    return txn, wire, now - 100.0


# -- commands -----------------------------------------------------------------------------------------

def _ack(wire: Wire, result: int, command: int = M.MAV_CMD_COMPONENT_ARM_DISARM, target_system: int = 255,
         progress: int = 0):
    return wire.down([M.MAVLink_command_ack_message(command, result, progress, 0, target_system, 190)])[0]


def _text(wire: Wire, text: str, severity: int = M.MAV_SEVERITY_WARNING):
    return wire.down([M.MAVLink_statustext_message(severity, text.encode())])[0]


def arm_txn() -> CommandTransaction:
    return CommandTransaction(VEHICLE, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, NAN, NAN, NAN, NAN, NAN], "arm")


def test_command_accepted():
    t, w = arm_txn(), Wire()
    (msg,) = w.up(t.start(0.0))
    assert msg.get_type() == "COMMAND_LONG" and msg.command == 400 and msg.confirmation == 0
    assert (msg.target_system, msg.target_component, msg.param1) == (VEHICLE, 1, 1.0)
    assert math.isnan(msg.param3)
    assert t.handle(_ack(w, M.MAV_RESULT_ACCEPTED), 0.1) == []
    assert t.ok and t.result == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("text_first", [False, True])
def test_command_denied_names_the_result_and_the_statustext(text_first):
    t, w = arm_txn(), Wire()
    t.start(0.0)
    msgs = [_ack(w, M.MAV_RESULT_DENIED), _text(w, "Arming denied: no GPS")]
    for m in (msgs[::-1] if text_first else msgs):
        t.handle(m, 0.1)
    assert t.done and not t.ok
    assert t.error == "arm: command denied: MAV_RESULT_DENIED (Arming denied: no GPS)"


def test_command_denied_without_statustext_waits_briefly_then_fails():
    t, w = arm_txn(), Wire()
    t.start(0.0)
    t.handle(_text(w, "Takeoff complete", M.MAV_SEVERITY_INFO), 0.05)  # not a reason: INFO
    t.handle(_ack(w, M.MAV_RESULT_TEMPORARILY_REJECTED), 0.1)
    assert not t.done
    assert t.poll(0.2) == [] and not t.done
    t.poll(0.41)
    assert t.error == "arm: command denied: MAV_RESULT_TEMPORARILY_REJECTED"


def test_command_retries_like_mavsdk_then_times_out():
    t, w = arm_txn(), Wire()
    sent = w.up(t.start(0.0))
    now = 0.0
    while not t.done:
        now = round(now + 0.01, 2)
        sent += w.up(t.poll(now))
    assert [m.confirmation for m in sent] == [0, 1, 2, 3]
    assert now == pytest.approx(2.0)
    assert t.error == "arm: no COMMAND_ACK from vehicle 7 after 4 attempts (2 s)"


def test_command_ignores_other_acks_and_in_progress_extends_the_wait():
    t, w = arm_txn(), Wire()
    t.start(0.0)
    t.handle(_ack(w, M.MAV_RESULT_ACCEPTED, command=M.MAV_CMD_NAV_LAND), 0.1)  # another command
    t.handle(_ack(w, M.MAV_RESULT_ACCEPTED, target_system=245), 0.1)  # for another ground station
    other = Wire(sysid=8)
    t.handle(_ack(other, M.MAV_RESULT_ACCEPTED), 0.1)  # another vehicle
    assert not t.done
    t.handle(_ack(w, M.MAV_RESULT_IN_PROGRESS, progress=40), 0.2)
    assert t.progress == 40
    for now in (0.7, 1.2, 2.5, 3.1):
        assert t.poll(now) == []  # no retransmission while in progress
    t.handle(_ack(w, M.MAV_RESULT_ACCEPTED), 3.1)
    assert t.ok and t.attempts == 1


def test_command_int_carries_frame_and_scaled_xy():
    t = CommandTransaction(VEHICLE, 1, 45080, [0, 0, NAN, NAN, 473977420, 85455940, 3.0], frame=3)
    (m,) = Wire().up(t.start(0.0))
    assert m.get_type() == "COMMAND_INT" and (m.frame, m.x, m.y, m.z) == (3, 473977420, 85455940, 3.0)


# -- missions against the autopilot's MissionServer -------------------------------------------------------

def paper_items() -> list[MissionItem]:
    return to_mission_items(read_plan(REPO / "missions" / "paper_reach.plan"))


def keys(items) -> list[tuple]:
    """As the items arrive (params and z float32)."""
    w = Wire()
    return [MissionItem.from_message(w.up([i.to_message(VEHICLE, 1)])[0]).key() for i in items]


def stored(server) -> list[tuple]:
    return [MissionItem(i.seq, i.frame, i.command, i.current, i.autocontinue, i.param1, i.param2, i.param3,
                        i.param4, i.x, i.y, i.z, i.mission_type).key() for i in server.items(0)]


def test_mission_upload_against_the_autopilot_server():
    server = MissionServer(VEHICLE, 1)
    t, wire, _ = drive(MissionUpload(VEHICLE, 1, items=paper_items()), server)
    assert t.ok and t.progress == 1.0
    assert stored(server) == keys(paper_items())
    types = [m.get_type() for m in wire.sent_to_vehicle]
    assert types == ["MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM_INT", "MISSION_ITEM_INT"]


def test_mission_upload_survives_lost_messages():
    server = MissionServer(VEHICLE, 1)
    lost = {"count": 1, "item1": 1, "req2": 1}

    def drop_up(m):
        if m.get_type() == "MISSION_COUNT" and lost["count"]:
            lost["count"] -= 1
            return True
        if m.get_type() == "MISSION_ITEM_INT" and m.seq == 1 and lost["item1"]:
            lost["item1"] -= 1
            return True
        return False

    def drop_down(m):
        if m.get_type() == "MISSION_REQUEST_INT" and m.seq == 2 and lost["req2"]:
            lost["req2"] -= 1
            return True
        return False

    t, _, _ = drive(MissionUpload(VEHICLE, 1, items=paper_items()), server, drop_up=drop_up, drop_down=drop_down)
    assert t.ok, t.error
    assert stored(server) == keys(paper_items())
    assert lost == {"count": 0, "item1": 0, "req2": 0}


def test_mission_upload_rejection_carries_the_reason():
    server = MissionServer(VEHICLE, 1, validate=lambda t, items: (M.MAV_MISSION_UNSUPPORTED,
                                                                   "item 1: command 45080 not supported"))
    t, _, _ = drive(MissionUpload(VEHICLE, 1, items=paper_items()), server)
    assert t.done and not t.ok
    assert t.error == "mission upload: rejected: MAV_MISSION_UNSUPPORTED (item 1: command 45080 not supported)"
    assert server.items(0) == []


def test_mission_upload_to_a_silent_vehicle_times_out():
    class Silent:
        def handle(self, m, now_us):
            return []

        def poll(self, now_us):
            return []

    t, wire, elapsed = drive(MissionUpload(VEHICLE, 1, items=paper_items()), Silent())
    assert t.error == "mission upload: no answer from vehicle 7 after 4 attempts"
    assert [m.get_type() for m in wire.sent_to_vehicle] == ["MISSION_COUNT"] * 4
    assert elapsed == pytest.approx(2.0, abs=0.02)


def test_mission_download_and_clear():
    server = MissionServer(VEHICLE, 1)
    server.replace(0, [_server_item(it) for it in paper_items()])
    lost = {"item0": 1}

    def drop_down(m):
        if m.get_type() == "MISSION_ITEM_INT" and m.seq == 0 and lost["item0"]:
            lost["item0"] -= 1
            return True
        return False

    t, wire, _ = drive(MissionDownload(VEHICLE, 1), server, drop_down=drop_down)
    assert t.ok, t.error
    assert [i.key() for i in t.items] == keys(paper_items())
    assert math.isnan(t.items[0].param1)  # NaN travels as NaN
    assert wire.sent_to_vehicle[-1].get_type() == "MISSION_ACK" and wire.sent_to_vehicle[-1].type == 0
    t, _, _ = drive(MissionClear(VEHICLE, 1), server)
    assert t.ok and server.items(0) == []
    t, _, _ = drive(MissionDownload(VEHICLE, 1), server)
    assert t.ok and t.items == []


def _server_item(it: MissionItem):
    from autopilot.mavlink.mission_service import MissionItem as ServerItem

    return ServerItem(seq=it.seq, frame=it.frame, command=it.command, current=it.current,
                      autocontinue=it.autocontinue, param1=it.param1, param2=it.param2, param3=it.param3,
                      param4=it.param4, x=it.x, y=it.y, z=it.z, mission_type=it.mission_type)


# -- parameters against the autopilot's ParamService --------------------------------------------------------

def param_service() -> ParamService:
    return ParamService(ParamStore(), system_id=VEHICLE, component_id=1)


def an_int_param() -> tuple[str, int]:
    store = ParamStore()
    for name, value in store.items():
        if DEFS_BY_NAME[name].type == "int32" and int(value) not in (0, 1):
            return name, int(value)
    for name, value in store.items():
        if DEFS_BY_NAME[name].type == "int32":
            return name, int(value)
    raise AssertionError("no int32 parameter")


def test_param_read_float_and_int_bytewise():
    svc = param_service()
    t, _, _ = drive(ParamRead(VEHICLE, 1, name="MIS_TAKEOFF_ALT"), svc)
    assert t.ok and t.param.ptype == M.MAV_PARAM_TYPE_REAL32
    assert t.param.value == pytest.approx(svc.store.get("MIS_TAKEOFF_ALT"))
    name, value = an_int_param()
    t, _, _ = drive(ParamRead(VEHICLE, 1, name=name), svc)
    assert t.ok and t.param.ptype == M.MAV_PARAM_TYPE_INT32 and t.param.value == value


def test_param_unknown_name_fails_at_once():
    t, _, elapsed = drive(ParamRead(VEHICLE, 1, name="NO_SUCH_PARAM"), param_service())
    assert t.error == "parameter NO_SUCH_PARAM: does not exist"
    assert elapsed < 0.1


def test_param_set_float_int_and_rejection():
    svc = param_service()
    t, _, _ = drive(ParamSet(VEHICLE, 1, name="MIS_TAKEOFF_ALT", value=2.5, ptype=9), svc)
    assert t.ok and svc.store.get("MIS_TAKEOFF_ALT") == 2.5
    name, value = an_int_param()
    d = DEFS_BY_NAME[name]
    new = int(d.max) if int(d.max) != value else int(d.min)
    t, wire, _ = drive(ParamSet(VEHICLE, 1, name=name, value=new, ptype=6), svc)
    assert t.ok and svc.store.get(name) == new
    sent = [m for m in wire.sent_to_vehicle if m.get_type() == "PARAM_SET"][0]
    assert struct.pack("<f", sent.param_value) == struct.pack("<i", new)  # bytewise, as PX4
    t, _, _ = drive(ParamSet(VEHICLE, 1, name="MIS_TAKEOFF_ALT", value=1000.0, ptype=9), svc)
    assert t.error.startswith("parameter MIS_TAKEOFF_ALT: value out of range (param MIS_TAKEOFF_ALT: 1000 outside")
    assert svc.store.get("MIS_TAKEOFF_ALT") == 2.5


def test_param_list_recovers_lost_values():
    svc = param_service()
    n = len(list(svc.store.items()))
    lost = set(range(3, n, 7))

    def drop_down(m):
        if m.get_type() == "PARAM_VALUE" and m.param_index in lost:
            lost.discard(m.param_index)
            return True
        return False

    t, wire, _ = drive(ParamList(VEHICLE, 1), svc, drop_down=drop_down)
    assert t.ok, t.error
    assert t.count == n and [p.index for p in t.sorted()] == list(range(n))
    assert {p.name: p.value for p in t.sorted()} == pytest.approx(dict(svc.store.items()))
    rereads = [m for m in wire.sent_to_vehicle if m.get_type() == "PARAM_REQUEST_READ"]
    assert rereads and all(m.param_index >= 0 for m in rereads)


@pytest.mark.parametrize("ptype,value", [(1, 200), (2, -100), (3, 60000), (4, -30000), (5, 4_000_000_000),
                                         (6, -123456), (9, 2.5)])
def test_param_encoding_round_trip(ptype, value):
    assert decode_param(encode_param(value, ptype), ptype) == value
    assert decode_param(encode_param(value, ptype, bytewise=False), ptype, bytewise=False) == pytest.approx(value)


def test_float_formatting():
    assert [format_float32(v) for v in (10.0, 2.11, 1e-5, 0.1, 123456789.0)] == \
        ["10", "2.11", "1e-05", "0.1", "123456790"]
