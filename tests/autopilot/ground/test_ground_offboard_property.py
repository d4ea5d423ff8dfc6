"""Property: no offboard setpoint PX4 accepts flips the vehicle.

Seeded random sequences of every kind of offboard setpoint, with values across (and beyond) what PX4's
mavlink receiver accepts: SET_POSITION_TARGET_LOCAL_NED position, position + velocity (+ acceleration),
velocity, acceleration, body-frame velocity with yaw or yaw rate, SET_POSITION_TARGET_GLOBAL_INT,
SET_ATTITUDE_TARGET attitude + thrust (roll and pitch up to 80 deg, thrust 0..1) and body rates + thrust
(up to 4 rad/s), each streamed for a random time at a random rate (5-50 Hz), switching kinds abruptly.
Every sequence starts hovering 50 m up (thrust 0 for a second drops the vehicle 10 m: the ground is
not what is tested). Checked at every physics step: the attitude setpoint never tilts beyond
MPC_TILTMAX_AIR (PX4's parameter truncates exactly that), the real vehicle never tilts more than
TRACKING_MARGIN_DEG beyond it (the attitude loop's overshoot when a setpoint at the limit moves fast:
up to about 3 deg seen over 30 seeds), no rotor is saturated for more than 0.5 s in a row, the failure
detector never fires, and the vehicle stays armed and in OFFBOARD.
"""

from __future__ import annotations

import math
import random

import pytest

from mavlink_dialect import mavlink as M

NAN = math.nan
LOCAL, BODY, GLOBAL_REL = M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
IGNORE_POS, IGNORE_VEL, IGNORE_ACC = 0b111, 0b111 << 3, 0b111 << 6
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048
KINDS = ("position", "position_velocity", "position_velocity_acceleration", "velocity", "acceleration",
         "velocity_body", "global", "attitude", "body_rates")
SEQUENCES = 12
TRACKING_MARGIN_DEG = 5.0
SETPOINTS_PER_SEQUENCE = 7


def yaw_fields(rng):
    """Yaw, yaw rate or neither, as PX4 accepts them."""
    choice = rng.randrange(3)
    yaw = rng.uniform(-math.pi, math.pi)
    rate = rng.uniform(-4.0, 4.0)
    if choice == 0:
        return yaw, 0.0, IGNORE_YAW_RATE
    if choice == 1:
        return 0.0, rate, IGNORE_YAW
    return 0.0, 0.0, IGNORE_YAW | IGNORE_YAW_RATE


def random_setpoint(rng, sim, start):
    kind = rng.choice(KINDS)
    n0, e0, d0 = start
    pos = (n0 + rng.uniform(-40, 40), e0 + rng.uniform(-40, 40), d0 + rng.uniform(-15, 15))
    vel = (rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-5, 5))  # beyond MPC_*_VEL_MAX too
    acc = (rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-6, 6))
    yaw, rate, ymask = yaw_fields(rng)
    if kind in ("attitude", "body_rates"):
        thrust = rng.uniform(0.0, 1.0)
        if kind == "attitude":
            r, p, y = (rng.uniform(-1.4, 1.4) / 2, rng.uniform(-1.4, 1.4) / 2, rng.uniform(-math.pi, math.pi) / 2)
            q = [math.cos(r) * math.cos(p) * math.cos(y) + math.sin(r) * math.sin(p) * math.sin(y),
                 math.sin(r) * math.cos(p) * math.cos(y) - math.cos(r) * math.sin(p) * math.sin(y),
                 math.cos(r) * math.sin(p) * math.cos(y) + math.sin(r) * math.cos(p) * math.sin(y),
                 math.cos(r) * math.cos(p) * math.sin(y) - math.sin(r) * math.sin(p) * math.cos(y)]
            return kind, M.MAVLink_set_attitude_target_message(0, 1, 1, 7, q, 0.0, 0.0, 0.0, thrust), 1.0
        rates = [rng.uniform(-4, 4) for _ in range(3)]
        return kind, M.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1.0, 0, 0, 0], *rates, thrust), 1.0
    if kind == "global":
        lat, lon, _ = sim.commander.origin.to_global(*pos)
        mask = IGNORE_VEL | IGNORE_ACC | ymask
        return kind, M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, GLOBAL_REL, mask, int(lat * 1e7), int(lon * 1e7), sim.home[2] - pos[2], 0, 0, 0, 0, 0, 0,
            yaw, rate), 4.0
    frame = LOCAL
    mask = {"position": IGNORE_VEL | IGNORE_ACC, "position_velocity": IGNORE_ACC, "position_velocity_acceleration": 0,
            "velocity": IGNORE_POS | IGNORE_ACC, "acceleration": IGNORE_POS | IGNORE_VEL,
            "velocity_body": IGNORE_POS | IGNORE_ACC}[kind] | ymask
    if kind == "velocity_body":
        frame = BODY
    hold_s = 2.0 if kind in ("acceleration", "velocity", "velocity_body") else 4.0
    return kind, M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *pos, *vel, *acc, yaw, rate), \
        hold_s


@pytest.mark.parametrize("seed", range(SEQUENCES))
def test_random_offboard_setpoints_never_tilt_past_the_limit_saturate_or_trip_the_failure_detector(make_sim, seed):
    # Given a vehicle hovering 50 m up in OFFBOARD at a position setpoint
    sim = make_sim("hover", in_air=True, raise_m=50.0)
    sim.fly(1.0)
    start = sim.pos
    hold = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, LOCAL, IGNORE_VEL | IGNORE_ACC | IGNORE_YAW_RATE,
                                                           *start, 0, 0, 0, 0, 0, 0, 0.0, 0.0)
    sim.send(hold)
    assert sim.set_mode(6, 0).result == M.MAV_RESULT_ACCEPTED
    sim.watch.reset()
    mark = sim.mark()
    rng = random.Random(seed)
    flown = []
    # When random setpoints of random kinds follow each other, each streamed at a random rate
    for _ in range(SETPOINTS_PER_SEQUENCE):
        kind, msg, longest_s = random_setpoint(rng, sim, start)
        flown.append(kind)
        hz = rng.uniform(5.0, 50.0)
        for _ in range(max(1, int(rng.uniform(0.3, longest_s) * hz))):
            sim.send(msg)
            sim.fly(1.0 / hz)
    # Then no attitude setpoint tilted past MPC_TILTMAX_AIR and the vehicle followed within its tracking
    # margin, no rotor was saturated for more than 0.5 s, the failure detector never fired, and it is
    # still armed and in OFFBOARD
    texts = sim.texts(mark)
    limit = sim.params["MPC_TILTMAX_AIR"]
    assert sim.watch.max_setpoint_tilt_deg <= limit + 1e-6, (flown, sim.watch.max_setpoint_tilt_deg)
    assert sim.watch.max_tilt_deg <= limit + TRACKING_MARGIN_DEG, (flown, sim.watch.max_tilt_deg)
    assert sim.watch.longest_saturation_s <= 0.5, (flown, sim.watch.longest_saturation_s)
    assert not any("failure" in t for t in texts), (flown, texts)
    assert sim.armed and sim.nav == "OFFBOARD", (flown, texts)
