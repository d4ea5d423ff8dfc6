"""Parameters through the ground link (contract §7): the full list, refused sets, and a gain change in
flight that the controllers take without a jump.
"""

from __future__ import annotations

import math
import struct
from collections import Counter

import pytest

from mavlink_dialect import mavlink as M

REAL32, INT32 = M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32


def as_int32(wire: float) -> int:
    return struct.unpack("<i", struct.pack("<f", wire))[0]


def test_param_request_list_sends_every_parameter_once_with_a_consistent_count(ground_sim):
    # Given the vehicle's parameter store
    sim = ground_sim
    n = len(sim.params)
    # When MAVSDK / QGC send PARAM_REQUEST_LIST
    mark = sim.send(M.MAVLink_param_request_list_message(1, 1))
    sim.fly(1.0)
    values = sim.replies("PARAM_VALUE", mark)
    # Then every parameter arrives exactly once, with param_count = the total and indices 0..count-1
    assert len(values) == n
    assert {v.param_count for v in values} == {n}
    assert sorted(v.param_index for v in values) == list(range(n))
    names = Counter(v.param_id for v in values)
    assert set(names.values()) == {1} and set(names) == {name for name, _ in sim.params.items()}
    # And the types and values are PX4's (REAL32 as is, INT32 bytewise)
    by_name = {v.param_id: v for v in values}
    assert by_name["MIS_TAKEOFF_ALT"].param_type == REAL32
    assert by_name["MIS_TAKEOFF_ALT"].param_value == pytest.approx(sim.params["MIS_TAKEOFF_ALT"])
    assert by_name["SYS_AUTOSTART"].param_type == INT32 and as_int32(by_name["SYS_AUTOSTART"].param_value) == 4001
    # And the GCS link got the same list
    assert len(sim.replies("PARAM_VALUE", mark, "gcs")) == n


def test_param_request_read_by_name_and_index_and_unknown_name(ground_sim):
    sim = ground_sim
    # When MIS_TAKEOFF_ALT is read by name (index -1, as MAVSDK does)
    mark = sim.send(M.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    sim.fly(0.02)
    v = sim.replies("PARAM_VALUE", mark)[0]
    # Then one PARAM_VALUE with its index; reading that index gives the same parameter
    assert v.param_id == "MIS_TAKEOFF_ALT" and v.param_value == pytest.approx(2.0)
    mark = sim.send(M.MAVLink_param_request_read_message(1, 1, b"", v.param_index))
    sim.fly(0.02)
    assert sim.replies("PARAM_VALUE", mark)[0].param_id == "MIS_TAKEOFF_ALT"
    # And an unknown name gets PARAM_ERROR DOES_NOT_EXIST at once
    mark = sim.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    sim.fly(0.02)
    errors = sim.replies("PARAM_ERROR", mark)
    assert errors and errors[0].error == 1 and not sim.replies("PARAM_VALUE", mark)


@pytest.mark.parametrize("name, value, ptype", [
    ("MIS_TAKEOFF_ALT", 100.0, REAL32),
    ("MIS_TAKEOFF_ALT", 0.0, REAL32),
    ("MIS_TAKEOFF_ALT", math.nan, REAL32),
    ("NAV_DLL_ACT", 9, INT32),
    ("COM_DL_LOSS_T", 1.0, REAL32),
    ("POS_X_P", -6.0, REAL32),  # the sign flip that diverges (tests/autopilot/test_core.py)
    ("POS_Y_P", 6.0, REAL32),
    ("ATT_Y_P", 2.0, REAL32),
])
def test_param_set_out_of_range_keeps_the_old_value_and_answers_param_error(ground_sim, name, value, ptype):
    # Given a parameter with its declared range
    sim = ground_sim
    old = sim.params[name]
    # When PARAM_SET brings a value outside it
    mark = sim.param_set(name, value, ptype)
    # Then PARAM_ERROR VALUE_OUT_OF_RANGE (2) comes back to the sender, then PARAM_VALUE with the old value
    # (MAVSDK compares the echo), and a STATUSTEXT says why; the store is unchanged
    errors = sim.replies("PARAM_ERROR", mark)
    assert errors and errors[0].error == 2 and errors[0].param_id == name
    assert (errors[0].target_system, errors[0].target_component) == (245, 190)
    echo = [v for v in sim.replies("PARAM_VALUE", mark) if v.param_id == name]
    assert echo
    got = as_int32(echo[0].param_value) if ptype == INT32 else echo[0].param_value
    assert got == pytest.approx(old)
    assert any(name in t for t in sim.texts(mark))
    assert sim.params[name] == old


def test_param_set_in_range_is_echoed_with_the_same_value_and_type(ground_sim):
    sim = ground_sim
    mark = sim.param_set("MIS_TAKEOFF_ALT", 2.5, REAL32)
    echo = [v for v in sim.replies("PARAM_VALUE", mark) if v.param_id == "MIS_TAKEOFF_ALT"]
    assert echo and echo[0].param_type == REAL32 and echo[0].param_value == pytest.approx(2.5)
    assert sim.params["MIS_TAKEOFF_ALT"] == 2.5


def test_a_param_set_on_the_api_link_is_broadcast_to_the_gcs_link(ground_sim):
    # Given QGC connected on the GCS link and MAVSDK on the API link
    sim = ground_sim
    # When MAVSDK sets MIS_TAKEOFF_ALT
    mark = sim.param_set("MIS_TAKEOFF_ALT", 2.5, REAL32, link="api")
    # Then the GCS link sees the new value too
    echo = [v for v in sim.replies("PARAM_VALUE", mark, "gcs") if v.param_id == "MIS_TAKEOFF_ALT"]
    assert echo and echo[0].param_value == pytest.approx(2.5)


def test_a_gain_change_in_flight_is_taken_without_a_jump(air_sim):
    # Given a vehicle hovering steadily
    sim = air_sim
    before = []
    sim.fly(2.0, hook=lambda s: before.append(s.truth_pos))
    ref = before[-1]
    wander = max(math.dist(p, ref) for p in before[len(before) // 2:])
    # When ATT_RP_P (and then POS_Z_P) is changed over PARAM_SET in flight
    after = []
    mark = sim.param_set("ATT_RP_P", 7.0)
    sim.fly(2.0, hook=lambda s: after.append(s.truth_pos))
    sim.param_set("POS_Z_P", 6.0)
    sim.fly(2.0, hook=lambda s: after.append(s.truth_pos))
    # Then both are applied (echoed, in the store) and the vehicle keeps hovering: no integrator reset or
    # controller restart shows up as a position jump of more than 1 cm
    assert any(v.param_id == "ATT_RP_P" for v in sim.replies("PARAM_VALUE", mark))
    assert sim.params["ATT_RP_P"] == 7.0 and sim.params["POS_Z_P"] == 6.0
    assert sim.core.attitude.kp == 7.0  # the attitude loop runs with the new gain (FlightCore.apply_params)
    jump = max(math.dist(p, ref) for p in after)
    assert jump < 0.01, (jump, wander)
    assert sim.armed and sim.nav == "LOITER"
