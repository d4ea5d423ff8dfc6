"""The autopilot as a flight controller only (`--role fc`, the amv-companion deployment): like a
stock PX4 it knows nothing of the arm or the end-effector, and streams only common.xml."""

from __future__ import annotations

import math

import pytest
from mavlink_dialect import Codec, mavlink as M

from autopilot.core import FlightCore
from autopilot.mavlink.sim_link import SimLink
from autopilot.params import ParamStore
from autopilot.vehicle import Vehicle

GCS = Codec(245, 190)


def replies(v: Vehicle, link, msg, now_us: int = 5_000_000):
    v.ground.receive(link, GCS.pack(msg), now_us)
    out = v.ground.poll(now_us).get(link, b"")
    return Codec(245, 0).parse(out, final=True)


@pytest.mark.parametrize("role", ["onboard", "fc"])
def test_ee_services_only_in_the_onboard_role(role):
    v = Vehicle(ParamStore("tuned"), role=role)
    link = v.ground.add_link("api", "onboard")
    ee = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT, 0, 0, 0, 0, 0, 0.5, 0, -1.5)
    ack = [m for m in replies(v, link, ee) if m.get_type() == "COMMAND_ACK"][0]
    if role == "fc":
        assert ack.result == M.MAV_RESULT_UNSUPPORTED, "a flight controller does not know the dialect's command"
        assert M.MAVLINK_MSG_ID_END_EFFECTOR_STATE not in link.streams.intervals_us
        assert M.MAVLINK_MSG_ID_ARM_JOINT_STATE not in link.streams.intervals_us
        assert not v.ee_services
        assert M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT not in v.navigator.supported
    else:
        assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED  # known, refused on the ground
        assert M.MAVLINK_MSG_ID_END_EFFECTOR_STATE in link.streams.intervals_us
    target = M.MAVLink_set_end_effector_position_target_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0, 0.5, 0, -1.5, 0, 0,
                                                                0, 0)
    replies(v, link, target)
    if role == "fc":
        assert v.commander.offboard is None, "the dialect's setpoint is no setpoint to a flight controller"


def test_timesync_answers_on_the_clock_time_boot_ms_counts():
    v = Vehicle(ParamStore("tuned"), role="fc")
    v.boot_us = 3_000_000
    link = v.ground.add_link("onboard", "onboard")
    r = [m for m in replies(v, link, M.MAVLink_timesync_message(tc1=0, ts1=42), now_us=3_500_000)
         if m.get_type() == "TIMESYNC"]
    assert r and r[0].tc1 == 500_000 * 1000 and r[0].ts1 == 42


def test_sim_link_ignores_joint_readings_without_the_arm():
    plant = Codec(1, 200)
    for joints, expect in ((True, True), (False, False)):
        core = FlightCore(ParamStore("tuned"))
        link = SimLink(core, joints=joints)
        js = M.MAVLink_arm_joint_state_message(1_000_000, 2, [0.1, 0.2, math.nan, math.nan], [0.0] * 4, [0.0] * 4)
        link.receive(plant.pack(js))
        assert (core.bus.joints is not None) == expect
