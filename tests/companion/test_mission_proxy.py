"""The vehicle's mission with end-effector waypoints, against the autopilot in its flight-controller
role (which, like PX4, refuses the dialect's item): the companion's proxy and mission executive."""

from __future__ import annotations

import math

import pytest
from framing import framed
from fake_fc import MISSION, OFFBOARD
from mavlink_dialect import mavlink as M

from autopilot.params import ParamStore
from autopilot.vehicle import Vehicle
from companion.mission_proxy import PLACEHOLDER_DELAY_S, MissionProxy, ee_item
from test_companion import Rig

GCS = (245, 190)  # MAVSDK's ground-station ids
EE = M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT


def items(pitch_deg=0.0):
    nan = math.nan
    return [
        M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_TAKEOFF, 1, 1,
                                           nan, nan, nan, nan, 0, 0, 2.0, 0),
        M.MAVLink_mission_item_int_message(1, 1, 1, M.MAV_FRAME_LOCAL_NED, EE, 0, 1, 15.0, 0.002, pitch_deg, 0.0,
                                           7759, -5000, -1.3816, 0),
        M.MAVLink_mission_item_int_message(1, 1, 2, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_LAND, 0, 1,
                                           nan, nan, nan, nan, 0, 0, 0.0, 0),
    ]


def upload(fc: Vehicle, mission, proxy: MissionProxy | None):
    """MAVSDK's upload sequence; returns (final MISSION_ACK type, replies the proxy gave the ground)."""
    to_ground = []

    def to_fc(msg):
        msg = framed(msg, *GCS)
        if proxy is not None:
            fwd, replies = proxy.from_ground(msg)
            to_ground.extend(replies)
            if fwd is None:
                return []
            msg = fwd if fwd is msg else framed(fwd, *GCS)  # the router re-frames a replaced item
        out = [framed(r, 1, 1) for r in fc.missions.handle(msg, 0)]
        return [proxy.from_fc(r) if proxy else r for r in out]

    replies = to_fc(M.MAVLink_mission_count_message(1, 1, len(mission), 0))
    for _ in range(10):
        req = [r for r in replies if r.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")]
        acks = [r for r in replies if r.get_type() == "MISSION_ACK"]
        if acks or not req:
            return (acks[0].type if acks else None), to_ground
        replies = to_fc(mission[req[0].seq])
    return None, to_ground


@pytest.fixture
def fc():
    v = Vehicle(ParamStore("tuned"), role="fc")
    return v


def test_px4_like_flight_controller_refuses_the_ee_item_but_flies_the_placeholder(fc):
    assert upload(fc, items(), None)[0] == M.MAV_MISSION_UNSUPPORTED, "the fc role refuses 45080, as PX4 does"
    proxy = MissionProxy()
    result, _ = upload(fc, items(), proxy)
    assert result == M.MAV_MISSION_ACCEPTED
    stored = fc.missions.items(0)
    assert [it.command for it in stored] == [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_DELAY, M.MAV_CMD_NAV_LAND]
    assert stored[1].frame == M.MAV_FRAME_MISSION and stored[1].param1 == PLACEHOLDER_DELAY_S
    assert list(proxy.items) == [1] and proxy.items[1].pos_ned_m == pytest.approx((0.7759, -0.5, -1.3816))
    assert proxy.items[1].hold_s == 15.0 and proxy.items[1].radius_m == pytest.approx(0.002)


def test_download_gives_the_ground_station_back_its_own_mission(fc):
    proxy = MissionProxy()
    upload(fc, items(), proxy)
    sent = items()
    got = []
    replies = [framed(r, 1, 1) for r in fc.missions.handle(framed(M.MAVLink_mission_request_list_message(1, 1, 0), *GCS), 0)]
    count = replies[0].count
    for seq in range(count):
        r = fc.missions.handle(framed(M.MAVLink_mission_request_int_message(1, 1, seq, 0), *GCS), 0)
        got.append(proxy.from_fc(framed(r[0], 1, 1)))
    assert [g.command for g in got] == [s.command for s in sent]
    assert (got[1].x, got[1].y, got[1].z, got[1].frame, got[1].param1) == (7759, -5000, pytest.approx(-1.3816), 1, 15.0)


def test_an_ee_item_the_companion_cannot_fly_is_refused_before_it_reaches_the_flight_controller(fc):
    proxy = MissionProxy(validate=lambda it: (M.MAV_MISSION_INVALID_PARAM3, "pitch outside the arm's reach")
                         if abs(it.pitch_deg) > 80 else None)
    result, replies = upload(fc, items(pitch_deg=120.0), proxy)
    ack = [r for r in replies if r.get_type() == "MISSION_ACK"]
    assert ack and ack[0].type == M.MAV_MISSION_INVALID_PARAM3 and (ack[0].target_system, ack[0].target_component) == GCS
    assert not proxy.items and not fc.missions.items(0), "nothing changed on the flight controller"
    assert isinstance(ee_item(framed(M.MAVLink_mission_item_int_message(1, 1, 0, 3, EE, 0, 1, 0, 0, 0, 0, 0, 0, 1.0, 0),
                                     *GCS)), str), "an EE waypoint needs the local frame"


def test_the_executive_takes_over_at_the_placeholder_and_hands_the_mission_back():
    r = Rig()
    r.run(1.0)
    proxy = r.c.proxy
    # The mission as MAVSDK uploads it, through the companion's proxy, acknowledged by the FC.
    proxy.from_ground(framed(M.MAVLink_mission_count_message(1, 1, 3, 0), *GCS))
    target = (0.276, 0.15, -2.0 + 0.1184)
    proxy.from_ground(framed(M.MAVLink_mission_item_int_message(1, 1, 1, M.MAV_FRAME_LOCAL_NED, EE, 0, 1, 2.0, 0.01,
                                                                0, 0, round(target[0] * 1e4), round(target[1] * 1e4),
                                                                target[2], 0), *GCS))
    proxy.from_fc(framed(M.MAVLink_mission_ack_message(*GCS, M.MAV_MISSION_ACCEPTED, 0), 1, 1))
    assert list(proxy.items) == [1]
    r.fc.mode, r.fc.mission_seq = MISSION, 1  # PX4 reached the placeholder
    r.run(1.5)
    assert r.fc.mode == OFFBOARD
    r.run(8.0)
    reached = [m for m in r.to_gcs if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached and reached[0].seq == 1 and reached[0].get_srcComponent() == 191
    assert r.fc.mission_seq == 2 and r.fc.mode == MISSION, "next item current, AUTO.MISSION again"
    cmds = [(m.command, m.param1) for m in r.fc.commands if m.command in (M.MAV_CMD_DO_SET_MISSION_CURRENT,
                                                                          M.MAV_CMD_DO_SET_MODE)]
    assert cmds[-2:] == [(M.MAV_CMD_DO_SET_MISSION_CURRENT, 2), (M.MAV_CMD_DO_SET_MODE, 1)]
    ee = [m for m in r.to_gcs if m.get_type() == "END_EFFECTOR_STATE" and m.position_error == m.position_error]
    assert ee[-1].position_error < 0.01
    n = len(r.fc.setpoints)
    r.run(1.0)
    assert len(r.fc.setpoints) == n, "no setpoints once the mission is the flight controller's again"
