"""Commands as MAVSDK's Action plugin and QGroundControl send them, answered as PX4 answers them
(contract §1.6, §2.2, §4): COMMAND_ACK rules, arming, takeoff, land, hold, RTL, modes, DO_REPOSITION,
DO_SET_ACTUATOR, DO_CHANGE_SPEED and the dialect's end-effector waypoint 45080.
"""

from __future__ import annotations

import math

import pytest

from mavlink_dialect import mavlink as M

NAN = math.nan
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF = M.MAV_CMD_NAV_TAKEOFF
LAND = M.MAV_CMD_NAV_LAND
SET_MODE = M.MAV_CMD_DO_SET_MODE
REPOSITION = M.MAV_CMD_DO_REPOSITION
SET_ACTUATOR = M.MAV_CMD_DO_SET_ACTUATOR
CHANGE_SPEED = M.MAV_CMD_DO_CHANGE_SPEED
EE_WAYPOINT = M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT  # 45080
FORCE = 21196
OK = M.MAV_RESULT_ACCEPTED
TEMP = M.MAV_RESULT_TEMPORARILY_REJECTED


def modes(sim, since=0):
    """(main, sub) of every heartbeat since `since`, consecutive repeats collapsed."""
    out = []
    for hb in sim.replies("HEARTBEAT", since):
        m = ((hb.custom_mode >> 16) & 0xFF, hb.custom_mode >> 24)
        if not out or out[-1] != m:
            out.append(m)
    return out


def horizontal(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def global_of(sim, n, e, d):
    lat, lon, alt = sim.commander.origin.to_global(n, e, d)
    return int(round(lat * 1e7)), int(round(lon * 1e7)), alt


# -- arming ---------------------------------------------------------------------------------

def test_arming_before_the_estimate_is_valid_is_temporarily_rejected_with_a_reason(make_sim):
    # Given a vehicle that has no state estimate yet (no sensor sample processed)
    sim = make_sim("ground")
    mark = sim.mark()
    # When MAVSDK's arm() arrives
    ack = sim.command(ARM, 1)
    # Then it is TEMPORARILY_REJECTED, a STATUSTEXT says why, and the vehicle stays disarmed
    assert ack.result == TEMP
    assert any(t.startswith("Arming denied") for t in sim.texts(mark))
    assert not sim.armed


def test_arm_is_accepted_on_the_ground_with_a_valid_estimate(ground_sim):
    # Given a vehicle landed with a valid estimate (SYS_STATUS reports PREARM_CHECK healthy)
    sim = ground_sim
    mark = sim.mark()
    # When MAVSDK's arm() arrives (param1 = 1, the rest NaN)
    ack = sim.command(ARM, 1)
    sim.fly(1.1)
    # Then it is ACCEPTED, announced, home is set where it stands, and the rotors only idle
    assert ack.result == OK and ack.command == ARM
    assert sim.armed and sim.core.idle
    assert "Armed by external command" in sim.texts(mark)
    assert horizontal(sim.home, sim.pos) < 0.02
    assert sim.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert sim.height() == pytest.approx(0.0, abs=0.02)


def test_armed_without_a_takeoff_it_disarms_after_com_disarm_prflt_as_px4(ground_sim):
    # Given a vehicle armed on the ground (PX4's COM_DISARM_PRFLT 10 s)
    sim = ground_sim
    mark = sim.mark()
    assert sim.command(ARM, 1).result == OK
    t_armed = sim.now_us
    # When nothing asks it to take off
    assert sim.fly(12.0, until=lambda: not sim.armed)
    # Then it disarms COM_DISARM_PRFLT after the arming, with PX4's reason
    texts = sim.rx("STATUSTEXT", mark)
    t_disarmed = next(r.t_us for r in texts if r.msg.text == "Disarmed by auto preflight disarming")
    assert (t_disarmed - t_armed) * 1e-6 == pytest.approx(sim.params["COM_DISARM_PRFLT"], abs=0.1)
    assert sim.params["COM_DISARM_PRFLT"] == 10.0


def test_com_disarm_prflt_negative_keeps_it_armed_and_a_takeoff_ends_the_preflight_timer(make_sim):
    # Given COM_DISARM_PRFLT -1 (off): armed on the ground 15 s, still armed
    sim = make_sim("ground", overrides={"COM_DISARM_PRFLT": -1.0})
    sim.fly(0.5)
    assert sim.command(ARM, 1).result == OK
    sim.fly(15.0)
    assert sim.armed
    # Given the default again, armed, taken off 9 s later and hovering past the 10 s mark
    sim = make_sim("ground")
    sim.fly(0.5)
    sim.takeoff(stow_wait_s=9.0, settle_s=3.0)
    # Then it is still armed, flying
    assert sim.armed and sim.height() > 1.5


def test_a_refused_command_sent_again_once_the_cause_is_gone_is_evaluated_again(make_sim):
    # Given an arm refused because the estimate was not valid yet
    sim = make_sim("ground")
    assert sim.command(ARM, 1).result == TEMP
    # When, 0.3 s later with a valid estimate and origin, the script retries the same arm
    sim.fly(0.3)
    assert not sim.commander.prearm_problems()
    ack = sim.command(ARM, 1)
    # Then it is evaluated again and accepted
    assert ack.result == OK
    assert sim.armed


def test_disarm_in_the_air_is_temporarily_rejected_with_a_statustext(flying_sim):
    # Given a vehicle hovering 2 m above home
    sim = flying_sim
    mark = sim.mark()
    # When MAVSDK's disarm() arrives
    ack = sim.command(ARM, 0)
    sim.fly(0.5)
    # Then it is TEMPORARILY_REJECTED with a reason and the vehicle keeps flying
    assert ack.result == TEMP
    assert any(t.startswith("Disarming denied") for t in sim.texts(mark))
    assert sim.armed and sim.height() > 1.8


def test_force_disarm_21196_is_accepted_in_the_air(air_sim):
    # Given a vehicle hovering
    sim = air_sim
    # When MAVSDK's kill() arrives (param1 = 0, param2 = 21196)
    ack = sim.command(ARM, 0, FORCE)
    mark = sim.mark()
    sim.fly(1.1)
    # Then it is ACCEPTED and the motors stop (heartbeat no longer armed)
    assert ack.result == OK
    assert not sim.armed
    hb = sim.heartbeat(mark)
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_STANDBY


def test_a_retransmitted_arm_within_one_second_is_acked_again_but_not_executed_twice(ground_sim):
    # Given an arm that was executed, then a disarm
    sim = ground_sim
    mark = sim.mark()
    arm = sim.command_long(ARM, 1)
    sim.send(arm)
    first = sim.wait_ack(ARM, mark)
    assert first.result == OK and sim.armed
    disarm_mark = sim.mark()
    assert sim.command(ARM, 0).result == OK and not sim.armed
    # When MAVSDK's retransmission of the first arm (identical, 0.5 s later) arrives
    sim.fly(0.4)
    retry_mark = sim.send(arm)
    again = sim.wait_ack(ARM, retry_mark)
    # Then it is ACKed again with the same result but does not re-arm
    assert again.result == first.result == OK
    assert not sim.armed
    assert sim.texts(mark).count("Armed by external command") == 1
    assert "Disarmed by external command" in sim.texts(disarm_mark)
    # And the same arm more than a second later is a new command and arms
    sim.fly(1.0)
    assert sim.command(ARM, 1).result == OK and sim.armed


def test_arm_with_param1_neither_0_nor_1_is_unsupported(ground_sim):
    # Given a vehicle on the ground
    sim = ground_sim
    # When arm/disarm comes with param1 = 0.5
    ack = sim.command(ARM, 0.5)
    # Then PX4's rule applies: UNSUPPORTED, nothing happens
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    assert not sim.armed


# -- takeoff ---------------------------------------------------------------------------------

def test_takeoff_with_all_nan_params_climbs_to_mis_takeoff_alt_reporting_takeoff_then_loiter(ground_sim):
    # Given an armed vehicle on the ground (MAVSDK: arm(), then takeoff())
    sim = ground_sim
    assert sim.command(ARM, 1).result == OK
    sim.fly(1.0)
    mark = sim.mark()
    # When NAV_TAKEOFF arrives with all seven params NaN
    ack = sim.command(TAKEOFF)
    assert sim.fly(8.0, until=lambda: sim.nav == "LOITER")
    sim.fly(2.0)
    # Then it is ACCEPTED, the heartbeat shows AUTO TAKEOFF then AUTO LOITER, and it hovers MIS_TAKEOFF_ALT
    # (2 m) above home
    assert ack.result == OK
    assert modes(sim, mark) == [(4, 2), (4, 3)]
    assert sim.params["MIS_TAKEOFF_ALT"] == 2.0
    assert sim.home[2] - sim.truth_pos[2] == pytest.approx(2.0, abs=0.15)
    assert "Takeoff complete" in sim.texts(mark)
    assert sim.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR


def test_takeoff_while_disarmed_is_temporarily_rejected(ground_sim):
    # Given a disarmed vehicle
    sim = ground_sim
    mark = sim.mark()
    # When takeoff() is sent
    ack = sim.command(TAKEOFF)
    sim.fly(0.5)
    # Then it is TEMPORARILY_REJECTED with a reason and the vehicle stays on the ground in LOITER
    assert ack.result == TEMP
    assert any("Takeoff denied" in t for t in sim.texts(mark))
    assert not sim.armed and sim.nav == "LOITER" and abs(sim.height()) < 0.02


def test_arm_then_immediate_takeoff_flies_with_the_arm_stowed(ground_sim):
    # Given a vehicle on the ground with the arm resting drooped (ground keyframe)
    sim = ground_sim
    # When MAVSDK's arm() is followed at once by takeoff() (the next command after the ACK)
    sim.takeoff(stow_wait_s=0.0)
    # Then the arm is stowed during the flight, as after a slower arm/takeoff
    stow = (sim.params["AM_STOW_Q1"], sim.params["AM_STOW_Q2"])
    assert sim.truth.q_rad == pytest.approx(stow, abs=0.05)


# -- land ------------------------------------------------------------------------------------

def test_land_goes_landing_then_on_ground_and_disarms_after_com_disarm_land(flying_sim):
    # Given a vehicle hovering 2 m above home
    sim = flying_sim
    mark = sim.mark()
    landed_states = []
    # When MAVSDK's land() arrives (all params NaN)
    ack = sim.command(LAND)
    done = sim.fly(20.0, until=lambda: not sim.armed,
                   hook=lambda s: landed_states.append(s.last("EXTENDED_SYS_STATE").landed_state))
    # Then it is ACCEPTED, the mode is AUTO LAND, landed_state goes LANDING -> ON_GROUND, and it disarms
    # COM_DISARM_LAND after the landing was detected
    assert ack.result == OK and done
    assert (4, 6) in modes(sim, mark)
    collapsed = [s for i, s in enumerate(landed_states) if i == 0 or landed_states[i - 1] != s]
    assert collapsed[-2:] == [M.MAV_LANDED_STATE_LANDING, M.MAV_LANDED_STATE_ON_GROUND]
    texts = sim.rx("STATUSTEXT", mark)
    t_landed = next(r.t_us for r in texts if r.msg.text == "Landing detected")
    t_disarmed = next(r.t_us for r in texts if r.msg.text == "Disarmed by landing")
    assert (t_disarmed - t_landed) * 1e-6 == pytest.approx(sim.params["COM_DISARM_LAND"], abs=0.1)
    assert abs(sim.home[2] - sim.truth_pos[2]) < 0.05


def test_land_descends_at_land_speed_and_detects_the_landing_only_on_the_ground(flying_sim):
    # Given a vehicle hovering 2 m above home
    sim = flying_sim
    mark = sim.mark()
    track = []
    # When MAVSDK's land() arrives and the vehicle lands
    sim.command(LAND)
    sim.fly(20.0, until=lambda: not sim.armed,
            hook=lambda s: track.append((s.now_us, s.home[2] - s.truth_pos[2], s.truth.vel_ned_m_s[2])))
    # Then it descends no faster than twice MPC_LAND_SPEED and is on the ground when the landing is detected
    t_landed = next(r.t_us for r in sim.rx("STATUSTEXT", mark) if r.msg.text == "Landing detected")
    height_at_detection = min(track, key=lambda x: abs(x[0] - t_landed))[1]
    assert max(vz for _, _, vz in track) <= 2 * sim.params["MPC_LAND_SPEED"]
    assert height_at_detection < 0.1


# -- modes -----------------------------------------------------------------------------------

def test_hold_via_do_set_mode_stops_a_reposition_and_keeps_position(flying_sim):
    # Given a vehicle flying to a point 30 m north (DO_REPOSITION)
    sim = flying_sim
    x, y, alt = global_of(sim, 30.0, 0.0, sim.home[2] - 2.0)
    assert sim.command_int(REPOSITION, M.MAV_FRAME_GLOBAL_INT, NAN, 1, NAN, NAN, x, y, alt).result == OK
    sim.fly(1.5)
    assert sim.state.vel_ned_m_s[0] > 0.3
    where = sim.pos
    # When MAVSDK's hold() sends DO_SET_MODE [1|128, 4, 3]
    ack = sim.set_mode(4, 3)
    track = []
    sim.fly(5.0, hook=lambda s: track.append(s.pos[0]))
    stopped = sim.pos
    sim.fly(2.0)
    # Then it is ACCEPTED, AUTO LOITER is reported, and the vehicle brakes (MPC_ACC_HOR, MPC_JERK_AUTO)
    # to a stop ahead of where it was, far short of the point, without flying back, and stays there
    assert ack.result == OK and sim.nav == "LOITER"
    assert where[0] < stopped[0] < 15.0
    assert max(track) - stopped[0] < 0.1
    assert horizontal(sim.pos, stopped) < 0.05
    assert sim.heartbeat().custom_mode == (4 << 16) | (3 << 24)


def _reposition_to(sim, n, e, height):
    x, y, alt = global_of(sim, n, e, sim.home[2] - height)
    assert sim.command_int(REPOSITION, M.MAV_FRAME_GLOBAL_INT, NAN, 1, NAN, NAN, x, y, alt).result == OK
    assert sim.fly(10.0, until=lambda: math.dist(sim.pos, (n, e, sim.home[2] - height)) < 0.1)
    sim.fly(1.0)


def test_rtl_climbs_to_rtl_return_alt_returns_home_and_lands(flying_sim):
    # Given a vehicle hovering 2 m high, 2 m north and 1 m east of home
    sim = flying_sim
    _reposition_to(sim, 2.0, 1.0, 2.0)
    mark = sim.mark()
    track = []
    # When MAVSDK's return_to_launch() sends DO_SET_MODE [1|128, 4, 5]
    ack = sim.set_mode(4, 5)
    done = sim.fly(40.0, until=lambda: not sim.armed,
                   hook=lambda s: track.append((s.height(), horizontal(s.pos, s.home))))
    # Then it is ACCEPTED, AUTO RTL is reported, it climbs to RTL_RETURN_ALT (3 m) before going home,
    # arrives above home at that altitude, lands and disarms
    assert ack.result == OK and done
    assert modes(sim, mark)[0] == (4, 5)
    ret_alt = sim.params["RTL_RETURN_ALT"]
    top = max(h for h, _ in track)
    assert top == pytest.approx(ret_alt, abs=0.15)
    first_at_top = next(i for i, (h, _) in enumerate(track) if h > ret_alt - 0.1)
    assert track[first_at_top][1] > 2.0  # climbed before returning
    assert any(h > ret_alt - 0.2 and d < 0.3 for h, d in track)  # above home at the return altitude
    assert sim.commander.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert abs(sim.home[2] - sim.truth_pos[2]) < 0.05
    assert horizontal(sim.pos, sim.home) < 0.5


def test_rtl_touches_down_at_home_within_the_acceptance_radius(flying_sim):
    # Given a vehicle hovering 2 m north and 1 m east of home
    sim = flying_sim
    _reposition_to(sim, 2.0, 1.0, 2.0)
    # When it returns to launch and lands
    sim.set_mode(4, 5)
    assert sim.fly(40.0, until=lambda: not sim.armed)
    # Then it touches down at home (within NAV_ACC_RAD)
    assert horizontal(sim.truth_pos, sim.home) <= sim.params["NAV_ACC_RAD"]


def test_mission_mode_without_a_mission_is_denied_with_a_reason(ground_sim):
    # Given no mission on board
    sim = ground_sim
    assert not sim.vehicle.missions.items(0)
    mark = sim.mark()
    # When MAVSDK's start_mission() sends DO_SET_MODE [1, 4, 4]
    ack = sim.set_mode(4, 4)
    sim.fly(0.05)
    # Then it is DENIED with a STATUSTEXT and the mode stays AUTO LOITER
    assert ack.result == M.MAV_RESULT_DENIED
    assert any("Mission" in t and "denied" in t for t in sim.texts(mark))
    assert sim.nav == "LOITER"


def test_set_mode_message_with_a_px4_custom_mode_switches_mode(flying_sim):
    # Given a vehicle hovering in AUTO LOITER
    sim = flying_sim
    hb = sim.heartbeat()
    # When QGC sends SET_MODE (#11) with base_mode | CUSTOM and the full PX4 custom_mode of AUTO LAND
    mark = sim.send(M.MAVLink_set_mode_message(1, hb.base_mode | 1, (4 << 16) | (6 << 24)))
    sim.fly(1.1)
    # Then the next heartbeat shows AUTO LAND (no COMMAND_ACK is needed for SET_MODE)
    assert sim.nav == "LAND"
    assert sim.heartbeat(mark).custom_mode == (4 << 16) | (6 << 24)
    # And SET_MODE back to AUTO LOITER (Hold) is applied too
    mark = sim.send(M.MAVLink_set_mode_message(1, hb.base_mode | 1, (4 << 16) | (3 << 24)))
    sim.fly(1.1)
    assert sim.nav == "LOITER" and sim.heartbeat(mark).custom_mode == (4 << 16) | (3 << 24)
    assert sim.armed and sim.height() > 1.0  # 1.1 s of LAND at MPC_LAND_SPEED 0.7 m/s


@pytest.mark.parametrize("main, name", [(1, "MANUAL"), (2, "ALTCTL"), (5, "ACRO"), (7, "STABILIZED")])
def test_manual_modes_are_temporarily_rejected_without_manual_control_input(ground_sim, main, name):
    # Given a vehicle with no RC / MANUAL_CONTROL input
    sim = ground_sim
    mark = sim.mark()
    # When a manual mode is requested with DO_SET_MODE [1, main, 0]
    ack = sim.set_mode(main, 0)
    sim.fly(0.05)
    # Then it is TEMPORARILY_REJECTED, a STATUSTEXT says no manual control input, and the mode is unchanged
    assert ack.result == TEMP
    assert any(name in t and "no manual control" in t for t in sim.texts(mark))
    assert sim.nav == "LOITER"


# -- DO_REPOSITION -------------------------------------------------------------------------------

@pytest.mark.parametrize("frame", [M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT],
                         ids=["frame0-mavsdk-4.1", "frame5-mavsdk-server-4.0"])
def test_do_reposition_command_int_with_change_mode_flies_there_in_hold(flying_sim, frame):
    # Given a vehicle hovering above home
    sim = flying_sim
    target = (1.5, -1.0, sim.home[2] - 2.5)
    x, y, alt = global_of(sim, *target)
    mark = sim.mark()
    # When MAVSDK's goto_location sends COMMAND_INT DO_REPOSITION (param2 = 1, yaw NaN, AMSL altitude)
    ack = sim.command_int(REPOSITION, frame, NAN, 1, NAN, NAN, x, y, alt)
    sim.fly(6.0)
    # Then it is ACCEPTED, the mode is AUTO LOITER, and the vehicle is at the point
    assert ack.result == OK
    assert modes(sim, mark)[-1] == (4, 3)
    assert math.dist(sim.truth_pos, target) < 0.1


def test_do_reposition_without_the_change_mode_flag_is_unsupported(flying_sim):
    # Given a vehicle hovering
    sim = flying_sim
    before = sim.pos
    x, y, alt = global_of(sim, 2.0, 0.0, sim.home[2] - 2.0)
    # When DO_REPOSITION arrives with param2 = 0
    ack = sim.command_int(REPOSITION, M.MAV_FRAME_GLOBAL_INT, NAN, 0, NAN, NAN, x, y, alt)
    sim.fly(2.0)
    # Then it is UNSUPPORTED (PX4) and the vehicle stays
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    assert horizontal(sim.pos, before) < 0.05 and sim.nav == "LOITER"


# -- the arm -------------------------------------------------------------------------------------

def test_do_set_actuator_moves_the_arm_joints_over_their_range(flying_sim):
    # Given a vehicle hovering with the arm stowed
    sim = flying_sim
    lo, hi = sim.params["AM_Q_MIN_RAD"], sim.params["AM_Q_MAX_RAD"]

    def q_of(v):
        return lo + (v + 1) / 2 * (hi - lo)

    # When MAVSDK's set_actuator(1, 0.5) and set_actuator(2, -0.5) land in one DO_SET_ACTUATOR (p7 = set 0)
    ack = sim.command(SET_ACTUATOR, 0.5, -0.5, NAN, NAN, NAN, NAN, 0)
    sim.fly(3.0)  # a minimum-jerk path at AM_Q_RATE (1 rad/s peak): 2.7 s for 1.4 rad
    # Then it is ACCEPTED and the joints go to the mapped angles
    assert ack.result == OK
    assert sim.truth.q_rad == pytest.approx((q_of(0.5), q_of(-0.5)), abs=0.03)
    # And NaN keeps a joint where it is
    ack = sim.command(SET_ACTUATOR, NAN, 0.0, NAN, NAN, NAN, NAN, 0)
    sim.fly(2.0)
    assert ack.result == OK
    assert sim.truth.q_rad == pytest.approx((q_of(0.5), q_of(0.0)), abs=0.03)
    assert sim.armed and sim.height() > 1.7


@pytest.mark.parametrize("p1, p2", [(1.5, NAN), (NAN, -1.01), (math.inf, 0.0)])
def test_do_set_actuator_outside_minus_one_to_one_is_denied(flying_sim, p1, p2):
    # Given a vehicle hovering with the arm stowed
    sim = flying_sim
    q0 = sim.truth.q_rad
    target0 = sim.core.bus.joint_target
    mark = sim.mark()
    # When an actuator value outside -1..1 arrives
    ack = sim.command(SET_ACTUATOR, p1, p2, NAN, NAN, NAN, NAN, 0)
    sim.fly(1.0)
    # Then it is DENIED with a reason and the arm does not move
    assert ack.result == M.MAV_RESULT_DENIED
    assert sim.texts(mark)
    assert sim.core.bus.joint_target == target0
    assert sim.truth.q_rad == pytest.approx(q0, abs=0.02)


@pytest.mark.parametrize("speed", [0.0, 50.0, -3.0])
def test_do_change_speed_out_of_range_is_denied(ground_sim, speed):
    # Given the cruise speed MPC_XY_CRUISE
    sim = ground_sim
    before = sim.params["MPC_XY_CRUISE"]
    # When set_current_speed sends DO_CHANGE_SPEED [1, speed, -1, 0] with an impossible speed
    ack = sim.command(CHANGE_SPEED, 1, speed, -1, 0)
    # Then it is DENIED and the cruise speed is unchanged
    assert ack.result == M.MAV_RESULT_DENIED
    assert sim.params["MPC_XY_CRUISE"] == before


def test_do_change_speed_sets_the_cruise_speed_of_the_flight_not_the_parameter(flying_sim):
    # Given a goto 40 m north at the default cruise speed (MPC_XY_CRUISE 5 m/s)
    sim = flying_sim
    n, e, d = sim.pos
    lat, lon, alt = sim.commander.origin.to_global(n + 40.0, e, d)
    assert sim.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, -1, 1, math.nan, math.nan,
                           int(lat * 1e7), int(lon * 1e7), alt).result == OK
    sim.fly(4.0)
    assert math.hypot(*sim.state.vel_ned_m_s[:2]) == pytest.approx(5.0, abs=0.3)
    # When set_current_speed(2.0) arrives during the leg
    ack = sim.command(CHANGE_SPEED, 1, 2.0, -1, 0)
    sim.fly(3.0)
    # Then, as PX4's navigator, the vehicle slows to 2 m/s at once, and MPC_XY_CRUISE is unchanged
    assert ack.result == OK
    assert math.hypot(*sim.state.vel_ned_m_s[:2]) == pytest.approx(2.0, abs=0.2)
    mark = sim.send(M.MAVLink_param_request_read_message(1, 1, b"MPC_XY_CRUISE", -1))
    sim.fly(0.02)
    assert sim.replies("PARAM_VALUE", mark)[0].param_value == pytest.approx(5.0)
    # And the next mode (RTL) starts at the default again: PX4 resets the cruising speed on activation
    assert sim.set_mode(4, 5).result == OK
    assert sim.commander.cruise_m_s == 0.0


# -- the end-effector ----------------------------------------------------------------------------

def test_end_effector_waypoint_command_moves_the_end_effector_to_the_point(flying_sim):
    # Given a vehicle hovering with the arm stowed
    sim = flying_sim
    ee0 = sim.ee()
    target = (ee0[0] + 0.2, ee0[1] + 0.1, ee0[2] - 0.1)
    # When COMMAND_LONG 45080 arrives (hold 0, radius 0, pitch 0 deg, yaw 0 deg, local NED x, y, z)
    ack = sim.command(EE_WAYPOINT, 0, 0, 0, 0, *target)
    reached = sim.fly(12.0, until=lambda: math.dist(sim.ee(), target) < 0.003)
    # Then it is ACCEPTED, the mode is hold, and the vehicle's own EE estimate converges within a few mm
    # and stays there once settled (and the truth agrees)
    assert ack.result == OK and sim.nav == "LOITER"
    assert reached, math.dist(sim.ee(), target)
    sim.fly(2.0)
    errs = []
    sim.fly(1.0, hook=lambda s: errs.append(math.dist(s.ee(), target)))
    assert max(errs) < 0.005
    assert math.dist(sim.truth.ee_pos_ned_m, target) < 0.006
    st = sim.last("END_EFFECTOR_STATE")
    assert st.target == pytest.approx(list(target), abs=1e-4) and st.position_error < 0.005


def test_end_effector_waypoint_command_on_the_ground_is_temporarily_rejected(ground_sim):
    sim = ground_sim
    ee0 = sim.ee()
    mark = sim.mark()
    ack = sim.command(EE_WAYPOINT, 0, 0, 0, 0, ee0[0], ee0[1], ee0[2] - 1.0)
    sim.fly(0.05)
    assert ack.result == TEMP
    assert any("not flying" in t for t in sim.texts(mark))
    assert not sim.armed


def test_end_effector_waypoint_with_nan_pitch_and_yaw_keeps_the_current_ones(flying_sim):
    # Given an end-effector target with yaw 90 deg and pitch 10 deg
    sim = flying_sim
    ee0 = sim.ee()
    first = (ee0[0] + 0.1, ee0[1], ee0[2] - 0.05)
    assert sim.command(EE_WAYPOINT, 0, 0, 10, 90, *first).result == OK
    sim.fly(1.0)
    # When the next 45080 moves the point with pitch and yaw NaN
    second = (first[0], first[1] + 0.1, first[2])
    assert sim.command(EE_WAYPOINT, 0, 0, NAN, NAN, *second).result == OK
    sim.fly(0.2)
    # Then the target keeps yaw 90 deg and pitch 10 deg
    t = sim.core.bus.ee_target
    assert t.pos_ned_m == pytest.approx(second, abs=1e-5)
    assert t.yaw_rad == pytest.approx(math.radians(90), abs=1e-4)
    assert t.pitch_rad == pytest.approx(math.radians(10), abs=1e-4)
