"""The arm's servos as real hardware: powered with the autopilot, they hold the arm while the rotors
are disarmed, and every stow or joint-target motion is a rate-limited path that never saturates a
servo (in-process vehicle, real plant, fake sensor clock; judged from the torques sent and the
plant's joint angles)."""

from __future__ import annotations

import math

from mavlink_dialect import mavlink as M


def record(sim, seconds: float, rows: list) -> None:
    def hook(s):
        sent = s.vehicle.failures.sent
        rows.append((s.now_us * 1e-6, sent[1], sent[2], s.truth.q_rad, s.truth.qdot_rad_s, s.armed))
    sim.fly(seconds, hook=hook, every_s=0.002)


def test_disarmed_the_servos_hold_the_arm_and_the_rotors_are_off(make_sim):
    # Given a vehicle switched on on the ground, never armed
    sim = make_sim("ground")
    rows: list = []
    record(sim, 3.0, rows)
    q0 = rows[0][3]
    # Then the arm stays where it was switched on (it used to fall to about +-37 deg), held by torque
    assert all(math.dist(r[3], q0) < 0.02 for r in rows)
    assert all(r[1] == (0.0, 0.0, 0.0, 0.0) for r in rows)
    assert max(abs(t) for r in rows[100:] for t in r[2]) > 0.01, "no holding torque"


def test_stowing_at_arming_is_a_rate_limited_path_without_saturation(make_sim):
    # Given a stow pose away from where the arm was switched on
    sim = make_sim("ground", overrides={"AM_STOW_Q1": 0.6, "AM_STOW_Q2": -0.8})
    sim.fly(0.5)
    lim, rate = sim.params["AM_TAU_MAX_NM"], sim.params["AM_Q_RATE"]
    # When it is armed
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    rows: list = []
    record(sim, 2.5, rows)
    # Then the arm goes there smoothly: within the speed limit, far from the servo's torque limit
    peak_tau = max(abs(t) for r in rows for t in r[2])
    peak_speed = max(abs(w) for r in rows for w in r[4])
    print(f"\nstow 0.6/-0.8 rad at AM_Q_RATE {rate} rad/s: peak torque {peak_tau:.2f} of {lim} N m, "
          f"peak joint speed {peak_speed:.2f} rad/s")
    assert peak_tau < 0.5 * lim
    assert peak_speed < 1.1 * rate
    assert math.dist(rows[-1][3], (0.6, -0.8)) < 0.01


def test_a_whole_flight_never_saturates_a_servo_and_the_arm_stays_put_after_landing(flying_sim):
    # Given a vehicle hovering after takeoff
    sim = flying_sim
    lim = sim.params["AM_TAU_MAX_NM"]
    rows: list = []
    # When it flies the end-effector to a target, holds, lands and disarms by itself
    p = sim.pos
    ack = sim.command(M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT, 0, 0, 0, math.nan, p[0] + 0.3, p[1], p[2] + 0.2)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    record(sim, 5.0, rows)
    sim.set_mode(4, 3)
    record(sim, 2.0, rows)
    assert sim.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
    record(sim, 12.0, rows)
    assert not sim.armed
    q_disarmed = sim.truth.q_rad
    record(sim, 2.0, rows)
    # Then no servo saturated, and once disarmed the arm stayed where it was flown to
    peak = max(abs(t) for r in rows for t in r[2])
    print(f"\nwhole flight: peak servo torque {peak:.2f} of {lim} N m")
    assert peak < 0.9 * lim
    assert math.dist(sim.truth.q_rad, q_disarmed) < 0.02
