"""MAV_CMD_INJECT_FAILURE through the ground link, applied between plant and flight core as PX4
SITL does, judged from what reaches the plant and what the vehicle then does (in-process vehicle,
real plant, fake sensor clock)."""

from __future__ import annotations

import math

from mavlink_dialect import mavlink as M

from autopilot.kinematics import quat_to_euler_zyx

INJECT = M.MAV_CMD_INJECT_FAILURE


def enable(sim) -> None:
    sim.param_set("SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32)


def test_refused_while_sys_failure_en_is_0_with_a_reason(ground_sim):
    sim = ground_sim
    mark = sim.mark()
    ack = sim.command(INJECT, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF, 0)
    sim.fly(0.03)
    assert ack.result == M.MAV_RESULT_DENIED
    assert any("SYS_FAILURE_EN" in t for t in sim.texts(mark))
    assert sim.vehicle.failures.active() == {}
    # And once enabled it is accepted, said so, and the same command again is answered again
    enable(sim)
    mark = sim.mark()
    for _ in range(2):
        assert sim.command(INJECT, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF, 0).result == M.MAV_RESULT_ACCEPTED
    sim.fly(0.03)
    assert "Failure injected: gps off" in sim.texts(mark)
    assert sim.command(INJECT, M.FAILURE_UNIT_SENSOR_AIRSPEED, M.FAILURE_TYPE_OFF, 0).result == M.MAV_RESULT_UNSUPPORTED


def test_a_motor_off_in_flight_stops_that_rotor_and_the_vehicle_falls_over(flying_sim):
    sim = flying_sim
    enable(sim)
    assert sim.command(INJECT, M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 1).result == M.MAV_RESULT_ACCEPTED
    sent = []
    sim.fly(1.0, hook=lambda s: sent.append(s.vehicle.failures.sent[1]))
    # Then rotor 1 gets nothing while the others work harder, and the quadrotor loses its attitude
    assert all(r[0] == 0.0 for r in sent) and max(r[1] for r in sent) > 0.5
    yaw, pitch, roll = quat_to_euler_zyx(sim.truth.q_wxyz)
    assert max(abs(pitch), abs(roll)) > math.radians(30)
    assert sim.last("SYS_STATUS").onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS == 0


def test_a_limp_or_stuck_joint_servo(flying_sim):
    sim = flying_sim
    enable(sim)
    q0 = sim.truth.q_rad[1]
    # When the elbow servo goes limp, the link falls under its weight ...
    assert sim.command(INJECT, M.FAILURE_UNIT_SYSTEM_SERVO, M.FAILURE_TYPE_OFF, 2).result == M.MAV_RESULT_ACCEPTED
    sim.fly(1.0)
    assert sim.vehicle.failures.sent[2][1] == 0.0
    assert abs(sim.truth.q_rad[1] - q0) > 0.3
    # ... and when it recovers, the joint loop brings it back
    sim.command(INJECT, M.FAILURE_UNIT_SYSTEM_SERVO, M.FAILURE_TYPE_OK, 2)
    sim.fly(2.0)
    assert abs(sim.truth.q_rad[1] - q0) < 0.05
    # When the shoulder servo sticks, its torque stays what it was
    sim.command(INJECT, M.FAILURE_UNIT_SYSTEM_SERVO, M.FAILURE_TYPE_STUCK, 1)
    taus = []
    sim.fly(0.5, hook=lambda s: taus.append(s.vehicle.failures.sent[2][0]))
    assert len(set(taus)) == 1
