"""Missions end to end through the ground link (contract §6): upload with MISSION_COUNT / MISSION_ITEM_INT as
MAVSDK's MissionRaw sends them, start with DO_SET_MODE [1, 4, 4] or MAV_CMD_MISSION_START, progress through
MISSION_ITEM_REACHED and MISSION_CURRENT, checks at upload with the right MAV_MISSION_RESULT.
"""

from __future__ import annotations

import math

import pytest

from mavlink_dialect import mavlink as M

NAN = math.nan
TAKEOFF, LAND, EE_WAYPOINT = M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT
REL_ALT_INT, LOCAL_NED, MISSION_FRAME = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_MISSION


def takeoff_item(sim, seq=0, alt=2.0):
    return sim.item(seq, REL_ALT_INT, TAKEOFF, z=alt, current=1 if seq == 0 else 0)


def ee_item(sim, seq, n, e, d, hold=1.0, radius=0.005, pitch=0.0, yaw=0.0):
    # Local NED in MISSION_ITEM_INT: x, y in metres * 1e4, z metres down
    return sim.item(seq, LOCAL_NED, EE_WAYPOINT, hold, radius, pitch, yaw, round(n * 1e4), round(e * 1e4), d)


def land_item(sim, seq):
    return sim.item(seq, REL_ALT_INT, LAND)


def test_takeoff_ee_waypoint_land_mission_flies_end_to_end(ground_sim):
    # Given a mission uploaded as MissionRaw does: NAV_TAKEOFF (frame 6, z = 2 m), an EE waypoint in local
    # NED (45080, hold 1 s, radius 5 mm), NAV_LAND here
    sim = ground_sim
    target = (0.45, 0.1, sim.home[2] - 2.0)
    items = [takeoff_item(sim), ee_item(sim, 1, *target), land_item(sim, 2)]
    ack = sim.upload(items)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    requested = [m.seq for m in sim.replies("MISSION_REQUEST_INT", sim.upload_mark)]
    assert requested == [0, 1, 2]
    assert (ack.target_system, ack.target_component) == (245, 190)
    sim.fly(1.1)
    mc = sim.last("MISSION_CURRENT")
    assert (mc.seq, mc.total, mc.mission_state) == (0, 3, 2)  # NOT_STARTED
    # And the vehicle armed (MAVSDK does not arm for the mission)
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    sim.fly(1.0)
    mark = sim.mark()
    best = [math.inf]

    def watch(s):
        best[0] = min(best[0], math.dist(s.ee(), target))

    # When start_mission() sends DO_SET_MODE [1|128, 4, 4]
    ack = sim.set_mode(4, 4)
    done = sim.fly(40.0, until=lambda: not sim.armed, hook=watch)
    # Then it is ACCEPTED, AUTO MISSION is reported, items 0, 1, 2 are reached in order, MISSION_CURRENT
    # walks 0 -> 1 -> 2 -> complete, the EE came within the item's acceptance radius, and the vehicle
    # landed and disarmed
    assert ack.result == M.MAV_RESULT_ACCEPTED and done
    assert sim.replies("HEARTBEAT", mark)[0].custom_mode == (4 << 16) | (4 << 24)
    reached = [m.seq for m in sim.replies("MISSION_ITEM_REACHED", mark)]
    assert reached == [0, 1, 2]
    progress = []
    for m in sim.replies("MISSION_CURRENT", mark):
        if not progress or progress[-1] != (m.seq, m.mission_state):
            progress.append((m.seq, m.mission_state))
    assert progress == [(0, 3), (1, 3), (2, 3), (2, 5)]  # ACTIVE ... COMPLETE
    assert best[0] <= 0.005
    assert sim.commander.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert abs(sim.home[2] - sim.truth_pos[2]) < 0.05
    assert "Disarmed by landing" in sim.texts(mark)


def test_the_end_effector_waypoint_hold_time_is_flown_before_the_next_item(ground_sim):
    # Given the same mission with a 2 s hold at the EE waypoint
    sim = ground_sim
    target = (0.45, 0.1, sim.home[2] - 2.0)
    ack = sim.upload([takeoff_item(sim), ee_item(sim, 1, *target, hold=2.0, radius=0.01), land_item(sim, 2)])
    assert ack.type == M.MAV_MISSION_ACCEPTED
    sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    sim.fly(1.0)
    mark = sim.mark()
    inside_since = []

    def watch(s):
        if not inside_since and math.dist(s.ee(), target) <= 0.01 and s.vehicle.missions.current_seq == 1:
            inside_since.append(s.now_us)

    # When the mission runs up to the EE waypoint's completion
    sim.set_mode(4, 4)
    sim.fly(25.0, until=lambda: any(m.seq == 1 for m in sim.replies("MISSION_ITEM_REACHED", mark)), hook=watch)
    # Then item 1 is reported reached no sooner than 2 s after the EE entered the radius
    t_reached = next(r.t_us for r in sim.rx("MISSION_ITEM_REACHED", mark) if r.msg.seq == 1)
    assert inside_since and (t_reached - inside_since[0]) * 1e-6 >= 2.0 - 0.05


@pytest.mark.parametrize("case, expected", [
    ("outside the horizontal geofence", M.MAV_MISSION_INVALID_PARAM5_X),
    ("below EE_MIN_ALT", M.MAV_MISSION_INVALID_PARAM7),
    ("above GF_MAX_VER_DIST", M.MAV_MISSION_INVALID_PARAM7),
    ("pitch beyond the arm's reach", M.MAV_MISSION_INVALID_PARAM3),
])
def test_an_ee_waypoint_outside_the_workspace_is_rejected_at_upload(make_sim, case, expected):
    # Given a valid mission on board, and a geofence (off by default, as PX4's) of 50 m / 20 m
    sim = make_sim("ground", overrides={"GF_MAX_HOR_DIST": 50.0, "GF_MAX_VER_DIST": 20.0})
    sim.fly(0.5)
    good = [takeoff_item(sim), ee_item(sim, 1, 0.45, 0.1, sim.home[2] - 2.0), land_item(sim, 2)]
    assert sim.upload(good).type == M.MAV_MISSION_ACCEPTED
    old = sim.vehicle.missions.items(0)
    home = sim.home
    bad = {
        "outside the horizontal geofence": ee_item(sim, 1, sim.params["GF_MAX_HOR_DIST"] + 5.0, 0.0, home[2] - 2.0),
        "below EE_MIN_ALT": ee_item(sim, 1, 0.45, 0.1, home[2] - sim.params["EE_MIN_ALT"] + 0.02),
        "above GF_MAX_VER_DIST": ee_item(sim, 1, 0.45, 0.1, home[2] - sim.params["GF_MAX_VER_DIST"] - 1.0),
        "pitch beyond the arm's reach": ee_item(sim, 1, 0.45, 0.1, home[2] - 2.0, pitch=85.0),
    }[case]
    # When a mission with such an EE waypoint is uploaded
    ack = sim.upload([takeoff_item(sim), bad, land_item(sim, 2)])
    # Then the final MISSION_ACK carries the parameter at fault, a STATUSTEXT says why, and the old mission stays
    assert ack.type == expected, (case, ack.type)
    assert any("item 1" in t for t in sim.texts(sim.upload_mark))
    assert sim.vehicle.missions.items(0) == old


def test_an_unsupported_mission_command_is_rejected_at_upload(ground_sim):
    # Given no mission
    sim = ground_sim
    # When a mission with MAV_CMD_USER_1 (31010, not executed by this autopilot) is uploaded
    ack = sim.upload([takeoff_item(sim), sim.item(1, MISSION_FRAME, 31010, 1, 2, 3, 4), land_item(sim, 2)])
    # Then the ACK is MAV_MISSION_UNSUPPORTED with a reason and nothing is stored
    assert ack.type == M.MAV_MISSION_UNSUPPORTED
    assert any("31010" in t for t in sim.texts(sim.upload_mark))
    assert not sim.vehicle.missions.items(0)


def test_mission_start_command_with_a_mission_arms_and_starts_it(ground_sim):
    # Given a valid mission on board and a disarmed vehicle
    sim = ground_sim
    assert sim.upload([takeoff_item(sim), ee_item(sim, 1, 0.45, 0.1, sim.home[2] - 2.0),
                       land_item(sim, 2)]).type == M.MAV_MISSION_ACCEPTED
    sim.fly(0.5)
    mark = sim.mark()
    # When QGC sends MAV_CMD_MISSION_START (300) with first item 0, last item 2
    ack = sim.command(M.MAV_CMD_MISSION_START, 0, 2)
    sim.fly(4.0)
    # Then it is ACCEPTED, the vehicle armed itself and is climbing in AUTO MISSION
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert sim.armed and sim.nav == "MISSION"
    assert "Armed by external command" in sim.texts(mark)
    assert sim.height() > 1.0
    assert sim.last("MISSION_CURRENT").mission_state == 3  # ACTIVE


def test_mission_start_command_without_a_mission_is_denied(ground_sim):
    sim = ground_sim
    ack = sim.command(M.MAV_CMD_MISSION_START, 0, 0)
    assert ack.result == M.MAV_RESULT_DENIED
    assert not sim.armed and sim.nav == "LOITER"


def test_an_uploaded_mission_downloads_verbatim(ground_sim):
    # Given an accepted mission
    sim = ground_sim
    items = [takeoff_item(sim), ee_item(sim, 1, 0.45, 0.1, sim.home[2] - 2.0), land_item(sim, 2)]
    assert sim.upload(items).type == M.MAV_MISSION_ACCEPTED
    # When it is downloaded (MISSION_REQUEST_LIST, then MISSION_REQUEST_INT per item)
    mark = sim.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    sim.fly(0.02)
    count = sim.replies("MISSION_COUNT", mark)[0]
    got = []
    for seq in range(count.count):
        m = sim.send(M.MAVLink_mission_request_int_message(1, 1, seq, 0))
        sim.fly(0.02)
        got.append(sim.replies("MISSION_ITEM_INT", m)[0])
    sim.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_ACCEPTED, 0))
    # Then the items come back as sent (frame, command, x, y, z), current = 1 on item 0
    assert count.count == 3
    for sent, back in zip(items, got):
        assert (back.frame, back.command, back.x, back.y) == (sent.frame, sent.command, sent.x, sent.y)
        assert back.z == pytest.approx(sent.z, abs=1e-5)
    assert [b.current for b in got] == [1, 0, 0]
