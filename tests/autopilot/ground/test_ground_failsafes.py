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
    lost = sim.fly(sim.params["COM_DL_LOSS_T"] + 1.0, until=lambda: sim.nav == "RTL")
    # Then "Data link lost" is announced COM_DL_LOSS_T after the last heartbeat and the vehicle returns
    assert lost
    assert (sim.now_us - hb.last_us) * 1e-6 == pytest.approx(sim.params["COM_DL_LOSS_T"], abs=0.1)
    texts = sim.texts(mark)
    assert "Data link lost" in texts
    assert any("Failsafe" in t and "return" in t for t in texts)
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
