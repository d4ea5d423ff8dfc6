"""The MAVLink parameter service (autopilot/mavlink/param_service.py), sans-IO with fake time.

Pinned (module docstring): list streaming with stable indices and a consistent count, rate-limited
per poll and restartable; reads by name and by index; PARAM_ERROR for unknown names; PARAM_SET
bytewise for INT32, REAL32 echoed bit-identical; rejections (range, NaN/inf, type) keep the old
value and answer PARAM_ERROR + old PARAM_VALUE + STATUSTEXT; only our target is served;
persistence in QGroundControl's .params format, atomic, with bad lines reported and skipped.

Every request travels as a real MAVLink 2 frame from the ground station (245/190) and every reply
back, so headers, field encoding and truncation are exercised too.
"""

from __future__ import annotations

import math
import random
import struct

import pytest

from autopilot import params as params_module
from autopilot.mavlink.param_service import (
    PARAM_ERROR_DOES_NOT_EXIST,
    PARAM_ERROR_TYPE_MISMATCH,
    PARAM_ERROR_VALUE_OUT_OF_RANGE,
    ParamService,
    decode_param_id,
    encode_param_id,
    format_float32,
    format_params_file,
    int32_to_wire,
    parse_params_file,
    to_float32,
    wire_to_int32,
)
from autopilot.params import PARAM_DEFS, TUNED, ParamDef, ParamStore
from mavlink_dialect import Codec, mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
GCS_SYS, GCS_COMP = 245, 190


def f32_bits(x: float) -> bytes:
    return struct.pack("<f", x)


class Link:
    """A ground station and the service, connected through real frames."""

    def __init__(self, svc: ParamService):
        self.svc = svc
        self.gcs = Codec(GCS_SYS, GCS_COMP)
        self.ap = Codec(1, 1)
        self.now_us = 0
        self.last_frames: bytes = b""

    def _deliver(self, replies: list) -> list:
        data = b"".join(self.ap.pack(m) for m in replies)
        self.last_frames = data
        out = self.gcs.parse(data, final=True)
        assert len(out) == len(replies)
        return out

    def send(self, msg) -> list:
        (received,) = self.ap.parse(self.gcs.pack(msg), final=True)
        assert received.get_srcSystem() == GCS_SYS
        self.now_us += 1000
        return self._deliver(self.svc.handle(received, self.now_us))

    def poll(self) -> list:
        self.now_us += 1000
        return self._deliver(self.svc.poll(self.now_us))

    # requests
    def request_list(self, ts=1, tc=1):
        return self.send(mavlink.MAVLink_param_request_list_message(ts, tc))

    def read(self, name: str = "", index: int = -1, ts=1, tc=1):
        return self.send(mavlink.MAVLink_param_request_read_message(ts, tc, name.encode(), index))

    def set(self, name: str, value: float, ptype: int = REAL32, ts=1, tc=1):
        return self.send(mavlink.MAVLink_param_set_message(ts, tc, name.encode(), value, ptype))

    def set_int(self, name: str, value: int, ts=1, tc=1):
        return self.set(name, int32_to_wire(value), INT32, ts, tc)


def types(msgs) -> list[str]:
    return [m.get_type() for m in msgs]


def value_of(m) -> float:
    return wire_to_int32(m.param_value) if m.param_type == INT32 else m.param_value


@pytest.fixture
def store():
    return ParamStore("tuned")


@pytest.fixture
def changes():
    return []


@pytest.fixture
def link(store, changes, tmp_path):
    svc = ParamService(store, tmp_path / "params" / "vehicle.params",
                       on_change=lambda n, v: changes.append((n, v)), per_poll=7)
    return Link(svc)


# -- list ---------------------------------------------------------------------------------------

def test_list_streams_every_parameter_once_in_index_order_rate_limited(link, store):
    assert link.request_list() == []
    assert link.svc.streaming
    seen, polls = [], 0
    while True:
        batch = link.poll()
        if not batch:
            break
        polls += 1
        assert len(batch) <= 7
        seen += batch
    n = len(store)
    assert polls == math.ceil(n / 7)
    assert [m.param_index for m in seen] == list(range(n))
    assert {m.param_count for m in seen} == {n}
    assert [m.param_id for m in seen] == [name for name, _ in store.items()]
    for m in seen:
        d = params_module.DEFS_BY_NAME[m.param_id]
        assert m.param_type == (INT32 if d.type == "int32" else REAL32)
        assert value_of(m) == pytest.approx(store.get(m.param_id), rel=1e-6)
    assert not link.svc.streaming
    assert link.poll() == []


def test_new_list_request_restarts_and_reads_interleave(link, store):
    link.request_list()
    first = link.poll()
    assert [m.param_index for m in first] == list(range(7))
    (mid,) = link.read("ATT_RP_P")  # a read in the middle of the stream
    assert mid.param_id == "ATT_RP_P"
    assert [m.param_index for m in link.poll()] == list(range(7, 14))
    link.request_list()  # restart
    assert [m.param_index for m in link.poll()] == list(range(7))


def test_list_for_another_target_is_ignored(link):
    assert link.request_list(ts=2) == []
    assert link.poll() == []
    assert link.request_list(ts=0, tc=0) == []  # broadcast is ours
    assert len(link.poll()) == 7


# -- read ---------------------------------------------------------------------------------------

def test_read_by_name(link, store):
    (m,) = link.read("EST_AID")
    assert m.get_type() == "PARAM_VALUE"
    assert (m.param_id, m.param_type, m.param_count) == ("EST_AID", INT32, len(store))
    assert m.param_index == [n for n, _ in store.items()].index("EST_AID")
    assert wire_to_int32(m.param_value) == 0
    (m,) = link.read("ATT_RP_P")
    assert (m.param_type, f32_bits(m.param_value)) == (REAL32, f32_bits(5.5))


def test_read_by_index_ignores_the_name(link, store):
    names = [n for n, _ in store.items()]
    (m,) = link.read("", index=3)
    assert (m.param_id, m.param_index) == (names[3], 3)
    (m,) = link.read("ATT_RP_P", index=0)  # PX4: index >= 0 wins
    assert m.param_id == names[0]
    (err,) = link.read("", index=len(store))
    assert (err.get_type(), err.error, err.param_index) == ("PARAM_ERROR", PARAM_ERROR_DOES_NOT_EXIST, len(store))


def test_unknown_name_gets_param_error_only(link, store):
    out = link.read("NO_SUCH_PARAM")
    assert types(out) == ["PARAM_ERROR"]
    (err,) = out
    assert (err.target_system, err.target_component) == (GCS_SYS, GCS_COMP)
    assert (err.param_id, err.param_index, err.error) == ("NO_SUCH_PARAM", -1, PARAM_ERROR_DOES_NOT_EXIST)
    before = store.as_dict()
    out = link.set("NO_SUCH_PARAM", 1.0)
    assert types(out) == ["PARAM_ERROR"] and out[0].error == PARAM_ERROR_DOES_NOT_EXIST
    assert store.as_dict() == before


def test_messages_for_another_target_are_ignored(link, store, changes):
    assert link.read("ATT_RP_P", ts=2) == []
    assert link.read("ATT_RP_P", tc=100) == []
    assert link.set("ATT_RP_P", 7.0, ts=2) == []
    assert link.set("ATT_RP_P", 7.0, tc=190) == []
    assert store.get("ATT_RP_P") == 5.5 and changes == []
    assert types(link.read("ATT_RP_P", ts=0, tc=0)) == ["PARAM_VALUE"]
    assert link.svc.handle(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0) == []


# -- set ----------------------------------------------------------------------------------------

def test_set_float_accepted_echoes_calls_back_and_saves(link, store, changes):
    (m,) = link.set("ATT_RP_P", 7.25)
    assert (m.get_type(), m.param_id, m.param_type) == ("PARAM_VALUE", "ATT_RP_P", REAL32)
    assert m.param_value == 7.25
    assert m.param_count == len(store)
    assert store.get("ATT_RP_P") == 7.25
    assert changes == [("ATT_RP_P", 7.25)]
    saved = dict((n, v) for n, v, _ in parse_params_file(link.svc.save_path.read_text()))
    assert saved["ATT_RP_P"] == 7.25
    assert len(saved) == len(store)
    assert not list(link.svc.save_path.parent.glob("*.tmp"))


def test_set_int32_bytewise(link, store, changes):
    wire = int32_to_wire(1)
    assert wire != 1.0 and 0 < wire < 1e-44  # the bit pattern of 1 is a tiny denormal
    (m,) = link.set("EST_AID", wire, INT32)
    assert (m.param_type, wire_to_int32(m.param_value)) == (INT32, 1)
    assert f32_bits(m.param_value) == struct.pack("<i", 1)
    assert store.get("EST_AID") == 1 and isinstance(store.get("EST_AID"), int)
    assert changes == [("EST_AID", 1)]
    (m,) = link.set_int("SCH_JNT_HZ", 1000)
    assert wire_to_int32(m.param_value) == 1000 and store.get("SCH_JNT_HZ") == 1000


@pytest.mark.parametrize("value", [5.25, 0.3, 2.11, -2.0, 1e-3])
def test_mavsdk_style_real32_set_echo_is_bit_identical(link, store, value):
    """MAVSDK declares success only if the echoed value and type equal what it sent."""
    sent = to_float32(value)
    name = "ATT_Y_P" if value <= 0 else "POS_Z_P"  # ranges [-100, 0] and [0, 100]
    (m,) = link.set(name, sent, REAL32)
    assert m.param_type == REAL32
    assert f32_bits(m.param_value) == f32_bits(sent)
    # and on the wire: the frame carries exactly the 4 bytes that were sent
    assert f32_bits(sent) in link.last_frames
    assert store.get(name) == float(format_float32(sent))  # the shortest decimal, e.g. 2.11
    (r,) = link.read(name)
    assert f32_bits(r.param_value) == f32_bits(sent)


def test_float32_of_an_upper_bound_is_accepted(link, store):
    """float32(0.1) > 0.1 as a double; the shortest-decimal rule keeps it inside [1e-12, 0.1]."""
    assert to_float32(0.1) > 0.1
    (m,) = link.set("CLIK_PINV_TOL", to_float32(0.1))
    assert m.get_type() == "PARAM_VALUE" and store.get("CLIK_PINV_TOL") == 0.1


def _assert_rejected(out, store, changes, name, old, error):
    assert types(out) == ["PARAM_ERROR", "PARAM_VALUE", "STATUSTEXT"]
    err, val, text = out
    assert (err.target_system, err.target_component) == (GCS_SYS, GCS_COMP)
    assert (err.param_id, err.param_index, err.error) == (name, -1, error)
    assert val.param_id == name and value_of(val) == pytest.approx(old)
    assert text.severity == mavlink.MAV_SEVERITY_WARNING
    assert text.text.startswith(f"param {name}: ")
    assert store.get(name) == old
    assert changes == []
    return text.text


def test_out_of_range_rejected_old_value_error_and_statustext(link, store, changes):
    out = link.set("ATT_RP_P", 1e9)
    text = _assert_rejected(out, store, changes, "ATT_RP_P", 5.5, PARAM_ERROR_VALUE_OUT_OF_RANGE)
    assert "1e+09 outside [0, 100]" in text
    assert not link.svc.save_path.exists()  # nothing accepted, nothing written
    out = link.set_int("SCH_JNT_HZ", 5)
    text = _assert_rejected(out, store, changes, "SCH_JNT_HZ", 500, PARAM_ERROR_VALUE_OUT_OF_RANGE)
    assert "5 outside [10, 2000]" in text


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_rejected(link, store, changes, value):
    out = link.set("POS_Z_P", value)
    text = _assert_rejected(out, store, changes, "POS_Z_P", TUNED["POS_Z_P"], PARAM_ERROR_VALUE_OUT_OF_RANGE)
    assert "not finite" in text


def test_wrong_type_rejected_with_type_mismatch(link, store, changes):
    out = link.set("EST_AID", 1.0, REAL32)  # an INT32 parameter sent as a float
    text = _assert_rejected(out, store, changes, "EST_AID", 0, PARAM_ERROR_TYPE_MISMATCH)
    assert "REAL32" in text and "INT32" in text
    assert out[1].param_type == INT32
    out = link.set_int("ATT_RP_P", 6)  # a float parameter sent as INT32
    _assert_rejected(out, store, changes, "ATT_RP_P", 5.5, PARAM_ERROR_TYPE_MISMATCH)
    out = link.set("ATT_RP_P", 6.0, mavlink.MAV_PARAM_TYPE_REAL64)
    _assert_rejected(out, store, changes, "ATT_RP_P", 5.5, PARAM_ERROR_TYPE_MISMATCH)


# -- persistence --------------------------------------------------------------------------------

def test_a_new_service_on_the_same_file_loads_the_saved_values(link, tmp_path):
    link.set("ATT_RP_P", 0.3)
    link.set_int("EST_AID", 1)
    store2 = ParamStore("tuned")
    svc2 = ParamService(store2, link.svc.save_path)
    assert svc2.load() == []
    assert store2.get("ATT_RP_P") == 0.3
    assert store2.get("EST_AID") == 1
    assert store2.as_dict() == link.svc.store.as_dict()


def test_load_reports_and_skips_bad_lines(tmp_path):
    path = tmp_path / "p.params"
    path.write_text(
        "# Onboard parameters for Vehicle 1\n"
        "1\t1\tATT_RP_D\t0.25\t9\n"
        "1\t1\tNO_SUCH_PARAM\t1\t9\n"
        "1\t1\tATT_RP_P\t1e9\t9\n"
        "1\t1\tEST_AID\t1\t9\n"
        "this line is garbage\n"
        "1\t1\tPOS_Z_P\tabc\t9\n"
        "\n"
        "1\t1\tJNT_GFF\t1\t6\n"
    )
    store = ParamStore("paper")
    warnings = ParamService(store, path).load()
    assert len(warnings) == 5, warnings
    joined = "\n".join(warnings)
    for needle in ("line 3", "NO_SUCH_PARAM", "line 4", "ATT_RP_P", "line 5", "EST_AID", "line 6", "line 7"):
        assert needle in joined
    assert store.get("ATT_RP_D") == 0.25 and store.get("JNT_GFF") == 1
    assert store.get("ATT_RP_P") == 5.0 and store.get("EST_AID") == 0 and store.get("POS_Z_P") == 10.0


def test_load_without_file_is_a_no_op(tmp_path):
    store = ParamStore()
    assert ParamService(store, tmp_path / "absent.params").load() == []
    assert ParamService(store, None).load() == []
    assert store.as_dict() == ParamStore().as_dict()


def test_parse_params_file_raises_on_bad_lines_unless_collecting():
    with pytest.raises(ValueError, match="line 2"):
        parse_params_file("# x\n1 1 ATT_RP_P\n")
    errors: list[str] = []
    assert parse_params_file("1\t1\tA_B\t1.5\t9\n1 1 X\n", errors) == [("A_B", 1.5, 9)]
    assert len(errors) == 1


def test_format_parse_round_trip_of_the_whole_store_is_float32_exact():
    store = ParamStore("tuned")
    rng = random.Random(7)
    for d in PARAM_DEFS:  # awkward values: no short decimal, anywhere in range
        if d.type == "float":
            store.set(d.name, to_float32(d.min + (d.max - d.min) * rng.uniform(0.01, 0.99)))
    text = format_params_file(store, 1, 1)
    lines = [ln for ln in text.splitlines() if not ln.startswith("#")]
    assert all(ln.count("\t") == 4 for ln in lines)
    rows = parse_params_file(text)
    assert [r[0] for r in rows] == [n for n, _ in store.items()]
    for (name, value, ptype), d in zip(rows, PARAM_DEFS):
        assert ptype == (INT32 if d.type == "int32" else REAL32)
        if ptype == INT32:
            assert value == store.get(name) and isinstance(value, int)
        else:
            assert f32_bits(value) == f32_bits(store.get(name)), name


def test_format_float32_is_shortest_and_exact():
    assert format_float32(2.11) == "2.11"
    assert format_float32(to_float32(0.1)) == "0.1"
    assert format_float32(1e-6) == "1e-06"
    rng = random.Random(1)
    for _ in range(5000):
        f = struct.unpack("<f", struct.pack("<I", rng.getrandbits(32)))[0]
        if math.isfinite(f):
            assert f32_bits(float(format_float32(f))) == f32_bits(f)


# -- names of 16 characters ---------------------------------------------------------------------

def test_param_id_helpers_at_16_characters():
    name = "ABCDEFGHIJKLMNOP"
    assert encode_param_id(name) == name.encode()  # no NUL terminator
    assert decode_param_id(name.encode()) == name
    assert decode_param_id(name) == name
    assert decode_param_id(b"AB\x00\x00junk") == "AB"
    with pytest.raises(ValueError):
        encode_param_id(name + "Q")


def test_16_character_name_travels_without_nul(monkeypatch, tmp_path):
    long_def = ParamDef("AM_GRIP_FORCE_NM", "float", 1.0, "N m", 0.0, 10.0, "test-only", "arm")
    assert len(long_def.name) == 16
    monkeypatch.setattr(params_module, "PARAM_DEFS", PARAM_DEFS + (long_def,))
    monkeypatch.setattr(params_module, "DEFS_BY_NAME", {**params_module.DEFS_BY_NAME, long_def.name: long_def})
    store = ParamStore()
    link = Link(ParamService(store, tmp_path / "p.params"))
    (m,) = link.read(long_def.name)
    # PARAM_VALUE payload: ... param_id[16] then param_type: the name runs straight into the type byte
    assert long_def.name.encode() + bytes([REAL32]) in link.last_frames
    assert (m.param_id, m.param_index) == (long_def.name, len(store) - 1)
    (m,) = link.set(long_def.name, 2.5)
    assert m.param_id == long_def.name and store.get(long_def.name) == 2.5
    store2 = ParamStore()
    assert ParamService(store2, tmp_path / "p.params").load() == []
    assert store2.get(long_def.name) == 2.5
