"""Setpoint shaping: any PX4 setpoint becomes a reference the position and attitude loops can fly.

PX4 flies a trajectory_setpoint through a cascade (position P, velocity PID) whose saturations
turn a position step into a motion at MPC_XY_VEL_MAX. The paper's position loop is one PID in
series form with nothing inside it that limits a velocity: a 10 m step commands the tilt limit
and saturates the rotors. So every body-mode setpoint (offboard, reposition, mission, RTL,
manual, orbit, follow target) goes through this layer, and the PID tracks its output with
velocity and acceleration feed-forward.

TranslationShaper (position, velocity, acceleration of the reference):
- Per axis the setpoint gives a position (flown to, and through it at the setpoint's velocity if
  one is given), else a velocity (position free), else an acceleration (flown as commanded up to
  the velocity limit), as PX4's PositionControl reads NaN; an axis with none of them stops
  (velocity 0) and holds where it stopped.
- A setpoint is flown to with a time-optimal, jerk-limited motion within the mode's MotionLimits
  (ruckig, the online trajectory generator). The plan is made in the frame of the setpoint: a
  setpoint with a velocity is a target moving with it, which the plan intercepts instead of
  chasing its last sample.
- Once the reference is on the setpoint it locks: each new sample that continues the reference
  (within LOCK_POS_M and LOCK_VEL_M_S of where the reference would be) is taken as
  it is, as PX4 hands a trajectory_setpoint to its position controller. A stream that is already
  smooth and feasible (a companion computer sending position, velocity and acceleration at 50 Hz)
  is therefore followed without lag, as PX4's offboard mode does; a sample that does not continue
  it (a step, a jump, a limit) unlocks the reference, which then flies to it. The reference locks
  (again) when a sample is within those tolerances of it, not only when the plan has "arrived"
  (within ARRIVED_*): a plan chasing a moving stream never arrives while the stream's acceleration
  changes faster than the jerk limit or differs from the acceleration it gives (none: NaN is "no
  feed-forward", read as 0), and chasing it puts the plan's lag inside whatever closed loop makes
  the stream (a companion's CLIK: a limit cycle of centimetres). The jerk limit shapes steps, not a
  stream already on the reference (PX4 does not limit the jerk of offboard setpoints). Locked, a
  sample's acceleration is taken as it is within LOCK_ACC_M_S2 of the reference's, a larger jump
  (and the difference left when a stream locks) is ramped in at the jerk limit; a setpoint without
  a velocity or with a zero one (a point to fly to) locks only once the plan's acceleration is within one period's
  jerk of it, so a step ends as its plan ends it.
- A streamed sample is valid at its time stamp; until the next one it is extrapolated with its own
  velocity and acceleration (for at most EXTRAPOLATE_MAX_S).
- Horizontal speed and acceleration limits are on the norm, as PX4's. ruckig limits each axis, so
  the horizontal limits are split between x and y along the direction of the motion (each axis
  keeps at least AXIS_SHARE_MIN of them).

YawShaper: the same for the heading (the short way round, within a yaw rate and acceleration).

AttitudeShaper (attitude and body-rate setpoints): roll and pitch are limited to the tilt limit
(on the tilt angle, the direction kept) and flown to within a rate and an angular acceleration;
body rates are flown as rates of the roll and pitch reference, braking to a stop at the tilt limit;
collective thrust is clamped to [thrust_min, thrust_max] (rotors at 0 or 1 leave no torque).

Everything here is pure: no clock, no parameters; the shells pass the time and the limits.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from ruckig import (ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError,
                    Synchronization, Trajectory)

from autopilot.control.attitude import wrap_pi
from autopilot.topics import AttitudeTarget, MotionLimits, TrajectorySetpoint

# A sample this close to where the reference would be is taken as it is (PX4 passes every sample to
# its position controller): the position loop flies a 0.1 m, 0.3 m/s, 0.5 m/s^2 difference without
# saturating, and a band narrower than the motion of a stream made in a closed loop with the vehicle
# (a companion's CLIK swings its body reference by centimetres while it settles) never locks it.
LOCK_POS_M = 0.1
LOCK_VEL_M_S = 0.3
LOCK_ACC_M_S2 = 0.5
ARRIVED_POS_M = 0.001  # the plan has reached the setpoint (then the reference snaps onto it and locks)
ARRIVED_VEL_M_S = 0.01
ARRIVED_ACC_M_S2 = 0.05
LOCK_YAW_RAD = 0.01
LOCK_YAW_RATE_RAD_S = 0.05
EXTRAPOLATE_MAX_S = 0.5
AXIS_SHARE_MIN = 0.3
TARGET_SHARE = 0.98  # a target velocity or acceleration is kept this far inside its limit
JERK_TIME_S = 0.1  # yaw and attitude: the acceleration ramps up within this time
RATE_LOOKAHEAD_S = 0.5

POS, VEL, ACC = 0, 1, 2


def _finite(x: float) -> bool:
    return x == x and x not in (math.inf, -math.inf)


class Motion(NamedTuple):
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    acc_ned_m_s2: tuple[float, float, float]
    jerk_ned_m_s3: tuple[float, float, float] = (0.0, 0.0, 0.0)  # over the last period


class YawMotion(NamedTuple):
    yaw_rad: float
    yaw_rate_rad_s: float


class AttitudeLimits(NamedTuple):
    tilt_rad: float
    rate_rad_s: float  # roll and pitch reference rate
    acc_rad_s2: float  # roll and pitch reference angular acceleration
    thrust_min: float
    thrust_max: float
    yaw_rate_rad_s: float
    yaw_acc_rad_s2: float


class AttitudeMotion(NamedTuple):
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float


def _update(otg: Ruckig, inp: InputParameter, out: OutputParameter):
    """One ruckig step; its refusals (a RuckigError for an input it cannot plan) as Result.Error."""
    try:
        return otg.update(inp, out)
    except (RuntimeError, RuckigError):
        return Result.Error


def _clamp_norm2(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > limit > 0.0:
        s = limit / n
        return x * s, y * s
    return x, y


def limit_tilt(roll_rad: float, pitch_rad: float, tilt_max_rad: float) -> tuple[float, float]:
    """Scale (roll, pitch) down together until the tilt angle acos(cos roll cos pitch) is at most
    `tilt_max_rad` (the direction of the tilt is kept)."""
    c = math.cos(tilt_max_rad)
    if math.cos(roll_rad) * math.cos(pitch_rad) >= c:
        return roll_rad, pitch_rad
    lo, hi = 0.0, 1.0
    for _ in range(30):
        s = 0.5 * (lo + hi)
        if math.cos(s * roll_rad) * math.cos(s * pitch_rad) >= c:
            lo = s
        else:
            hi = s
    return roll_rad * lo, pitch_rad * lo


class TranslationShaper:
    """The body reference; `update` once per period `dt_s` (see the module docstring)."""

    def __init__(self, dt_s: float):
        self.dt_s = dt_s
        self._otg = Ruckig(3, dt_s)
        self._inp = InputParameter(3)
        self._out = OutputParameter(3)
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.acc = [0.0, 0.0, 0.0]
        self.jerk = [0.0, 0.0, 0.0]
        self.locked = False
        self._ramping = False  # locked, the acceleration still ramping towards the stream's
        self.errors = 0  # ruckig refusals (should stay 0; the reference then brakes)

    def reset(self, pos_ned_m, vel_ned_m_s=(0.0, 0.0, 0.0), acc_ned_m_s2=(0.0, 0.0, 0.0)) -> None:
        self.pos, self.vel, self.acc = list(pos_ned_m), list(vel_ned_m_s), list(acc_ned_m_s2)
        self.jerk = [0.0, 0.0, 0.0]
        self.locked = False
        self._ramping = False

    def motion(self) -> Motion:
        return Motion(tuple(self.pos), tuple(self.vel), tuple(self.acc), tuple(self.jerk))

    # -- the target sample -----------------------------------------------------------------
    def _target(self, now_us: int, sp: TrajectorySetpoint, lim: MotionLimits):
        tau = min(max((now_us - sp.time_us) * 1e-6, 0.0), EXTRAPOLATE_MAX_S)
        kinds, tp, tv, ta = [], [0.0] * 3, [0.0] * 3, [0.0] * 3
        for i in range(3):
            p, v, a = sp.pos_ned_m[i], sp.vel_ned_m_s[i], sp.acc_ned_m_s2[i]
            ai = a if _finite(a) else 0.0
            if _finite(p):
                kinds.append(POS)
                if _finite(v):
                    tp[i], tv[i], ta[i] = p + v * tau + 0.5 * ai * tau * tau, v + ai * tau, ai
                else:
                    tp[i], ta[i] = p, ai
            elif _finite(v):
                kinds.append(VEL)
                tv[i], ta[i] = v + ai * tau, ai
            elif _finite(a):
                kinds.append(ACC)
                ta[i] = a
            else:
                kinds.append(VEL)  # nothing for this axis: stop and hold
        # Targets inside the limits (horizontal: the norm).
        tv[0], tv[1] = _clamp_norm2(tv[0], tv[1], TARGET_SHARE * lim.vel_xy_m_s)
        tv[2] = min(max(tv[2], -TARGET_SHARE * lim.vel_up_m_s), TARGET_SHARE * lim.vel_down_m_s)
        ta[0], ta[1] = _clamp_norm2(ta[0], ta[1], TARGET_SHARE * lim.acc_xy_m_s2)
        ta[2] = min(max(ta[2], -TARGET_SHARE * lim.acc_up_m_s2), TARGET_SHARE * lim.acc_down_m_s2)
        return kinds, tp, tv, ta

    # -- locked: follow the samples ----------------------------------------------------------
    def _follow(self, kinds, tp, tv, ta, acc_exact_m_s2: float, acc_step_m_s2: float | None) -> bool:
        """Take the sample as the reference if it continues it (within LOCK_POS_M and LOCK_VEL_M_S).
        Its acceleration is taken as it is within `acc_exact_m_s2` of the reference's, else ramped
        towards it by `acc_step_m_s2` (None: the sample does not continue the reference)."""
        if ACC in kinds:
            return False
        dt = self.dt_s
        new_p, new_a = [0.0] * 3, [0.0] * 3
        for i in range(3):
            p, v, a = self.pos[i], self.vel[i], self.acc[i]
            if abs(tv[i] - (v + a * dt)) > LOCK_VEL_M_S:
                return False
            da = ta[i] - a
            if abs(da) <= acc_exact_m_s2:
                new_a[i] = ta[i]
            elif acc_step_m_s2 is None:
                return False
            else:
                new_a[i] = a + (acc_step_m_s2 if da > 0.0 else -acc_step_m_s2)
            if kinds[i] == POS:
                if abs(tp[i] - (p + v * dt + 0.5 * a * dt * dt)) > LOCK_POS_M:
                    return False
                new_p[i] = tp[i]
            else:
                new_p[i] = p + 0.5 * (v + tv[i]) * dt
        self.pos, self.vel, self.acc = new_p, list(tv), new_a
        return True

    # -- unlocked: fly to the setpoint -------------------------------------------------------
    def _axis_limits(self, kinds, tp, tv, ta, lim: MotionLimits):
        """Per-axis (v_min, v_max, a_min, a_max, jerk), absolute, NED. The horizontal limits are
        shared along the direction the reference has to go: towards the position, to the velocity,
        along the acceleration, per axis by its kind."""
        d = [0.0, 0.0]
        for i in range(2):
            dv, da = tv[i] - self.vel[i], ta[i] - self.acc[i]
            if kinds[i] == POS:  # the relative motion still to make, not only the gap left
                d[i] = tp[i] - self.pos[i] + 0.5 * dv + 0.1 * da
            elif kinds[i] == VEL:
                d[i] = dv + 0.2 * da
            else:
                d[i] = ta[i]
        dx, dy = d
        n = math.hypot(dx, dy)
        shares = (abs(dx) / n, abs(dy) / n) if n > 1e-9 else (math.sqrt(0.5), math.sqrt(0.5))
        out = []
        for i in range(2):
            f = max(shares[i], AXIS_SHARE_MIN)
            vl = max(lim.vel_xy_m_s * f, abs(tv[i]) / 0.95)
            al = max(lim.acc_xy_m_s2 * f, abs(ta[i]) / 0.95)
            out.append((-vl, vl, -al, al, lim.jerk_m_s3 * f))
        out.append((-lim.vel_up_m_s, lim.vel_down_m_s, -lim.acc_up_m_s2, lim.acc_down_m_s2, lim.jerk_m_s3))
        return out

    def _plan(self, kinds, tp, tv, ta, lim: MotionLimits) -> bool:
        """One ruckig step; True when the reference has reached the setpoint."""
        inp, out, dt = self._inp, self._out, self.dt_s
        cur_p, cur_v, cur_a = [0.0] * 3, [0.0] * 3, [0.0] * 3
        tgt_v, tgt_a = [0.0] * 3, [0.0] * 3
        vmin, vmax, amin, amax, jerk = [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3
        ifaces, syncs = [], []
        for i, (lo_v, hi_v, lo_a, hi_a, j) in enumerate(self._axis_limits(kinds, tp, tv, ta, lim)):
            jerk[i] = max(j, 1e-3)
            if kinds[i] == ACC:  # absolute frame: accelerate at ta until the velocity limit
                cur_p[i], cur_v[i], cur_a[i] = self.pos[i], self.vel[i], self.acc[i]
                vmin[i], vmax[i] = lo_v, hi_v
                if abs(ta[i]) < 1e-3:
                    tgt_v[i] = min(max(self.vel[i], lo_v), hi_v)
                    amin[i], amax[i] = lo_a, hi_a
                elif ta[i] > 0.0:
                    tgt_v[i], amin[i], amax[i] = hi_v, lo_a, max(ta[i], 1e-3)
                else:
                    tgt_v[i], amin[i], amax[i] = lo_v, min(ta[i], -1e-3), hi_a
                ifaces.append(ControlInterface.Velocity)
                syncs.append(Synchronization.No)
                continue
            # The frame of the setpoint, where the target rests at 0. The reference is one period
            # old (it was computed at the last update), the target sample is for now.
            prev_p = tp[i] - tv[i] * dt + 0.5 * ta[i] * dt * dt
            cur_p[i] = self.pos[i] - prev_p if kinds[i] == POS else 0.0
            cur_v[i], cur_a[i] = self.vel[i] - (tv[i] - ta[i] * dt), self.acc[i] - ta[i]
            vmin[i], vmax[i] = lo_v - tv[i], hi_v - tv[i]
            amin[i], amax[i] = lo_a - ta[i], hi_a - ta[i]
            ifaces.append(ControlInterface.Position if kinds[i] == POS else ControlInterface.Velocity)
            syncs.append(Synchronization.Time if kinds[i] == POS else Synchronization.No)
        inp.current_position, inp.current_velocity, inp.current_acceleration = cur_p, cur_v, cur_a
        inp.target_position, inp.target_velocity, inp.target_acceleration = [0.0] * 3, tgt_v, tgt_a
        inp.min_velocity, inp.max_velocity = vmin, vmax
        inp.min_acceleration, inp.max_acceleration = amin, amax
        inp.max_jerk = jerk
        inp.per_dof_control_interface = ifaces
        inp.per_dof_synchronization = syncs
        result = _update(self._otg, inp, out)
        if result not in (Result.Working, Result.Finished) and Synchronization.Time in syncs:
            # A time-synchronised plan can fail numerically at a limit (a velocity exactly on it): the
            # axes are then flown each in its own minimum time.
            inp.per_dof_synchronization = [Synchronization.No] * 3
            result = _update(self._otg, inp, out)
        if result not in (Result.Working, Result.Finished):
            self.errors += 1
            self._brake(lim)
            return False
        np_, nv, na = out.new_position, out.new_velocity, out.new_acceleration
        arrived = ACC not in kinds and all(
            abs(nv[i]) <= ARRIVED_VEL_M_S and abs(na[i]) <= ARRIVED_ACC_M_S2
            and (kinds[i] != POS or abs(np_[i]) <= ARRIVED_POS_M) for i in range(3))
        for i in range(3):
            if kinds[i] == ACC:
                self.pos[i], self.vel[i], self.acc[i] = np_[i], nv[i], na[i]
            else:
                base = tp[i] if kinds[i] == POS else self.pos[i] + tv[i] * dt - 0.5 * ta[i] * dt * dt
                self.pos[i] = np_[i] + base
                self.vel[i] = nv[i] + tv[i]
                self.acc[i] = na[i] + ta[i]
        return arrived

    def _brake(self, lim: MotionLimits) -> None:
        """Fallback: slow down within the acceleration limit, keep going straight."""
        dt = self.dt_s
        for i in range(3):
            a_lim = lim.acc_xy_m_s2 if i < 2 else min(lim.acc_up_m_s2, lim.acc_down_m_s2)
            dv = max(-a_lim * dt, min(a_lim * dt, -self.vel[i]))
            self.pos[i] += (self.vel[i] + 0.5 * dv) * dt
            self.vel[i] += dv
            self.acc[i] = dv / dt

    def stopping_point(self, lim: MotionLimits) -> tuple[float, float, float]:
        """Where the reference comes to rest if it brakes now within `lim` (jerk included): the
        hold point of a loiter or a released stick, so a hold never flies back."""
        kinds = [VEL, VEL, VEL]
        zero = [0.0, 0.0, 0.0]
        axis = self._axis_limits(kinds, zero, zero, zero, lim)
        inp = InputParameter(3)
        inp.control_interface = ControlInterface.Velocity
        inp.synchronization = Synchronization.No
        inp.current_position, inp.current_velocity, inp.current_acceleration = self.pos, self.vel, self.acc
        inp.target_velocity, inp.target_acceleration = zero, zero
        inp.min_velocity, inp.max_velocity = [a[0] for a in axis], [a[1] for a in axis]
        inp.min_acceleration, inp.max_acceleration = [a[2] for a in axis], [a[3] for a in axis]
        inp.max_jerk = [max(a[4], 1e-3) for a in axis]
        traj = Trajectory(3)
        try:
            if Ruckig(3).calculate(inp, traj) in (Result.Working, Result.Finished):
                p, _, _ = traj.at_time(traj.duration)
                return (p[0], p[1], p[2])
        except (RuntimeError, RuckigError):
            pass
        return tuple(self.pos)

    def update(self, now_us: int, sp: TrajectorySetpoint, lim: MotionLimits) -> Motion:
        kinds, tp, tv, ta = self._target(now_us, sp, lim)
        a0 = list(self.acc)
        # A stream (a setpoint with a velocity) locks within LOCK_POS_M and LOCK_VEL_M_S, its
        # acceleration ramped in at the jerk limit; a point to fly to only once the plan's acceleration
        # is within one period's jerk of its own (a step ends as its plan ends it).
        jerk_step = lim.jerk_m_s3 * self.dt_s
        stream = any(_finite(v) and v != 0.0 for v in sp.vel_ned_m_s)
        if self.locked:
            exact = jerk_step if self._ramping else LOCK_ACC_M_S2
            followed = self._follow(kinds, tp, tv, ta, exact, jerk_step)
        else:
            followed = self._follow(kinds, tp, tv, ta, jerk_step, jerk_step if stream else None)
        if followed:
            self._ramping = any(a != b for a, b in zip(self.acc, ta))
            self.locked = True
        else:
            self.locked = self._plan(kinds, tp, tv, ta, lim)
        self.jerk = [(a - b) / self.dt_s for a, b in zip(self.acc, a0)]
        return self.motion()


class YawShaper:
    """The heading reference: to a yaw (plus its rate, if given), or at a yaw rate; both NaN hold."""

    def __init__(self, dt_s: float):
        self.dt_s = dt_s
        self._otg = Ruckig(1, dt_s)
        self._inp = InputParameter(1)
        self._out = OutputParameter(1)
        self.yaw = 0.0
        self.rate = 0.0
        self.acc = 0.0
        self.locked = False

    def reset(self, yaw_rad: float, rate_rad_s: float = 0.0) -> None:
        self.yaw, self.rate, self.acc, self.locked = wrap_pi(yaw_rad), rate_rad_s, 0.0, False

    def update(self, now_us: int, yaw_rad: float, yaw_rate_rad_s: float, sp_time_us: int,
               rate_max_rad_s: float, acc_max_rad_s2: float) -> YawMotion:
        dt = self.dt_s
        tau = min(max((now_us - sp_time_us) * 1e-6, 0.0), EXTRAPOLATE_MAX_S)
        r_lim = TARGET_SHARE * rate_max_rad_s
        tr = min(max(yaw_rate_rad_s, -r_lim), r_lim) if _finite(yaw_rate_rad_s) else 0.0
        if _finite(yaw_rad):
            kind, ty = POS, wrap_pi(yaw_rad + tr * tau)
        else:
            kind, ty = VEL, 0.0
        if self.locked:
            if abs(tr - self.rate) <= LOCK_YAW_RATE_RAD_S and (
                    kind == VEL or abs(wrap_pi(ty - (self.yaw + self.rate * dt))) <= LOCK_YAW_RAD):
                self.yaw = ty if kind == POS else wrap_pi(self.yaw + 0.5 * (self.rate + tr) * dt)
                self.rate, self.acc = tr, 0.0
                return YawMotion(self.yaw, self.rate)
            self.locked = False
        inp, out = self._inp, self._out
        inp.current_position = [wrap_pi(self.yaw - (ty - tr * dt)) if kind == POS else 0.0]
        inp.current_velocity = [self.rate - tr]
        inp.current_acceleration = [self.acc]
        inp.target_position, inp.target_velocity, inp.target_acceleration = [0.0], [0.0], [0.0]
        inp.min_velocity, inp.max_velocity = [-rate_max_rad_s - tr], [rate_max_rad_s - tr]
        inp.max_acceleration = [acc_max_rad_s2]
        inp.min_acceleration = [-acc_max_rad_s2]
        inp.max_jerk = [acc_max_rad_s2 / JERK_TIME_S]
        inp.control_interface = ControlInterface.Position if kind == POS else ControlInterface.Velocity
        result = _update(self._otg, inp, out)
        if result not in (Result.Working, Result.Finished):
            self.rate, self.acc = 0.0, 0.0  # fallback: hold the heading
            return YawMotion(self.yaw, 0.0)
        base = ty if kind == POS else self.yaw + tr * dt
        self.yaw = wrap_pi(out.new_position[0] + base)
        self.rate = out.new_velocity[0] + tr
        self.acc = out.new_acceleration[0]
        self.locked = (abs(out.new_velocity[0]) <= 0.5 * LOCK_YAW_RATE_RAD_S
                       and (kind == VEL or abs(out.new_position[0]) <= 0.5 * LOCK_YAW_RAD))
        return YawMotion(self.yaw, self.rate)


class AttitudeShaper:
    """Roll and pitch (and, through a YawShaper, yaw) references for attitude and body-rate
    setpoints; see the module docstring."""

    def __init__(self, dt_s: float):
        self.dt_s = dt_s
        self._otg = Ruckig(2, dt_s)
        self._inp = InputParameter(2)
        self._out = OutputParameter(2)
        self.angle = [0.0, 0.0]  # roll, pitch
        self.rate = [0.0, 0.0]
        self.acc = [0.0, 0.0]
        self.yaw = YawShaper(dt_s)

    def reset(self, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        self.angle, self.rate, self.acc = [roll_rad, pitch_rad], [0.0, 0.0], [0.0, 0.0]
        self.yaw.reset(yaw_rad)

    def update(self, now_us: int, sp: AttitudeTarget, lim: AttitudeLimits) -> AttitudeMotion:
        angles = (sp.roll_rad, sp.pitch_rad)
        rates = (sp.roll_rate_rad_s, sp.pitch_rate_rad_s)
        vel_lim = [lim.rate_rad_s, lim.rate_rad_s]
        if _finite(angles[0]) and _finite(angles[1]):
            targets = list(limit_tilt(angles[0], angles[1], lim.tilt_rad))
        else:
            # Body rates: fly towards where the rates lead (RATE_LOOKAHEAD_S ahead), no faster than
            # asked, that point held within the tilt limit: the rates are flown, and brake to a stop
            # at the limit instead of running into it.
            r = [min(max(x, -lim.rate_rad_s), lim.rate_rad_s) if _finite(x) else 0.0 for x in rates]
            vel_lim = [max(abs(x), 1e-3) for x in r]
            targets = list(limit_tilt(self.angle[0] + r[0] * RATE_LOOKAHEAD_S,
                                      self.angle[1] + r[1] * RATE_LOOKAHEAD_S, lim.tilt_rad))
        ifaces = [ControlInterface.Position] * 2
        tgt_rate = [0.0, 0.0]
        inp, out = self._inp, self._out
        inp.current_position = list(self.angle)
        inp.current_velocity = list(self.rate)
        inp.current_acceleration = list(self.acc)
        inp.target_position = targets
        inp.target_velocity = tgt_rate
        inp.target_acceleration = [0.0, 0.0]
        inp.max_velocity = vel_lim
        inp.min_velocity = [-v for v in vel_lim]
        inp.max_acceleration = [lim.acc_rad_s2] * 2
        inp.min_acceleration = [-lim.acc_rad_s2] * 2
        inp.max_jerk = [lim.acc_rad_s2 / JERK_TIME_S] * 2
        inp.per_dof_control_interface = ifaces
        inp.per_dof_synchronization = [Synchronization.No, Synchronization.No]
        result = _update(self._otg, inp, out)
        if result in (Result.Working, Result.Finished):
            angle = list(limit_tilt(out.new_position[0], out.new_position[1], lim.tilt_rad))
            rate, acc = list(out.new_velocity), list(out.new_acceleration)
            for i in range(2):  # held at the tilt limit: nothing more outwards
                if abs(angle[i] - out.new_position[i]) > 1e-9 and rate[i] * angle[i] > 0.0:
                    rate[i] = acc[i] = 0.0
            self.angle, self.rate, self.acc = angle, rate, acc
        else:
            self.rate, self.acc = [0.0, 0.0], [0.0, 0.0]
        y = self.yaw.update(now_us, sp.yaw_rad, sp.yaw_rate_rad_s, sp.time_us, lim.yaw_rate_rad_s,
                            lim.yaw_acc_rad_s2)
        thrust = sp.thrust if _finite(sp.thrust) else lim.thrust_min
        thrust = min(max(thrust, lim.thrust_min), lim.thrust_max)
        return AttitudeMotion(self.angle[0], self.angle[1], y.yaw_rad, thrust, self.rate[0], self.rate[1],
                              y.yaw_rate_rad_s)
