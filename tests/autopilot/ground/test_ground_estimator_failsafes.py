"""The estimator's gating, failover and the navigation-failure failsafe in flight: motion capture
made wrong, garbage or silent (MAV_CMD_INJECT_FAILURE, applied between plant and core) while the
vehicle hovers, judged from the plant's truth (where the vehicle physically went, how it tilted)
and what the ground station saw (in-process vehicle, real plant, fake sensor clock)."""

from __future__ import annotations

import math

from mavlink_dialect import mavlink as M

INJECT = M.MAV_CMD_INJECT_FAILURE
VIO, GPS = M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_UNIT_SENSOR_GPS


class Track:
    """Worst horizontal distance from the start (truth) and worst tilt (truth), while flying."""

    def __init__(self, sim):
        self.start = sim.truth_pos
        self.dist = self.tilt = 0.0

    def __call__(self, sim) -> None:
        self.dist = max(self.dist, math.dist(sim.truth_pos[:2], self.start[:2]))
        w, x, y, z = sim.truth.q_wxyz
        self.tilt = max(self.tilt, math.degrees(math.acos(min(1.0, 1 - 2 * (x * x + y * y)))))


def inject(sim, unit: int, kind: int) -> None:
    assert sim.command(INJECT, unit, kind, 0).result == M.MAV_RESULT_ACCEPTED


def test_a_motion_capture_jump_is_rejected_then_reset_onto_without_moving_the_vehicle(flying_sim):
    # Given a vehicle hovering on motion capture
    sim = flying_sim
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    home, target = sim.home, sim.core.bus.trajectory_setpoint.pos_ned_m
    track = Track(sim)
    mark = sim.mark()
    # When motion capture jumps 0.5 m north and stays there (a re-calibrated frame)
    inject(sim, VIO, M.FAILURE_TYPE_WRONG)
    sim.fly(4.0, hook=track)
    # Then the estimate is reset onto it after EKF2's 1 s, home and the setpoint move with it, and the
    # vehicle does not physically move (it used to fly 0.5 m south to follow the jump)
    assert sim.pos[0] - sim.truth_pos[0] > 0.45
    assert sim.home[0] - home[0] > 0.45 and sim.core.bus.trajectory_setpoint.pos_ned_m[0] - target[0] > 0.45
    assert track.dist < 0.05 and track.tilt < 3.0
    assert any(t.startswith("EKF ev_pos: position reset") for t in sim.texts(mark))
    assert sim.nav == "LOITER" and sim.armed


def test_garbage_motion_capture_hands_the_position_to_gps(flying_sim):
    sim = flying_sim
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    track = Track(sim)
    mark = sim.mark()
    # When motion capture sends random poses (within its range, so only the gate can tell)
    inject(sim, VIO, M.FAILURE_TYPE_GARBAGE)
    sim.fly(6.0, hook=track)
    # Then none is fused, motion capture fusion stops after 1 s, GPS and the barometer take over and the
    # hover holds; no failsafe is needed
    h = sim.core.estimator_health()
    assert {"gnss_pos", "gnss_vel", "baro_hgt"} <= set(h.aiding) and "ev_pos" not in h.aiding
    assert h.pos_reset_counter == 0 and h.position_valid
    texts = sim.texts(mark)
    assert "EKF ev_pos fusion stopped: fusion failing: innovation rejected for 1.0 s" in texts
    assert "EKF gnss_pos fusion started" in texts
    assert track.dist < 0.3 and track.tilt < 5.0
    assert sim.nav == "LOITER" and sim.armed


def test_no_position_source_left_descends_level_lands_and_disarms(flying_sim):
    # Given a vehicle hovering 2 m up
    sim = flying_sim
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    track = Track(sim)
    ground_d = sim.home[2]
    mark = sim.mark()
    # When motion capture and GPS both stop
    inject(sim, VIO, M.FAILURE_TYPE_OFF)
    inject(sim, GPS, M.FAILURE_TYPE_OFF)
    # Then after EKF2's 5 s of dead reckoning the position is invalid and the failsafe descends
    assert sim.fly(6.0, until=lambda: sim.nav == "DESCEND")
    hb_mark = sim.mark()
    sim.fly(1.1)
    hb = sim.heartbeat(hb_mark)
    assert hb.custom_mode == (4 << 16) | (6 << 24) and hb.system_status == M.MAV_STATE_CRITICAL  # AUTO.LAND
    texts = sim.texts(mark)
    assert any(t.startswith("Navigation failure: position aid lost") for t in texts)
    assert "Failsafe (navigation failure): autopilot disengaged, descending" in texts
    # ... level, on the barometer's height, lands and disarms, without an attitude failure
    assert sim.fly(15.0, until=lambda: not sim.armed)
    assert abs(sim.truth_pos[2] - ground_d) < 0.1
    assert track.tilt < 5.0 and track.dist < 1.5
    texts = sim.texts(mark)
    assert "Landing detected" in texts and "Disarmed by landing" in texts
    assert not any("Attitude failure" in t for t in texts)


def test_after_a_navigation_failure_landing_arming_waits_for_the_estimate_to_converge_then_flies_level(flying_sim):
    # Given a vehicle that lost every position source in flight, descended, landed and disarmed
    sim = flying_sim
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    inject(sim, VIO, M.FAILURE_TYPE_OFF)
    inject(sim, GPS, M.FAILURE_TYPE_OFF)
    assert sim.fly(25.0, until=lambda: not sim.armed)
    # and, on the ground, motion capture and GPS back, then an accelerometer wrong for a while (the
    # e2e flight's ground checks): the velocity ran away from the motion capture, which then kept
    # failing its gate and being reset onto once a second, and the next flight reached 60 deg
    inject(sim, VIO, M.FAILURE_TYPE_OK)
    inject(sim, GPS, M.FAILURE_TYPE_OK)
    sim.fly(1.0)
    accel = M.FAILURE_UNIT_SENSOR_ACCEL
    assert sim.command(INJECT, accel, M.FAILURE_TYPE_WRONG, 1).result == M.MAV_RESULT_ACCEPTED
    sim.fly(1.2)
    assert sim.command(INJECT, accel, M.FAILURE_TYPE_OK, 1).result == M.MAV_RESULT_ACCEPTED
    mark = sim.mark()
    sim.fly(0.2)
    # When arming right away, it is refused, the reason naming the failing source (motion capture, or GPS that took over)
    ack = sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    texts = sim.texts(mark)
    assert any(t.startswith("Arming denied: estimate not converged: ") for t in texts), texts
    # Then the estimate converges onto motion capture (one reset that also takes out the stale
    # velocity), the refusal clears within a few seconds and the next flight holds level
    assert sim.fly(6.0, until=lambda: not sim.vehicle.commander.checks(sim.now_us).arming_failures)
    h = sim.core.estimator_health()
    assert "ev_pos" in h.aiding and not h.rejected
    assert math.dist(sim.pos, sim.truth_pos) < 0.05
    resets = h.pos_reset_counter
    mark = sim.mark()
    track = Track(sim)
    sim.takeoff(settle_s=3.0)
    assert track.tilt < 10.0 and track.dist < 0.3, (track.tilt, track.dist)
    assert sim.core.estimator_health().pos_reset_counter == resets, sim.texts(mark)
    assert sim.nav == "LOITER" and sim.armed
