"""The ground-link-loss failsafe as PX4 runs it: NAV_DLL_ACT set over the parameter protocol, the GCS
heartbeat stream (1 Hz, type GCS) watched for COM_DL_LOSS_T, the action taken in flight, the regain reported.
"""

from __future__ import annotations

import struct

import pytest

from mavlink_dialect import mavlink as M


def int32_wire(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


class GcsHeartbeats:
    """A ground station's 1 Hz HEARTBEAT (type GCS, autopilot INVALID), as MAVSDK sends it while connected."""

    def __init__(self, sim):
        self.sim = sim
        self.last_us: int | None = None
        self.on = True

    def __call__(self, sim) -> None:
        if self.on and (self.last_us is None or sim.now_us - self.last_us >= 1_000_000):
            sim.gcs_heartbeat()
            self.last_us = sim.now_us


def test_data_link_loss_with_nav_dll_act_return_starts_rtl_and_the_regain_is_reported(ground_sim):
    # Given NAV_DLL_ACT = 2 (Return) set with PARAM_SET (INT32, bytewise) and a GCS heartbeat stream
    sim = ground_sim
    mark = sim.send(M.MAVLink_param_set_message(1, 1, b"NAV_DLL_ACT", int32_wire(2), M.MAV_PARAM_TYPE_INT32))
    sim.fly(0.05)
    echo = [p for p in sim.replies("PARAM_VALUE", mark) if p.param_id == "NAV_DLL_ACT"]
    assert echo and echo[0].param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", echo[0].param_value))[0] == 2
    hb = GcsHeartbeats(sim)
    hb(sim)
    # And the vehicle flying, hovering 2 m above home
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    sim.fly(1.0, hook=hb)
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED
    assert sim.fly(8.0, until=lambda: sim.nav == "LOITER", hook=hb)
    sim.fly(1.0, hook=hb)
    # When the heartbeats stop for COM_DL_LOSS_T (10 s)
    hb.on = False
    mark = sim.mark()
    lost = sim.fly(sim.params["COM_DL_LOSS_T"] + 1.0, until=lambda: "Data link lost" in sim.texts(mark))
    # Then "Data link lost" is announced COM_DL_LOSS_T after the last heartbeat
    assert lost
    assert (sim.now_us - hb.last_us) * 1e-6 == pytest.approx(sim.params["COM_DL_LOSS_T"], abs=0.1)
    # And, as PX4's failsafe framework, it holds COM_FAIL_ACT_T (5 s) before it returns
    t_lost = sim.now_us
    sim.fly(0.1)
    assert "Failsafe activated: entering Hold for 5 seconds" in sim.texts(mark) and sim.nav == "LOITER"
    assert sim.fly(6.0, until=lambda: sim.nav == "RTL")
    assert (sim.now_us - t_lost) * 1e-6 == pytest.approx(sim.params["COM_FAIL_ACT_T"], abs=0.1)
    assert any("Failsafe" in t and "return" in t for t in sim.texts(mark))
    after = sim.mark()
    sim.fly(1.1)
    assert sim.heartbeat(after).custom_mode == (4 << 16) | (5 << 24)  # AUTO RTL
    assert sim.armed and sim.nav == "RTL"
    # When the heartbeats come back
    mark = sim.mark()
    hb.on = True
    sim.fly(0.5, hook=hb)
    # Then the regain is announced (and the return goes on, as PX4 does)
    assert "Data link regained" in sim.texts(mark)
    assert sim.nav == "RTL"


def test_data_link_loss_is_not_declared_while_heartbeats_keep_coming(flying_sim):
    # Given a flying vehicle with NAV_DLL_ACT = 2 and a GCS heartbeat stream
    sim = flying_sim
    sim.param_set("NAV_DLL_ACT", 2, M.MAV_PARAM_TYPE_INT32)
    assert sim.params["NAV_DLL_ACT"] == 2
    hb = GcsHeartbeats(sim)
    mark = sim.mark()
    # When 12 s pass with heartbeats every second
    sim.fly(12.0, hook=hb)
    # Then nothing is declared and it keeps holding
    assert "Data link lost" not in sim.texts(mark)
    assert sim.nav == "LOITER" and sim.armed


def test_a_mode_selected_during_the_failsafe_delay_cancels_the_delayed_return(flying_sim):
    # Given a hovering vehicle with NAV_DLL_ACT = 2 whose GCS heartbeats stopped COM_DL_LOSS_T ago
    sim = flying_sim
    sim.param_set("NAV_DLL_ACT", 2, M.MAV_PARAM_TYPE_INT32)
    sim.param_set("COM_DL_LOSS_T", 5.0)
    hb = GcsHeartbeats(sim)
    sim.fly(1.0, hook=hb)
    mark = sim.mark()
    assert sim.fly(6.0, until=lambda: "Failsafe activated: entering Hold for 5 seconds" in sim.texts(mark))
    # When the user selects Hold during the 5 s delay (PX4: a user-intended mode change)
    sim.fly(2.0)
    assert sim.set_mode(4, 3).result == M.MAV_RESULT_ACCEPTED
    # Then the delayed return is dropped: the vehicle keeps holding where it is
    sim.fly(5.0)
    assert sim.nav == "LOITER" and sim.armed
    assert not any("return" in t for t in sim.texts(mark))


def test_the_heartbeat_is_critical_while_a_failsafe_acts_and_active_again_once_the_user_takes_over(flying_sim):
    # Given a hovering vehicle with NAV_DLL_ACT = 2 whose GCS heartbeats stopped COM_DL_LOSS_T ago
    sim = flying_sim
    sim.param_set("NAV_DLL_ACT", 2, M.MAV_PARAM_TYPE_INT32)
    sim.param_set("COM_DL_LOSS_T", 5.0)
    hb = GcsHeartbeats(sim)
    sim.fly(1.0, hook=hb)
    before = sim.mark()
    sim.fly(1.1)
    assert sim.heartbeat(before).system_status == M.MAV_STATE_ACTIVE
    mark = sim.mark()
    assert sim.fly(6.0, until=lambda: "Failsafe activated: entering Hold for 5 seconds" in sim.texts(mark))
    # Then while the failsafe holds, the heartbeat says CRITICAL (PX4: vehicle_status.failsafe)
    during = sim.mark()
    sim.fly(1.1)
    assert sim.heartbeat(during).system_status == M.MAV_STATE_CRITICAL
    # When the user selects Hold (a takeover: the delayed return is dropped)
    assert sim.set_mode(4, 3).result == M.MAV_RESULT_ACCEPTED
    after = sim.mark()
    sim.fly(1.1)
    # Then the user is in charge again: ACTIVE, as PX4 clears the failsafe flag on a user takeover
    # (it stayed CRITICAL until disarming, so a GCS showed the rest of the flight as a failsafe)
    assert sim.heartbeat(after).system_status == M.MAV_STATE_ACTIVE
    assert sim.nav == "LOITER" and sim.armed
