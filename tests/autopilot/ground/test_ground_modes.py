"""PX4's rules the examples do not reach: takeoff below the minimum altitude, landed_state across mode
changes, the geofence actions and prediction, the orbit's direction and limits, the RC-loss exceptions."""

from __future__ import annotations

import math

import pytest

from mavlink_dialect import mavlink as M

NAN = math.nan
OK = M.MAV_RESULT_ACCEPTED
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


def vel_sp(vn, ve, vd):
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, vn, ve, vd,
                                                           0, 0, 0, 0.0, 0.0)


def stream(sim, msg, seconds, hz=20.0):
    for _ in range(int(seconds * hz)):
        sim.send(msg)
        sim.fly(1.0 / hz)


def test_takeoff_below_home_is_raised_to_the_minimum_takeoff_altitude_with_a_message(ground_sim):
    # Given an armed vehicle on the ground
    sim = ground_sim
    assert sim.command(ARM, 1).result == OK
    sim.fly(0.5)
    mark = sim.mark()
    # When NAV_TAKEOFF asks for 5 m below home (AMSL, as pymavlink / MAVProxy send it)
    home_amsl = sim.commander.origin.alt_m - sim.home[2]
    ack = sim.command(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, home_amsl - 5.0)
    assert sim.fly(10.0, until=lambda: sim.nav == "LOITER")
    sim.fly(1.0)
    # Then, as PX4's navigator, it is raised to MIS_TAKEOFF_ALT with a critical STATUSTEXT, and the vehicle
    # takes off there instead of staying armed on the ground in TAKEOFF
    assert ack.result == OK
    texts = [(m.severity, m.text) for m in sim.replies("STATUSTEXT", mark)]
    assert (M.MAV_SEVERITY_CRITICAL, "Using minimum takeoff altitude: 2.00 m") in texts
    assert sim.height() == pytest.approx(sim.params["MIS_TAKEOFF_ALT"], abs=0.1)
    assert sim.commander.landed_state == M.MAV_LANDED_STATE_IN_AIR


def test_landed_state_leaves_takeoff_when_the_mode_changes_during_the_climb(ground_sim):
    # Given a vehicle climbing in TAKEOFF (landed_state TAKEOFF)
    sim = ground_sim
    assert sim.command(ARM, 1).result == OK
    sim.fly(0.5)
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF).result == OK
    sim.fly(0.6)
    assert sim.commander.landed_state == M.MAV_LANDED_STATE_TAKEOFF
    # When hold is selected halfway up
    assert sim.set_mode(4, 3).result == OK
    sim.fly(1.0)
    # Then landed_state is IN_AIR (PX4 derives it from the active mode), and the vehicle holds in the air
    assert sim.commander.landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert sim.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert 0.3 < sim.height() < sim.params["MIS_TAKEOFF_ALT"]


@pytest.mark.parametrize("action, nav, text", [(1, "OFFBOARD", None), (3, "RTL", "returning"),
                                               (5, "LAND", "landing")])
def test_geofence_breach_takes_gf_action(make_sim, action, nav, text):
    # Given GF_MAX_HOR_DIST 20 m with GF_ACTION = warning / return / land, flying north in offboard at 3 m/s
    sim = make_sim("ground", overrides={"GF_MAX_HOR_DIST": 20.0, "GF_ACTION": action})
    sim.fly(0.5)
    sim.takeoff()
    sim.send(vel_sp(3.0, 0.0, 0.0))
    assert sim.set_mode(6, 0).result == OK
    mark = sim.mark()
    # When it crosses the fence
    stream(sim, vel_sp(3.0, 0.0, 0.0), 10.0)
    # Then the violation is announced once and the action taken (a warning leaves it in OFFBOARD), a
    # return or a landing after PX4's COM_FAIL_ACT_T hold
    texts = sim.texts(mark)
    assert sum("Geofence violation" in t for t in texts) == 1
    if text:
        assert "Failsafe activated: entering Hold for 5 seconds" in texts
        sim.fly(sim.params["COM_FAIL_ACT_T"])
        assert any(text in t for t in sim.texts(mark))
    assert sim.nav == nav


def test_gf_predict_acts_before_the_fence_is_crossed(make_sim):
    # Given GF_MAX_HOR_DIST 20 m, GF_ACTION hold, and GF_PREDICT on, flying north in offboard at 5 m/s
    sim = make_sim("ground", overrides={"GF_MAX_HOR_DIST": 20.0, "GF_PREDICT": 1, "MPC_XY_VEL_MAX": 12.0})
    sim.fly(0.5)
    sim.takeoff()
    sim.send(vel_sp(5.0, 0.0, 0.0))
    assert sim.set_mode(6, 0).result == OK
    track = []
    for _ in range(200):
        sim.send(vel_sp(5.0, 0.0, 0.0))
        sim.fly(0.05, hook=lambda s: track.append(s.pos[0] - s.home[0]))
        if sim.nav == "LOITER":
            break
    stopped_at = track[-1]
    sim.fly(8.0, hook=lambda s: track.append(s.pos[0] - s.home[0]))
    # Then the hold starts while the vehicle is still inside (its braking distance from the fence), and
    # it comes to rest close to the fence rather than far beyond it
    assert sim.nav == "LOITER"
    assert stopped_at < 20.0
    assert max(track) < 20.0 + 2.0


GF_MARGIN_M = 0.5  # how far past the fence a predicted hold may come to rest (the reference's stop moves
# up to one commander period past it between two checks, and the position loop lags the reference)


@pytest.mark.parametrize("stick", [300, 600])
def test_gf_predict_stops_a_posctl_push_at_a_small_fence_and_the_sticks_do_not_push_on(make_sim, stick):
    # Given a 1.5 m GF_MAX_HOR_DIST fence, GF_ACTION hold, GF_PREDICT on, hovering at home in POSCTL with the
    # sticks centred (and no breach predicted while hovering there)
    sim = make_sim("ground", overrides={"GF_MAX_HOR_DIST": 1.5, "GF_ACTION": 2, "GF_PREDICT": 1})
    sim.fly(0.5)
    sim.takeoff()
    fence = sim.params["GF_MAX_HOR_DIST"]
    home = sim.home

    def sticks(s, x):
        s.send(M.MAVLink_manual_control_message(1, x, 0, 500, 0, 0))

    sticks(sim, 0)
    assert sim.set_mode(3, 0).result == OK
    mark = sim.mark()
    sim.fly(1.0, hook=lambda s: sticks(s, 0))
    assert sim.nav == "POSCTL" and not any("Geofence" in t for t in sim.texts(mark))
    # When the pitch stick pushes north (x = 300 or 600) and stays there, through the hold
    track = []

    def push(s):
        sticks(s, stick)
        track.append((s.nav, math.hypot(s.pos[0] - home[0], s.pos[1] - home[1])))
    assert sim.fly(10.0, until=lambda: sim.nav == "LOITER", hook=push)
    at_hold = track[-1][1]
    sim.fly(4.0, hook=push)
    settled = [r for _, r in track[-100:]]  # the last 2 s
    # Then the hold starts while the vehicle is still well inside, it comes to rest within GF_MARGIN_M of the
    # fence, and the sticks do not move it during the hold (PX4: only COM_RC_OVERRIDE hands them back)
    assert sim.nav == "LOITER" and {n for n, _ in track[-200:]} == {"LOITER"}
    assert at_hold < fence
    assert max(r for _, r in track) < fence + GF_MARGIN_M
    assert max(settled) - min(settled) < 0.05
    assert sum("Geofence violation" in t for t in sim.texts(mark)) == 1


def test_orbit_direction_radius_and_velocity_limits(flying_sim):
    # Given a hovering vehicle
    sim = flying_sim
    # When DO_ORBIT asks for radius -3 m (counter-clockwise) at 10 m/s around a point 3 m north, here's height
    n0, e0, d0 = sim.pos
    lat, lon, alt = sim.commander.origin.to_global(n0 + 3.0, e0, d0)
    ack = sim.command_int(M.MAV_CMD_DO_ORBIT, M.MAV_FRAME_GLOBAL_INT, -3.0, 10.0, 1, NAN,
                          int(round(lat * 1e7)), int(round(lon * 1e7)), alt)
    orbit = sim.commander.modes["ORBIT"]
    samples = []

    def watch(s):
        if orbit.phase == "orbit":
            d = (s.pos[0] - (n0 + 3.0), s.pos[1] - e0)
            v = s.state.vel_ned_m_s
            samples.append((math.hypot(*d), math.hypot(v[0], v[1]), d[0] * v[1] - d[1] * v[0]))
    sim.fly(25.0, hook=watch)
    # Then it is accepted; the speed is cut to sqrt(0.7 MPC_ACC_HOR r) (a small radius matters more than a
    # high velocity, as PX4), the circle is flown counter-clockwise at the 3 m radius, holding the initial
    # heading (yaw behaviour 1)
    v_max = math.sqrt(0.7 * sim.params["MPC_ACC_HOR"] * 3.0)
    assert ack.result == OK and sim.nav == "ORBIT"
    steady = samples[-400:]
    assert all(abs(r - 3.0) < 0.2 for r, _, _ in steady)
    assert all(v <= v_max + 0.1 for _, v, _ in steady) and steady[-1][1] > 0.9 * v_max
    assert all(cw < 0 for _, _, cw in steady)
    assert abs(sim.state.yaw_rad) < math.radians(5)


def _hold_with_sticks_used(sim) -> int:
    """Sticks centred before the takeoff and for 0.5 s of hovering in hold after it; the mark where
    they stop."""
    sim.fly(0.5)
    sim.send(M.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))
    sim.takeoff()
    for _ in range(5):
        sim.send(M.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))
        sim.fly(0.1)
    return sim.mark()


def test_rc_loss_is_exempt_in_hold_with_com_rcl_except(make_sim):
    # Given COM_RCL_EXCEPT bit 1 (hold), manual control used while armed, then hold selected
    sim = make_sim("ground", overrides={"COM_RCL_EXCEPT": 2})
    mark = _hold_with_sticks_used(sim)
    # When the manual control input stops
    sim.fly(3.0)
    # Then the loss is reported but no failsafe is taken in hold
    texts = sim.texts(mark)
    assert "Manual control lost" in texts and not any("Failsafe" in t for t in texts)
    assert sim.nav == "LOITER"


def test_rc_loss_timeout_follows_the_speed_factor_as_px4_rcs_scales_it(make_sim):
    # Given a simulation at speed factor 20 (PX4's rcS: COM_RC_LOSS_T = factor x 0.5 s), sticks used
    sim = make_sim("ground", overrides={"COM_RCL_EXCEPT": 2})
    sim.vehicle.scale_failsafe_timeouts(20.0)
    assert sim.params["COM_RC_LOSS_T"] == 10.0
    mark = _hold_with_sticks_used(sim)
    # When the sticks stop: 0.5 s of wall time is 10 s of sensor time
    sim.fly(9.0)
    assert "Manual control lost" not in sim.texts(mark)
    sim.fly(1.5)
    assert "Manual control lost" in sim.texts(mark)
