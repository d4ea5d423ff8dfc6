"""OFFBOARD: fly the setpoints a companion computer or a ground station streams, with PX4's rules.

- Entering OFFBOARD (and arming in it) needs a setpoint younger than COM_OF_LOSS_T; a stream
  older than that is the offboard-loss failsafe (COM_OBL_RC_ACT), which the commander runs.
- Setpoints are what autopilot.mavlink.offboard parses: a TrajectorySetpoint (position /
  velocity / acceleration per axis, yaw or yaw rate), an AttitudeTarget (attitude or body rates
  with thrust) or an end-effector target (the dialect). Each is flown through the shaping layer
  with the offboard limits (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN, MPC_ACC_HOR_MAX, MPC_JERK_MAX),
  so a feasible stream is followed without lag and an infeasible one (a step) is flown to.
- PX4's PositionControl input rule: every axis needs a position, velocity or acceleration, and x
  and y come in pairs; a setpoint that breaks it is flown as PX4's failsafe setpoint (stop and
  hold) with a STATUSTEXT.
- On the ground, armed in OFFBOARD, the vehicle lifts off only when a setpoint asks to go up (a
  position above it, an upward velocity or acceleration: PX4's want_takeoff).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.limits import motion_limits
from autopilot.modes.base import ACCEPTED, FlightMode, R, Result
from autopilot.topics import TrajectorySetpoint


@dataclass
class OffboardSetpoint:
    time_us: int
    kind: str  # "trajectory", "attitude", "ee"
    data: object  # TrajectorySetpoint | AttitudeTarget | EeTarget


def trajectory_valid(sp: TrajectorySetpoint) -> bool:
    """PX4's PositionControl::_inputValid: each axis has something, x and y in pairs."""
    f = [[math.isfinite(v) for v in g] for g in (sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2)]
    if not all(f[0][i] or f[1][i] or f[2][i] for i in range(3)):
        return False
    return all(g[0] == g[1] for g in f)


def wants_takeoff(sp: OffboardSetpoint, pos_d_m: float) -> bool:
    if sp.kind == "attitude":
        return math.isfinite(sp.data.thrust) and sp.data.thrust > 0.0
    if sp.kind == "ee":
        return True
    t = sp.data
    return ((math.isfinite(t.pos_ned_m[2]) and t.pos_ned_m[2] < pos_d_m - 0.05)
            or (math.isfinite(t.vel_ned_m_s[2]) and t.vel_ned_m_s[2] < 0.0)
            or (math.isfinite(t.acc_ned_m_s2[2]) and t.acc_ned_m_s2[2] < 0.0))


class OffboardMode(FlightMode):
    name = "OFFBOARD"

    def __init__(self, c):
        super().__init__(c)
        self.setpoint: OffboardSetpoint | None = None
        self._applied: OffboardSetpoint | None = None
        self._invalid_said = False

    def fresh(self, now_us: int) -> bool:
        sp = self.setpoint
        return sp is not None and now_us - sp.time_us <= self.c.params["COM_OF_LOSS_T"] * 1e6

    def receive(self, now_us: int, sp: OffboardSetpoint) -> None:
        self.setpoint = sp
        if self.c.mode is self:
            self.apply(now_us)

    def enter(self, now_us: int) -> Result:
        c = self.c
        if not self.fresh(now_us):
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Switching to OFFBOARD denied: no offboard signal")
        if not c.core.state_valid:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Switching to OFFBOARD denied: no position estimate")
        self._applied = None
        return ACCEPTED

    def update(self, now_us: int, dt_s: float) -> None:
        if self.setpoint is not self._applied:
            self.apply(now_us)

    def apply(self, now_us: int) -> None:
        c, sp = self.c, self.setpoint
        if sp is None or not c.armed:
            return
        if c.landed:
            if not wants_takeoff(sp, c.pos()[2]):
                return
            c.lift_off()
        self._applied = sp
        core = c.core
        if sp.kind == "attitude":
            core.set_attitude_target(sp.data)
            return
        core.set_attitude_target(None)
        if sp.kind == "ee":
            if c.ee_target_problem(sp.data) is None:
                core.set_ee_target(sp.data)
            return
        t: TrajectorySetpoint = sp.data
        if not trajectory_valid(t):
            if not self._invalid_said:
                self._invalid_said = True
                c.say(R.MAV_SEVERITY_WARNING, "Offboard: invalid setpoint (an axis without setpoint), stopping")
            ref = c.ref_pos()
            t = TrajectorySetpoint(now_us, ref, (0.0, 0.0, 0.0), yaw_rad=c.ref_yaw())
        else:
            self._invalid_said = False
        core.set_trajectory_setpoint(t._replace(limits=motion_limits(c.params, "offboard")))
