"""mavlink-router's routing rules in the companion's router (companion.router)."""

from __future__ import annotations

from framing import framed
from mavlink_dialect import mavlink as M

from companion.router import LOCAL, Router


def heartbeat(t=M.MAV_TYPE_QUADROTOR):
    return M.MAVLink_heartbeat_message(t, M.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)


def command(ts, tc):
    return M.MAVLink_command_long_message(ts, tc, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


def make():
    common = {"fc": lambda mid: mid < 45000}
    r = Router(["fc", "api", "gcs"], local=(1, 191), allow_out=common)
    return r


def test_broadcasts_go_everywhere_but_back_to_their_source():
    r = make()
    assert sorted(r.route("fc", framed(heartbeat(), 1, 1))) == sorted(["api", "gcs", LOCAL])
    assert sorted(r.route("gcs", framed(heartbeat(M.MAV_TYPE_GCS), 255, 190))) == sorted(["fc", "api", LOCAL])
    assert sorted(r.route(LOCAL, framed(heartbeat(M.MAV_TYPE_ONBOARD_CONTROLLER), 1, 191))) == ["api", "fc", "gcs"]


def test_targeted_messages_go_only_where_the_target_was_seen():
    r = make()
    assert r.route("gcs", framed(command(1, 1), 255, 190)) == [], "no endpoint has seen 1/1 yet"
    assert r.stats.to_unknown == 1
    r.route("fc", framed(heartbeat(), 1, 1))
    r.route("gcs", framed(heartbeat(M.MAV_TYPE_GCS), 255, 190))
    assert r.route("gcs", framed(command(1, 1), 255, 190)) == ["fc"]
    assert r.route("api", framed(command(1, 0), 245, 190)) == ["fc", LOCAL], "component 0: all of system 1"
    assert r.route("gcs", framed(command(1, 191), 255, 190)) == [LOCAL]
    ack = M.MAVLink_command_ack_message(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 255, 190)
    assert r.route("fc", framed(ack, 1, 1)) == ["gcs"], "the reply goes to the station that asked only"


def test_only_allowed_messages_leave_towards_the_flight_controller():
    r = make()
    r.route("fc", framed(heartbeat(), 1, 1))
    ee = M.MAVLink_end_effector_state_message(0, [0.0] * 3, [1.0, 0, 0, 0], [0.0] * 3, 0, 0, 0, 0, 0)
    assert sorted(r.route(LOCAL, framed(ee, 1, 191))) == ["api", "gcs"]
    assert r.stats.filtered == 1 and r.filtered_ids == {M.MAVLINK_MSG_ID_END_EFFECTOR_STATE: 1}
    target = M.MAVLink_set_end_effector_position_target_message(0, 1, 1, 1, 0, 0.0, 0.0, 0.0, 0, 0, 0.0, 0.0)
    assert r.route("gcs", framed(target, 255, 190)) == [], "a dialect message for the autopilot is not passed on"
