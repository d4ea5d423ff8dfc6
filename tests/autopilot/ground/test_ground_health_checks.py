"""Health and arming checks (autopilot.health_checks) on the in-process vehicle: what refuses arming
and says so, what the in-flight checks flag and what the vehicle does about it."""

from __future__ import annotations

import math

from mavlink_dialect import mavlink as M

from autopilot.health_checks import CHECKS
from sitl.faults import Fault

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
INJECT = M.MAV_CMD_INJECT_FAILURE


def arm_refused(sim, why: str) -> None:
    mark = sim.mark()
    ack = sim.command(ARM, 1)
    sim.fly(0.05)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED and not sim.armed
    texts = sim.texts(mark)
    assert any(t.startswith("Arming denied: ") and why in t for t in texts), texts


def test_the_registry_is_small_checks_each_with_a_name():
    names = [c.name for c in CHECKS]
    assert len(names) == len(set(names)) >= 10 and all(names)


def test_an_accelerometer_contradicting_the_motion_capture_refuses_arming_until_it_agrees(ground_sim):
    sim = ground_sim
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    assert sim.command(INJECT, M.FAILURE_UNIT_SENSOR_ACCEL, M.FAILURE_TYPE_WRONG, 0).result == M.MAV_RESULT_ACCEPTED
    mark = sim.mark()
    sim.fly(1.5)
    assert any(t.startswith("Preflight Fail: High Accelerometer Bias: ") for t in sim.texts(mark))
    arm_refused(sim, "High Accelerometer Bias")
    sim.command(INJECT, M.FAILURE_UNIT_SENSOR_ACCEL, M.FAILURE_TYPE_OK, 0)
    # the estimate the wrong accelerometer drove away from the motion capture converges again (a reset
    # onto it, then 1 s inside the gate) before arming is allowed
    sim.fly(0.2)
    arm_refused(sim, "estimate not converged: ")
    assert sim.fly(3.0, until=lambda: not sim.vehicle.commander.checks(sim.now_us).arming_failures)
    assert sim.command(ARM, 1).result == M.MAV_RESULT_ACCEPTED


def test_an_injected_motor_failure_refuses_arming(ground_sim):
    sim = ground_sim
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    sim.command(INJECT, M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 3)
    arm_refused(sim, "motor 3 failure (injected)")


def test_a_limp_servo_on_the_ground_refuses_arming(make_sim):
    sim = make_sim("ground", faults=[Fault("servo_failure", 0.3, joint=2)])
    sim.fly(1.5)  # the elbow falls away from where its servo holds it
    arm_refused(sim, "arm joint 2 servo not following")


def test_a_servo_failing_in_flight_ends_the_end_effector_task_and_holds(make_sim):
    # Given a vehicle flying its end-effector to a target
    sim = make_sim("ground", faults=[Fault("servo_failure", 9.0, joint=2)])
    sim.fly(0.5)
    sim.takeoff()
    p = sim.pos
    ack = sim.command(M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT, 0, 0, 0, math.nan, p[0] + 0.3, p[1], p[2] + 0.2)
    assert ack.result == M.MAV_RESULT_ACCEPTED and sim.now_us < 9_000_000
    mark = sim.mark()
    start = sim.truth_pos
    # When the elbow servo goes limp at 9 s (a plant fault: the autopilot only sees the joint fall)
    sim.fly(10.0 - sim.now_us * 1e-6 + 3.0)
    # Then the failure is named, the task ends and the body holds where it was, level
    texts = sim.texts(mark)
    assert any(t.startswith("Arm servo failure: arm joint 2 servo not following") for t in texts), texts
    assert "End-effector task ended: holding position" in texts
    assert sim.core.bus.ee_target is None and sim.nav == "LOITER" and sim.armed
    assert math.dist(sim.truth_pos, start) < 0.5
    assert max(abs(sim.state.roll_rad), abs(sim.state.pitch_rad)) < math.radians(5)


def test_preflight_failures_are_reported_when_they_change_not_every_second(make_sim):
    sim = make_sim("ground", sensors=None)
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)
    sim.fly(0.5)
    mark = sim.mark()
    sim.command(INJECT, M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_OFF, 0)
    sim.fly(8.0)
    fails = [t for t in sim.texts(mark) if t.startswith("Preflight Fail:")]
    assert 1 <= len(fails) <= 3, fails  # mocap timing out, then the position no longer valid
    assert fails[0].startswith("Preflight Fail: motion capture (ODOMETRY): no data for")
