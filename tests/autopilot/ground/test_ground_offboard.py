"""Offboard control as MAVSDK's Offboard plugin drives it (contract §5): one fresh setpoint is enough to
enter OFFBOARD, setpoints are streamed at 20 Hz, the stream's loss is a failsafe, bad setpoints are
refused with a STATUSTEXT. Plus the dialect's SET_END_EFFECTOR_POSITION_TARGET.
"""

from __future__ import annotations

import math

import pytest

from mavlink_dialect import mavlink as M

NAN = math.nan
POSITION_MASK = 2552  # MAVSDK set_position_ned: x, y, z, yaw
VELOCITY_MASK = 2503  # MAVSDK set_velocity_ned: vx, vy, vz, yaw
ATTITUDE_MASK = 7  # MAVSDK set_attitude: body rates ignored
LOCAL_NED = M.MAV_FRAME_LOCAL_NED
OK = M.MAV_RESULT_ACCEPTED


def pos_sp(x, y, z, yaw=0.0, mask=POSITION_MASK, vx=0.0, vy=0.0, vz=0.0):
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, LOCAL_NED, mask, x, y, z, vx, vy, vz,
                                                           0.0, 0.0, 0.0, yaw, 0.0)


def vel_sp(vx, vy, vz, yaw=0.0):
    return pos_sp(0.0, 0.0, 0.0, yaw, VELOCITY_MASK, vx, vy, vz)


def att_sp(roll_rad, thrust):
    q = [math.cos(roll_rad / 2), math.sin(roll_rad / 2), 0.0, 0.0]
    return M.MAVLink_set_attitude_target_message(0, 1, 1, ATTITUDE_MASK, q, 0.0, 0.0, 0.0, thrust)


def ee_sp(x, y, z, yaw=0.0, pitch=0.0, mask=0, frame=LOCAL_NED):
    return M.MAVLink_set_end_effector_position_target_message(0, 1, 1, frame, mask, x, y, z, 0, 0, yaw, pitch)


def stream(sim, msg, seconds, hz=20.0, hook=None):
    """Send `msg` at `hz` for `seconds`, as MAVSDK's offboard plugin repeats its last setpoint."""
    for _ in range(int(round(seconds * hz))):
        sim.send(msg)
        sim.fly(1.0 / hz, hook=hook)


def start_offboard(sim, first):
    sim.send(first)
    ack = sim.set_mode(6, 0)
    assert ack.result == OK, ack
    return ack


def test_offboard_without_a_recent_setpoint_is_temporarily_rejected(flying_sim):
    # Given a hovering vehicle that never received a setpoint
    sim = flying_sim
    mark = sim.mark()
    # When DO_SET_MODE [1|128, 6, 0] arrives
    ack = sim.set_mode(6, 0)
    sim.fly(0.05)
    # Then it is TEMPORARILY_REJECTED with a STATUSTEXT and the vehicle stays in hold
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("OFFBOARD" in t and "denied" in t for t in sim.texts(mark))
    assert sim.nav == "LOITER"


def test_offboard_with_a_setpoint_older_than_com_of_loss_t_is_temporarily_rejected(flying_sim):
    # Given a setpoint received 1.5 s ago (COM_OF_LOSS_T = 1 s)
    sim = flying_sim
    sim.send(pos_sp(*sim.pos))
    sim.fly(sim.params["COM_OF_LOSS_T"] + 0.5)
    # When OFFBOARD is requested
    ack = sim.set_mode(6, 0)
    # Then it is refused
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED and sim.nav == "LOITER"


def test_offboard_with_one_position_setpoint_is_accepted_and_flies_there(flying_sim):
    # Given a hovering vehicle and one SET_POSITION_TARGET_LOCAL_NED with MAVSDK's mask 2552
    sim = flying_sim
    target = (1.0, 0.5, sim.home[2] - 2.5)
    mark = sim.mark()
    # When OFFBOARD is requested right after it (MAVSDK: set_position_ned() then start())
    ack = start_offboard(sim, pos_sp(*target))
    stream(sim, pos_sp(*target), 5.0)
    # Then it is ACCEPTED, the heartbeat shows OFFBOARD (6/0) and the vehicle is at the setpoint
    assert ack.result == OK
    assert sim.heartbeat(mark).custom_mode == 6 << 16
    assert sim.nav == "OFFBOARD"
    assert math.dist(sim.truth_pos, target) < 0.1


def test_offboard_velocity_setpoints_move_the_vehicle_at_the_commanded_speed(flying_sim):
    # Given a vehicle in OFFBOARD fed MAVSDK's velocity setpoints (mask 2503) at 20 Hz
    sim = flying_sim
    start_offboard(sim, vel_sp(0.5, 0.0, 0.0))
    p0 = sim.pos
    # When it is told 0.5 m/s north for 3 s
    stream(sim, vel_sp(0.5, 0.0, 0.0), 3.0)
    # Then it moved north at about that speed, and no other way
    moved = sim.pos[0] - p0[0]
    assert moved == pytest.approx(1.5, rel=0.25)
    assert abs(sim.pos[1] - p0[1]) < 0.1 and abs(sim.pos[2] - p0[2]) < 0.1
    assert sim.state.vel_ned_m_s[0] == pytest.approx(0.5, abs=0.15)


@pytest.mark.parametrize("hz", [5.0, 50.0])
def test_offboard_velocity_setpoints_give_the_commanded_speed_at_any_stream_rate(flying_sim, hz):
    # Given a vehicle in OFFBOARD
    sim = flying_sim
    start_offboard(sim, vel_sp(0.5, 0.0, 0.0))
    p0 = sim.pos
    # When 0.5 m/s north is streamed at another rate than MAVSDK's 20 Hz
    stream(sim, vel_sp(0.5, 0.0, 0.0), 3.0, hz)
    # Then the speed is still 0.5 m/s
    assert sim.state.vel_ned_m_s[0] == pytest.approx(0.5, abs=0.15)
    assert sim.pos[0] - p0[0] == pytest.approx(1.5, rel=0.25)


def test_offboard_setpoint_honours_the_per_axis_ignore_bits(flying_sim):
    # Given a vehicle in OFFBOARD holding (1.0, 0.5) at 2 m
    sim = flying_sim
    hold = (1.0, 0.5, sim.home[2] - 2.0)
    start_offboard(sim, pos_sp(*hold))
    stream(sim, pos_sp(*hold), 4.0)
    # When a setpoint gives z as a position and x, y as a velocity of 0 (x, y, vz ignored: their
    # fields hold garbage the vehicle must not read)
    mask = 1 | 2 | 32 | (0b111 << 6) | 2048
    stream(sim, pos_sp(50.0, -50.0, sim.home[2] - 2.5, mask=mask, vx=0.0, vy=0.0, vz=3.0), 3.0)
    # Then it climbs to the new z and stays where it was horizontally
    assert math.hypot(sim.pos[0] - 1.0, sim.pos[1] - 0.5) < 0.15
    assert sim.pos[2] == pytest.approx(sim.home[2] - 2.5, abs=0.1)


def test_offboard_setpoint_with_an_axis_left_out_is_flown_as_px4_failsafe_setpoint(flying_sim):
    # Given a vehicle in OFFBOARD holding (1.0, 0.5) at 2 m
    sim = flying_sim
    hold = (1.0, 0.5, sim.home[2] - 2.0)
    start_offboard(sim, pos_sp(*hold))
    stream(sim, pos_sp(*hold), 4.0)
    mark = sim.mark()
    # When a setpoint commands only z (x and y ignored, no velocity or acceleration for them)
    stream(sim, pos_sp(0.0, 0.0, sim.home[2] - 2.5, mask=POSITION_MASK | 1 | 2), 3.0)
    # Then, as PX4's PositionControl input check, it is not flown: the vehicle stops and holds where
    # it is (z included), and a STATUSTEXT says why
    assert any("invalid setpoint" in t for t in sim.texts(mark))
    assert math.dist(sim.pos, hold) < 0.1
    assert sim.nav == "OFFBOARD"


def test_offboard_attitude_setpoint_with_thrust_is_accepted_and_flown(flying_sim):
    # Given a hovering vehicle and MAVSDK's set_attitude (mask 7, roll 5 deg, hover thrust)
    sim = flying_sim
    roll = math.radians(5)
    hover = sim.params["VEH_MASS_KG"] * 9.81 / (4 * sim.params["CA_ROT_TMAX_N"])
    mark = sim.mark()
    # When OFFBOARD starts with it and the setpoint is streamed for 1 s
    ack = start_offboard(sim, att_sp(roll, hover))
    stream(sim, att_sp(roll, hover), 1.0)
    # Then it is ACCEPTED, no STATUSTEXT refuses it, and the vehicle flies that roll, drifting east
    assert ack.result == OK and sim.nav == "OFFBOARD"
    assert not any("ffboard" in t for t in sim.texts(mark))
    assert math.degrees(sim.state.roll_rad) == pytest.approx(5.0, abs=1.0)
    assert sim.state.vel_ned_m_s[1] > 0.3
    assert abs(sim.state.vel_ned_m_s[2]) < 0.5


def test_offboard_end_effector_setpoint_moves_the_end_effector(flying_sim):
    # Given a hovering vehicle with the arm stowed
    sim = flying_sim
    ee0 = sim.ee()
    target = (ee0[0] + 0.1, ee0[1] - 0.1, ee0[2] - 0.05)
    d0 = math.dist(ee0, target)
    # When OFFBOARD is entered with SET_END_EFFECTOR_POSITION_TARGET (local NED) and it is streamed
    start_offboard(sim, ee_sp(*target))
    stream(sim, ee_sp(*target), 4.0)
    # Then the end-effector is under CLIK control towards that target and got closer (how close: see the
    # xfail below)
    assert sim.nav == "OFFBOARD"
    assert sim.core.bus.ee_target.pos_ned_m == pytest.approx(target, abs=1e-5)
    assert math.dist(sim.ee(), target) < 0.9 * d0
    assert sim.last("END_EFFECTOR_STATE").status in (1, 2)  # tracking a target


def test_a_streamed_end_effector_setpoint_converges_like_a_single_target(flying_sim):
    # Given a hovering vehicle with the arm stowed
    sim = flying_sim
    ee0 = sim.ee()
    target = (ee0[0] + 0.1, ee0[1] - 0.1, ee0[2] - 0.05)
    # When the same EE setpoint is streamed at 20 Hz in OFFBOARD for 8 s
    start_offboard(sim, ee_sp(*target))
    stream(sim, ee_sp(*target), 8.0)
    # Then the end-effector is within a few mm of it
    assert math.dist(sim.ee(), target) < 0.005


def test_offboard_stream_loss_triggers_the_failsafe_and_the_vehicle_holds(flying_sim):
    # Given a vehicle in OFFBOARD at a position setpoint
    sim = flying_sim
    target = (0.5, 0.0, sim.home[2] - 2.0)
    start_offboard(sim, pos_sp(*target))
    stream(sim, pos_sp(*target), 3.0)
    mark = sim.mark()
    t_last = sim.now_us
    # When the stream stops for longer than COM_OF_LOSS_T
    lost = sim.fly(2.0, until=lambda: sim.nav != "OFFBOARD")
    t_lost = sim.now_us
    where = sim.pos
    sim.fly(2.0)
    # Then after COM_OF_LOSS_T the failsafe is announced, the mode leaves OFFBOARD for hold, and the
    # vehicle stays where it was
    assert lost
    assert (t_lost - t_last) * 1e-6 == pytest.approx(sim.params["COM_OF_LOSS_T"], abs=0.1)
    texts = sim.texts(mark)
    assert "Offboard signal lost" in texts
    assert any("Failsafe" in t for t in texts)
    assert sim.nav == "LOITER" and sim.armed
    assert sim.heartbeat().custom_mode == (4 << 16) | (3 << 24)
    assert math.dist(sim.pos, where) < 0.05


@pytest.mark.parametrize("field", ["x", "y", "z"])
def test_offboard_nan_position_setpoint_is_ignored_with_a_statustext(flying_sim, field):
    # Given a vehicle in OFFBOARD holding a setpoint
    sim = flying_sim
    hold = (0.0, 0.0, sim.home[2] - 2.0)
    start_offboard(sim, pos_sp(*hold))
    stream(sim, pos_sp(*hold), 1.0)
    before = sim.core.bus.trajectory_setpoint
    coords = dict(zip("xyz", hold))
    coords[field] = NAN
    mark = sim.mark()
    # When a setpoint with NaN in a used field arrives (in between the good ones)
    sim.send(pos_sp(coords["x"], coords["y"], coords["z"]))
    stream(sim, pos_sp(*hold), 1.0)
    # Then a STATUSTEXT says it was ignored and the target did not change
    assert any("non-finite" in t or "ignored" in t for t in sim.texts(mark))
    assert sim.core.bus.trajectory_setpoint.pos_ned_m == before.pos_ned_m
    assert sim.nav == "OFFBOARD" and math.dist(sim.pos, hold) < 0.1


def test_offboard_position_outside_the_geofence_is_rejected_with_a_statustext(make_sim):
    # Given a vehicle in OFFBOARD and GF_MAX_HOR_DIST = 50 m
    sim = make_sim("ground", overrides={"GF_MAX_HOR_DIST": 50.0})
    sim.fly(0.5)
    sim.takeoff()
    hold = (0.0, 0.0, sim.home[2] - 2.0)
    start_offboard(sim, pos_sp(*hold))
    stream(sim, pos_sp(*hold), 0.5)
    fence = sim.params["GF_MAX_HOR_DIST"]
    mark = sim.mark()
    # When a setpoint 60 m away arrives
    sim.send(pos_sp(fence + 10.0, 0.0, hold[2]))
    stream(sim, pos_sp(*hold), 1.0)
    # Then it is rejected with a STATUSTEXT naming the fence and the vehicle stays
    assert any("rejected" in t and "GF_MAX_HOR" in t for t in sim.texts(mark))  # STATUSTEXT: 50 chars
    assert sim.core.bus.trajectory_setpoint.pos_ned_m == pytest.approx(hold, abs=1e-6)
    assert math.dist(sim.pos, hold) < 0.1


def test_offboard_end_effector_target_below_the_floor_is_rejected_with_a_statustext(flying_sim):
    # Given a vehicle in OFFBOARD with an EE target and EE_MIN_ALT = 0.05 m
    sim = flying_sim
    ee0 = sim.ee()
    start_offboard(sim, ee_sp(*ee0))
    stream(sim, ee_sp(*ee0), 0.5)
    mark = sim.mark()
    # When an EE target 0.2 m below home's level arrives
    sim.send(ee_sp(ee0[0], ee0[1], sim.home[2] + 0.2))
    sim.fly(0.05)
    # Then it is rejected and the EE target stays
    assert any("EE target rejected" in t for t in sim.texts(mark))
    assert sim.core.bus.ee_target.pos_ned_m == pytest.approx(ee0, abs=1e-5)
