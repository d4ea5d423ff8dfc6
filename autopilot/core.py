"""The flight core: module shells wiring the pure laws through the bus, run by the scheduler.

Transport-free: the sim link (MAVLink HIL) and the in-process runner both feed it the same calls:

    core.on_imu(...)/on_mag/on_baro/on_gps/on_mocap/on_joints/on_truth   sensor samples
    out = core.step(time_us)                                             once per primary IMU sample

Every input is also noted in `core.sensors` (`estimation.health.SensorMonitors`: last value and
time, timeout and stale checks), whatever the state source: that is what SYS_STATUS reports.

`step` runs the loops that are due, in this order: estimator -> CLIK -> position -> attitude
(+ mixer) -> joints, and returns the actuator outputs to hold until the next sample.
"""

from __future__ import annotations

import math
from dataclasses import replace

from autopilot.control.attitude import YawPid, rate_setpoint, roll_pitch_pd, wrap_pi
from autopilot.control.clik import Clik, ee_state
from autopilot.control.joint import joint_pd
from autopilot.control.mixer import Mixer
from autopilot.control.position import PositionGains, PositionPid
from autopilot.control.shaping import AttitudeShaper, TranslationShaper, YawShaper
from autopilot.control.trajectory import distance, min_jerk, min_jerk_duration_s
from autopilot.estimation.estimator import G_M_S2, Estimator, TruthSource
from autopilot.estimation.health import EstimatorHealth, SensorMonitors
from autopilot.incidents import Incidents
from autopilot.kinematics import (
    ArmGeometry,
    arm_gravity_moment_b,
    ee_pose,
    quat_to_rot,
    euler_rates_from_body_rates,
    gravity_frd,
    joint_gravity_torque,
)
from autopilot.limits import attitude_limits, motion_limits
from autopilot.params import ParamStore
from autopilot.scheduler import Loop, Scheduler, period_us
from autopilot.topics import (
    ActuatorOutputs,
    AttitudeEstimate,
    AttitudeSetpoint,
    AttitudeTarget,
    Bus,
    EeTarget,
    JointState,
    PositionTarget,
    Reference,
    TrajectorySetpoint,
)

_new_tuple = tuple.__new__  # a NamedTuple from a ready tuple, without its keyword-handling __new__ (per sample)
STATE_SOURCES = ("estimated", "truth")
JERK_LP_S = 0.1  # time constant of the body reference's jerk trend (tilt-rate feed-forward)
YAW_ROOM_SHARE = 0.95  # of the yaw torque the rotors have left, what a saturating yaw demand is cut to


class ReferenceShell:
    """Turns the active target into references for the position, yaw and joint loops.

    End-effector mode (an EE target and an arm): target -> optionally shaped desired path ->
    CLIK (eq. 14), with the end-effector's own limit CLIK_SPEED_MAX (slower than the body's:
    the paper's task and its numbers are this path's). Body mode (a trajectory setpoint, or no
    joint readings: a plant without an arm): the setpoint goes through the shaping layer
    (autopilot.control.shaping) within its mode's MotionLimits, and the shaped position,
    velocity, acceleration, yaw and yaw rate are the references; the joints hold where they are.
    Entering body mode the shaping starts from the current reference (or the state), so
    switching modes never steps the reference.
    """

    def __init__(self, bus: Bus, params: ParamStore, geom: ArmGeometry):
        self.bus = bus
        self.geom = geom
        self.clik = Clik(geom, params["CLIK_K_POS"], params["CLIK_K_ATT"], params["CLIK_PINV_TOL"],
                         params["AM_Q_MIN_RAD"], params["AM_Q_MAX_RAD"])
        self.speed_max = params["CLIK_SPEED_MAX"]
        self.started = False
        self._target: EeTarget | None = None
        self._path_from: list[float] = []
        self._path_to: list[float] = []
        self._path_t0_us = 0
        self._path_T_s = 0.0
        self._desired: list[float] = []
        self._hold_q: tuple[float, float] | None = None
        dt_s = period_us(params["SCH_CLIK_HZ"]) * 1e-6
        self.translation = TranslationShaper(dt_s)
        self.heading = YawShaper(dt_s)
        self._body_active = False
        self._from_state = False
        self._dt_s = dt_s
        self._jerk = [0.0, 0.0, 0.0]
        self.default_limits = motion_limits(params, "auto")
        self.q_speed = params["AM_Q_RATE"]
        self._q_target: tuple[float, float] | None = None  # where the joint path goes
        self._q_from: list[float] = []
        self._q_t0_us = 0
        self._q_T_s = 0.0

    @property
    def body_active(self) -> bool:
        return self._body_active

    @property
    def locked(self) -> bool:
        """The body reference is on its setpoint (position, velocity and heading)."""
        return self._body_active and self.translation.locked and self.heading.locked

    def _start_path(self, now_us: int, target: EeTarget) -> None:
        to = [*target.pos_ned_m, target.yaw_rad, target.pitch_rad]
        start = self._desired or to
        # Yaw goes the short way round.
        to[3] = start[3] + wrap_pi(to[3] - start[3])
        self._path_from, self._path_to = list(start), to
        self._path_t0_us = now_us
        self._path_T_s = min_jerk_duration_s(distance(start[:3], to[:3]), self.speed_max)
        self._target = target

    def _run_body_mode(self, now_us: int, st) -> None:
        bus = self.bus
        self.started = False  # re-initialise CLIK from the state when EE mode resumes
        self._target = None
        self._desired = []
        sp = bus.trajectory_setpoint
        if sp is None:
            sp = bus.trajectory_setpoint = TrajectorySetpoint(now_us, st.pos_ned_m, yaw_rad=st.yaw_rad)
        if self._hold_q is None:
            ref, js = bus.reference, bus.joints
            self._hold_q = ref.q_rad if ref is not None else (js.q_rad if js is not None else (0.0, 0.0))
            self._q_target = self._hold_q
        if bus.joint_target is not None and bus.joint_target != self._q_target:
            # A new joint target (stow, DO_SET_ACTUATOR): a minimum-jerk path at <= AM_Q_RATE, not a
            # step, so the servos never saturate on it.
            self._q_target = bus.joint_target
            self._q_from = list(self._hold_q)
            self._q_t0_us = now_us
            self._q_T_s = min_jerk_duration_s(distance(self._q_from, self._q_target), self.q_speed)
        q_rate = None
        if self._q_target is not None and self._q_from:
            q, qd = min_jerk(self._q_from, self._q_target, (now_us - self._q_t0_us) * 1e-6, self._q_T_s)
            self._hold_q, q_rate = (q[0], q[1]), (qd[0], qd[1])
        if not self._body_active:
            ref = None if self._from_state else bus.reference
            self._from_state = False
            if ref is not None and all(math.isfinite(v) for v in (*ref.pos_ned_m, *ref.vel_ned_m_s, ref.yaw_rad)):
                self.translation.reset(ref.pos_ned_m, ref.vel_ned_m_s, ref.acc_ned_m_s2)
                self.heading.reset(ref.yaw_rad, ref.yaw_rate_rad_s)
            else:
                # from the vehicle's own motion (after attitude control it may be accelerating or
                # turning hard: starting the reference at rest would step the attitude setpoint)
                self.translation.reset(st.pos_ned_m, st.vel_ned_m_s, st.acc_ned_m_s2)
                self.heading.reset(st.yaw_rad, st.omega_frd_rad_s[2])
            self._jerk = [0.0, 0.0, 0.0]
            self._body_active = True
        lim = sp.limits or self.default_limits
        m = self.translation.update(now_us, sp, lim)
        # The jerk of a time-optimal plan is bang-bang while it chases a changing setpoint: its trend
        # (low-passed over JERK_LP_S) is what the tilt-rate feed-forward needs, not each switch.
        k = min(1.0, self._dt_s / JERK_LP_S)
        self._jerk = [j + k * (x - j) for j, x in zip(self._jerk, m.jerk_ned_m_s3)]
        y = self.heading.update(now_us, sp.yaw_rad, sp.yaw_rate_rad_s, sp.time_us, lim.yaw_rate_rad_s,
                                lim.yaw_acc_rad_s2)
        nan3 = (math.nan, math.nan, math.nan)
        bus.reference = Reference(now_us, m.pos_ned_m, m.vel_ned_m_s, y.yaw_rad, self._hold_q, nan3, (),
                                  m.acc_ned_m_s2, y.yaw_rate_rad_s, tuple(self._jerk), q_rate)

    def configure(self, params: ParamStore) -> None:
        """New gains and limits, keeping the reference and the CLIK state."""
        c = self.clik
        c.K[:3], c.K[3:] = params["CLIK_K_POS"], params["CLIK_K_ATT"]
        c.rtol = params["CLIK_PINV_TOL"]
        c.q_min, c.q_max = params["AM_Q_MIN_RAD"], params["AM_Q_MAX_RAD"]
        self.speed_max = params["CLIK_SPEED_MAX"]
        self.default_limits = motion_limits(params, "auto")
        self.q_speed = params["AM_Q_RATE"]

    def run(self, now_us: int, dt_s: float) -> None:
        bus = self.bus
        st, js = bus.state, bus.joints
        if st is None:
            return
        if bus.attitude_target is not None:
            # Attitude control: no position reference; the body reference restarts from the state
            # when the position loop takes over again.
            self._body_active = False
            self._from_state = True
            bus.reference = None
            return
        if js is None or bus.trajectory_setpoint is not None:
            self._run_body_mode(now_us, st)
            return
        self._hold_q = None
        self._body_active = False
        self._q_target, self._q_from = None, []
        if not self.started:
            self.clik.reset((*st.pos_ned_m, st.yaw_rad, *js.q_rad))
            p, ypr = ee_state(self.clik.gamma_r, st.pitch_rad, st.roll_rad, self.geom)
            self._desired = [*p.tolist(), ypr[0], ypr[1]]
            self.started = True
            if bus.ee_target is None:
                bus.ee_target = EeTarget(tuple(p.tolist()), ypr[0], ypr[1])
        if bus.ee_target != self._target:  # by value: a re-sent target continues its path
            self._start_path(now_us, bus.ee_target)
        x, v = min_jerk(self._path_from, self._path_to, (now_us - self._path_t0_us) * 1e-6, self._path_T_s)
        self._desired = x
        _, pitch_rate, roll_rate = euler_rates_from_body_rates(st.pitch_rad, st.roll_rad, st.omega_frd_rad_s)
        out = self.clik.update(x[:3], (x[3], x[4], 0.0), (v[0], v[1], v[2], v[3], v[4], 0.0),
                               (st.pitch_rad, st.roll_rad), (pitch_rate, roll_rate), dt_s)
        g, gd = out.gamma_r, out.gamma_dot_r
        bus.reference = Reference(now_us, (g[0], g[1], g[2]), (gd[0], gd[1], gd[2]), g[3], (g[4], g[5]),
                                  out.ee_ref_pos_ned_m, out.error)

    @property
    def desired(self) -> list[float]:
        """Current point of the desired EE path: NED position, yaw, pitch."""
        return self._desired

    def shift(self, dpos, dyaw: float) -> None:
        """Move the paths, the shaped body reference, the CLIK state and the targets they compare
        with by an estimator reset."""
        def moved(v: list) -> list:  # [n, e, d] or [n, e, d, yaw, pitch]
            if not v:
                return v
            out = [v[0] + dpos[0], v[1] + dpos[1], v[2] + dpos[2], *v[3:]]
            if len(out) > 3:
                out[3] += dyaw
            return out

        self._path_from, self._path_to = moved(self._path_from), moved(self._path_to)
        self._desired = moved(self._desired)
        tr = self.translation
        tr.pos = [tr.pos[0] + dpos[0], tr.pos[1] + dpos[1], tr.pos[2] + dpos[2]]
        self.heading.yaw = wrap_pi(self.heading.yaw + dyaw)
        t = self._target
        if t is not None:
            p = t.pos_ned_m
            self._target = t._replace(pos_ned_m=(p[0] + dpos[0], p[1] + dpos[1], p[2] + dpos[2]),
                                      yaw_rad=wrap_pi(t.yaw_rad + dyaw))
        g = self.clik.gamma_r
        g[0] += dpos[0]
        g[1] += dpos[1]
        g[2] += dpos[2]
        g[3] += dyaw


class PositionShell:
    """The position loop (eqs. 17, 18) on the references. The velocity feed-forward is POS_VEL_FF
    on body-position paths (the shaped reference) and CLIK_VEL_FF on the CLIK rate in end-effector
    mode. For an attitude or body-rate target (offboard attitude, stabilized) it stands aside and
    the attitude shaper's output is the attitude setpoint instead."""

    def __init__(self, bus: Bus, params: ParamStore):
        self.bus = bus
        self.pid = PositionPid(self.gains(params))
        self.attitude = AttitudeShaper(period_us(params["SCH_POS_HZ"]) * 1e-6)
        self._attitude_active = False
        self.configure(params)

    def configure(self, params: ParamStore) -> None:
        self.gains_body = self.gains(params)
        self.gains_ee = replace(self.gains_body, vel_ff=params["CLIK_VEL_FF"])
        self.pid.g = self.gains_body
        self.attitude_limits = attitude_limits(params)
        self.thrust_full_n = 4.0 * params["CA_ROT_TMAX_N"]

    @staticmethod
    def gains(params: ParamStore) -> PositionGains:
        return PositionGains(
            kp_x=params["POS_X_P"], kp_y=params["POS_Y_P"], ki_xy=params["POS_XY_I"],
            kd_xy=params["POS_XY_D"], kdd_xy=params["POS_XY_DD"], kp_z=params["POS_Z_P"],
            ki_z=params["POS_Z_I"], kd_z=params["POS_Z_D"], kdd_z=params["POS_Z_DD"],
            vel_ff=params["POS_VEL_FF"], acc_ff=params["POS_ACC_FF"], i_window_m=params["POS_I_WIN_M"],
            i_vref_m_s=params["POS_I_VREF"], i_limit=params["POS_I_LIM"],
            tilt_max_rad=math.radians(params["MPC_TILTMAX_AIR"]), mass_kg=params["VEH_MASS_KG"],
            gravity_m_s2=G_M_S2, thrust_max_n=params["MPC_THR_MAX"] * 4.0 * params["CA_ROT_TMAX_N"],
            thrust_min_n=params["MPC_THR_MIN"] * 4.0 * params["CA_ROT_TMAX_N"])

    def run(self, now_us: int, dt_s: float) -> None:
        bus = self.bus
        st, ref = bus.state, bus.reference
        target = bus.attitude_target
        if target is not None:
            if st is None:
                return
            if not self._attitude_active:
                sp = bus.attitude_sp
                if sp is not None:
                    self.attitude.reset(sp.roll_rad, sp.pitch_rad, sp.yaw_rad)
                else:
                    self.attitude.reset(st.roll_rad, st.pitch_rad, st.yaw_rad)
                self._attitude_active = True
            m = self.attitude.update(now_us, target, self.attitude_limits)
            bus.attitude_sp = AttitudeSetpoint(now_us, m.roll_rad, m.pitch_rad, m.yaw_rad,
                                               m.thrust * self.thrust_full_n, m.roll_rate_rad_s,
                                               m.pitch_rate_rad_s, m.yaw_rate_rad_s)
            return
        self._attitude_active = False
        if st is None or ref is None:
            return
        # end-effector mode as ReferenceShell decides it: an arm and no body trajectory setpoint
        self.pid.g = self.gains_ee if bus.trajectory_setpoint is None and bus.joints is not None else self.gains_body
        if bus.level:  # PX4's Descend: no horizontal position control, level, only the height loop
            p, v = st.pos_ned_m, st.vel_ned_m_s
            d = self.pid.update(p, (0.0, 0.0, v[2]), st.acc_ned_m_s2, st.yaw_rad, st.roll_rad, st.pitch_rad,
                                (p[0], p[1], ref.pos_ned_m[2]), (0.0, 0.0, ref.vel_ned_m_s[2]), dt_s,
                                (0.0, 0.0, ref.acc_ned_m_s2[2]), (0.0, 0.0, ref.jerk_ned_m_s3[2]))
            bus.attitude_sp = AttitudeSetpoint(now_us, 0.0, 0.0, ref.yaw_rad, d.thrust_n, 0.0, 0.0,
                                               ref.yaw_rate_rad_s)
            return
        d = self.pid.update(st.pos_ned_m, st.vel_ned_m_s, st.acc_ned_m_s2, st.yaw_rad, st.roll_rad,
                            st.pitch_rad, ref.pos_ned_m, ref.vel_ned_m_s, dt_s, ref.acc_ned_m_s2, ref.jerk_ned_m_s3)
        bus.attitude_sp = AttitudeSetpoint(now_us, d.roll_rad, d.pitch_rad, ref.yaw_rad, d.thrust_n,
                                           d.roll_rate_rad_s, d.pitch_rate_rad_s, ref.yaw_rate_rad_s)


class AttitudeShell:
    """Eqs. (15), (16), the optional arm-moment feed-forward, and the mixer."""

    def __init__(self, bus: Bus, params: ParamStore, geom: ArmGeometry):
        self.bus = bus
        self.geom = geom
        self.yaw = YawPid(params["ATT_Y_P"], params["ATT_Y_I"], params["ATT_Y_D"], params["ATT_Y_I_LIM"])
        self.configure(params)

    def configure(self, params: ParamStore) -> None:
        self.kp, self.kd = params["ATT_RP_P"], params["ATT_RP_D"]
        y = self.yaw
        y.kp, y.ki, y.kd, y.i_lim = params["ATT_Y_P"], params["ATT_Y_I"], params["ATT_Y_D"], params["ATT_Y_I_LIM"]
        self.arm_ff = bool(params["ATT_ARM_FF"])
        self.mixer = Mixer(params["CA_ROT_ARM_M"], params["CA_ROT_KM"], params["CA_ROT_TMAX_N"])

    def run(self, now_us: int, dt_s: float) -> None:
        bus = self.bus
        st, sp = bus.state, bus.attitude_sp
        if st is None or sp is None:
            return
        w = st.omega_frd_rad_s
        # The body rates are damped relative to the setpoint's rate feed-forward (none in the
        # paper's task; the shaped references' Euler rates otherwise), turned into the body rates
        # it means: a yawing, tilted vehicle has roll and pitch body rates without any roll or
        # pitch motion, which the paper's law (body rates read as Euler rates) would damp.
        dr, dp, dy = sp.roll_rate_rad_s, sp.pitch_rate_rad_s, sp.yaw_rate_rad_s
        if dr or dp or dy:
            sr, cr = math.sin(sp.roll_rad), math.cos(sp.roll_rad)
            spch, cp = math.sin(sp.pitch_rad), math.cos(sp.pitch_rad)
            dr, dp, dy = dr - dy * spch, dp * cr + dy * sr * cp, -dp * sr + dy * cr * cp
        tx, ty = roll_pitch_pd(sp.roll_rad - st.roll_rad, sp.pitch_rad - st.pitch_rad, w[0] - dr, w[1] - dp,
                               self.kp, self.kd)
        tz = self.yaw.update(sp.yaw_rad, st.yaw_rad, w[2] - dy, dt_s)
        if self.arm_ff and bus.joints is not None:
            mx, my, mz = arm_gravity_moment_b(gravity_frd(st.q_wxyz, G_M_S2), bus.joints.q_rad, self.geom)
            tx, ty, tz = tx - mx, ty - my, tz - mz
        alloc = self.mixer.allocate(sp.thrust_n, tx, ty, tz)
        if alloc.yaw_scale < 1.0 and alloc.roll_pitch_scale == 1.0 and not alloc.thrust_saturated:
            # Yaw has the least authority and the lowest priority: ask no more of it than the rotors
            # have left after thrust, roll and pitch (a yaw demand beyond that would only pin rotors
            # at their limits; the yaw then lags, its integrator clamped as before).
            tz *= YAW_ROOM_SHARE * alloc.yaw_scale
            alloc = self.mixer.allocate(sp.thrust_n, tx, ty, tz)
        bus.torque_frd_nm = (tx, ty, tz)
        bus.rotor_cmd = alloc.rotor_cmd
        bus.saturated = alloc.saturated

    def rates_setpoint(self) -> tuple[float, float, float] | None:
        """(p, q, r) rad/s the attitude laws drive towards now (`rate_setpoint`), yaw with its
        integrator's share: what PX4 logs as vehicle_rates_setpoint. None before a setpoint."""
        st, sp = self.bus.state, self.bus.attitude_sp
        if st is None or sp is None:
            return None
        y = self.yaw
        e_yaw = wrap_pi(sp.yaw_rad - st.yaw_rad) + y.ki * y.integral
        return (rate_setpoint(sp.roll_rad - st.roll_rad, self.kd), rate_setpoint(sp.pitch_rad - st.pitch_rad, self.kd),
                rate_setpoint(e_yaw, y.kd))


class JointShell:
    """Eq. (19) for both joints, with the optional gravity feed-forward.

    The arm's servos are powered whenever the autopilot is (a real servo holds its position when
    the rotors are disarmed; it does not go limp): while `hold_q` is set (disarmed) the loop holds
    those angles instead of following the reference. The flight core sets it at boot to the first
    joint reading (the arm stays where it was switched on) and at disarming to the last reference
    (it stays where it was flown to), and clears it at arming, when the reference takes over
    through a rate-limited path (`ReferenceShell`)."""

    def __init__(self, bus: Bus, params: ParamStore, geom: ArmGeometry, hold_q: tuple[float, float] | None = None):
        self.bus = bus
        self.geom = geom
        self.hold_q = hold_q
        self.last_ref_q: tuple[float, float] | None = None
        self.configure(params)

    def configure(self, params: ParamStore) -> None:
        self.kp, self.kp1, self.kd = params["JNT_KP"], params["JNT_KP1"], params["JNT_KD"]
        self.gff = bool(params["JNT_GFF"])
        self.tau_max = params["AM_TAU_MAX_NM"]

    def run(self, now_us: int, dt_s: float) -> None:
        bus = self.bus
        js, ref, st = bus.joints, bus.reference, bus.state
        if js is None:
            return
        if self.hold_q is not None:
            qr = self.hold_q
        elif ref is not None:
            qr = self.last_ref_q = ref.q_rad
            rate = ref.q_rate_rad_s
            if rate is not None:  # along a joint path: where it is now, not where it was at the update
                dt = (now_us - ref.time_us) * 1e-6
                qr = (qr[0] + rate[0] * dt, qr[1] + rate[1] * dt)
        elif self.last_ref_q is not None:  # an attitude setpoint (no body reference): the arm holds where it was
            qr = self.last_ref_q
        else:
            return
        ff1 = ff2 = 0.0
        if self.gff and st is not None:
            g1, g2 = joint_gravity_torque(gravity_frd(st.q_wxyz, G_M_S2), js.q_rad, self.geom)
            ff1, ff2 = -g1, -g2
        q, qd = js.q_rad, js.qdot_rad_s
        bus.joint_tau_nm = (
            joint_pd(qr[0], q[0], qd[0], self.kp, self.kp1, self.kd, ff1, self.tau_max),
            joint_pd(qr[1], q[1], qd[1], self.kp, self.kp1, self.kd, ff2, self.tau_max),
        )


class FlightCore:
    def __init__(self, params: ParamStore | None = None, state_source: str = "estimated"):
        if state_source not in STATE_SOURCES:
            raise ValueError(f"unknown state source {state_source!r} (choose from {', '.join(STATE_SOURCES)})")
        self.params = params or ParamStore()
        self._state_source = state_source
        self._truth_state = state_source == "truth"  # (looked up on every sample)
        self.armed = False
        self.idle = False  # armed on the ground: rotors at MOT_IDLE, no flight control
        self.idle_cmd = self.params["MOT_IDLE"]
        self.sensors = SensorMonitors()
        self._imu_monitor = self.sensors.imu
        self._joints_monitor = self.sensors.joints
        self.incidents = Incidents()  # bad input dropped and handler failures contained, for the links to report
        self.link_lost: str | None = None  # why no sensor data arrives (set by the process shell), None while it does
        self.time_us = 0  # the last step's sensor time
        self._health_key: tuple | None = None
        self._health: EstimatorHealth | None = None
        self.resets: list[tuple[tuple[float, float, float], float]] = []  # estimator jumps, for the commander
        self._build()

    @property
    def state_source(self) -> str:
        """"estimated" (the estimator's) or "truth" (the simulator's ground truth), fixed at start."""
        return self._state_source

    def reinitialize(self) -> None:
        """Back to the state after boot (disarmed, a new estimator, no targets, fresh sensor
        monitors, the loops rescheduled), keeping the parameters and the incident counts: what a
        plant restart or a sensor-time discontinuity needs before the new samples are used."""
        self.armed = False
        self.idle = False
        self.sensors = SensorMonitors()
        self._imu_monitor = self.sensors.imu
        self._joints_monitor = self.sensors.joints
        self.time_us = 0
        self._build()

    def _build(self, keep_estimator: bool = False) -> None:
        p = self.params
        old = getattr(self, "bus", None)
        self.bus = Bus()
        self.geom = ArmGeometry.from_params(p)
        if keep_estimator and old is not None:
            self.bus.state, self.bus.joints = old.state, old.joints
        else:
            self.estimator = TruthSource() if self.state_source == "truth" else Estimator(p)
        self.reference = ReferenceShell(self.bus, p, self.geom)
        self.position = PositionShell(self.bus, p)
        self.attitude = AttitudeShell(self.bus, p, self.geom)
        self.joint = JointShell(self.bus, p, self.geom, getattr(getattr(self, "joint", None), "hold_q", None)
                                if keep_estimator else None)
        self.scheduler = Scheduler([
            Loop("estimator", period_us(p["SCH_EST_HZ"]), self._run_estimator),
            Loop("clik", period_us(p["SCH_CLIK_HZ"]), self.reference.run),
            Loop("position", period_us(p["SCH_POS_HZ"]), self.position.run),
            Loop("attitude", period_us(p["SCH_ATT_HZ"]), self.attitude.run),
            Loop("joint", period_us(p["SCH_JNT_HZ"]), self.joint.run),
        ])

    def reset(self) -> None:
        """Rebuild the controllers (integrators, CLIK, paths) from the current parameters; the
        estimator and its state are kept."""
        b = self.bus
        kept = (b.ee_target, b.trajectory_setpoint, b.joint_target, b.attitude_target, b.level)
        self._build(keep_estimator=True)
        b = self.bus
        b.ee_target, b.trajectory_setpoint, b.joint_target, b.attitude_target, b.level = kept

    def apply_params(self) -> None:
        """Take new gains and limits in flight without resetting any state (PX4's parameter
        update). Loop rates and estimator settings take effect at the next restart."""
        self.reference.configure(self.params)
        self.position.configure(self.params)
        self.attitude.configure(self.params)
        self.joint.configure(self.params)
        self.idle_cmd = self.params["MOT_IDLE"]

    # -- inputs ------------------------------------------------------------------------------
    def on_imu(self, time_us: int, accel_frd_m_s2, gyro_frd_rad_s) -> None:
        self._imu_monitor.update(time_us, (accel_frd_m_s2, gyro_frd_rad_s))
        if not self._truth_state:
            self.estimator.on_imu(accel_frd_m_s2, gyro_frd_rad_s)

    def on_mag(self, time_us: int, mag_frd_gauss) -> None:
        self.sensors.mag.update(time_us, mag_frd_gauss)
        if not self._truth_state:
            self.estimator.on_mag(mag_frd_gauss)

    def on_baro(self, time_us: int, pressure_hpa: float, temperature_degc: float = math.nan) -> None:
        self.sensors.baro.update(time_us, (pressure_hpa, temperature_degc))
        if not self._truth_state:
            self.estimator.on_baro(pressure_hpa)

    def on_gps(self, time_us: int, lat_deg: float, lon_deg: float, alt_msl_m: float, vel_ned_m_s) -> None:
        self.sensors.gps.update(time_us, (lat_deg, lon_deg, alt_msl_m, vel_ned_m_s))
        if not self._truth_state:
            self.estimator.on_gps(lat_deg, lon_deg, alt_msl_m, vel_ned_m_s)

    def on_mocap(self, time_us: int, pos_ned_m, q_wxyz) -> None:
        self.sensors.mocap.update(time_us, (pos_ned_m, q_wxyz))
        if not self._truth_state:
            self.estimator.on_mocap(pos_ned_m, q_wxyz)

    def on_joints(self, time_us: int, q_rad, qdot_rad_s) -> None:
        self._joints_monitor.update(time_us, (q_rad, qdot_rad_s))
        q = (q_rad[0], q_rad[1])
        self.bus.joints = _new_tuple(JointState, (time_us, q, (qdot_rad_s[0], qdot_rad_s[1])))  # every sample
        if not self.armed and self.joint.hold_q is None:  # switched on: the servos hold where the arm is
            self.joint.hold_q = q

    def on_truth(self, time_us: int, pos_ned_m, vel_ned_m_s, acc_ned_m_s2, q_wxyz, omega_frd_rad_s) -> None:
        if self._truth_state:
            self.estimator.on_truth(pos_ned_m, vel_ned_m_s, acc_ned_m_s2, q_wxyz, omega_frd_rad_s)

    # -- what the estimator knows ------------------------------------------------------------
    def attitude_estimate(self) -> AttitudeEstimate | None:
        """The attitude estimate: from the full state when there is one, else the estimator's
        attitude-only solution (IMU + magnetometer before any position aid)."""
        st = self.bus.state
        if st is not None:
            return AttitudeEstimate(st.time_us, st.q_wxyz, st.yaw_rad, st.pitch_rad, st.roll_rad, st.omega_frd_rad_s)
        return self.estimator.attitude()

    def estimator_health(self, now_us: int | None = None) -> EstimatorHealth:
        """The estimator's health now; several readers in one cycle (the health checks, the
        commander, the links) share one evaluation until the estimate or the time changes."""
        t = self.time_us if now_us is None else now_us
        key = (t, id(self.estimator), id(self.bus.state))
        if key != self._health_key:
            self._health_key, self._health = key, self.estimator.health(t)
        return self._health

    # -- commands ----------------------------------------------------------------------------
    def set_ee_target(self, target: EeTarget) -> None:
        """Fly the end-effector to a target (CLIK). Raises ValueError for a non-finite target."""
        for v in (*target.pos_ned_m, target.yaw_rad, target.pitch_rad):
            if not math.isfinite(v):
                raise ValueError("end-effector target must be finite")
        self.bus.ee_target = target
        self.bus.trajectory_setpoint = None

    def set_trajectory_setpoint(self, sp: TrajectorySetpoint) -> None:
        """Fly the quadrotor body as the setpoint says (shaped); the arm holds its joints.
        Raises ValueError for an infinite value (NaN means "not controlled")."""
        for v in (*sp.pos_ned_m, *sp.vel_ned_m_s, *sp.acc_ned_m_s2, sp.yaw_rad, sp.yaw_rate_rad_s):
            if v in (math.inf, -math.inf):
                raise ValueError("trajectory setpoint must not be infinite")
        self.bus.trajectory_setpoint = sp
        self.bus.ee_target = None

    def set_position_target(self, target: PositionTarget) -> None:
        """Fly the quadrotor body to a position with the auto-mode limits (speed capped at
        target.speed_m_s if > 0); the arm holds its joints."""
        for v in (*target.pos_ned_m, target.yaw_rad):
            if not math.isfinite(v):
                raise ValueError("position target must be finite")
        lim = motion_limits(self.params, "auto", target.speed_m_s)
        t = self.bus.state.time_us if self.bus.state is not None else 0
        self.set_trajectory_setpoint(TrajectorySetpoint(t, tuple(target.pos_ned_m), (0.0, 0.0, 0.0),
                                                        yaw_rad=target.yaw_rad, limits=lim))

    def set_attitude_target(self, target: AttitudeTarget | None) -> None:
        """An attitude or body-rate setpoint instead of the position loop; None hands control
        back (the position integrators restart)."""
        if target is None and self.bus.attitude_target is not None:
            self.position.pid.reset()
        self.bus.attitude_target = target

    def set_level(self, level: bool) -> None:
        """Descend without a horizontal position (PX4's Descend): level attitude, the position target
        gives only the height (and the yaw)."""
        if level != self.bus.level:  # the horizontal integrators start again; the height's keeps the trim
            pid = self.position.pid
            pid.i_fwd = pid.i_left = 0.0
        self.bus.level = level

    def set_joint_target(self, q_rad: tuple[float, float] | None) -> None:
        """Joint angles for the arm while the body is position-controlled (None: hold)."""
        if q_rad is not None and not all(math.isfinite(v) for v in q_rad):
            raise ValueError("joint target must be finite")
        self.bus.joint_target = q_rad

    def arm(self) -> None:
        if not self.armed:
            self.reset()
            self.joint.hold_q = None  # the reference (from where the arm is held) takes the servos over
            self.armed = True

    def disarm(self) -> None:
        if self.armed:
            j = self.joint
            j.hold_q = j.last_ref_q or (self.bus.joints.q_rad if self.bus.joints is not None else None)
        self.armed = False
        self.idle = False

    def set_idle(self, idle: bool) -> None:
        """Spool the rotors down to idle (landed) or hand them back to flight control; leaving
        idle restarts the controllers so no integrator carries ground contact into the air."""
        if self.idle and not idle:
            self.reset()
        self.idle = idle

    @property
    def state_valid(self) -> bool:
        return self.bus.state is not None

    def joint_reference(self) -> tuple[float, float] | None:
        """Where the servos are told to hold the joints now (the disarmed hold or the last reference)."""
        j = self.joint
        if j.hold_q is not None:
            return j.hold_q
        return j.last_ref_q if self.armed else None

    def ee_position_ned(self) -> tuple[float, float, float] | None:
        """The end-effector position from the state estimate and the joint readings (NED m)."""
        st, js = self.bus.state, self.bus.joints
        if st is None or js is None:
            return None
        p, _ = ee_pose(st.pos_ned_m, quat_to_rot(st.q_wxyz), js.q_rad, self.geom)
        return (float(p[0]), float(p[1]), float(p[2]))

    # -- the cycle ---------------------------------------------------------------------------
    def _run_estimator(self, now_us: int, dt_s: float) -> None:
        est = self.estimator
        st = est.update(now_us, dt_s)
        if st is not None:
            self.bus.state = st
        jump = est.take_resets()
        if jump is not None:
            self._shift_setpoints(*jump)

    def _shift_setpoints(self, dpos, dyaw: float) -> None:
        """The estimate was reset onto a measurement (it jumped by dpos, dyaw): move every target
        and path with it, so the vehicle stays where it physically is (PX4's flight tasks shift
        their setpoints by the estimator's reset deltas). `resets` keeps them for the commander."""
        b = self.bus

        def move(p):
            return (p[0] + dpos[0], p[1] + dpos[1], p[2] + dpos[2])

        if b.trajectory_setpoint is not None:  # (NaN axes stay NaN: velocity setpoints are not moved)
            t = b.trajectory_setpoint
            b.trajectory_setpoint = t._replace(pos_ned_m=move(t.pos_ned_m), yaw_rad=wrap_pi(t.yaw_rad + dyaw))
        if b.ee_target is not None:
            t = b.ee_target
            b.ee_target = t._replace(pos_ned_m=move(t.pos_ned_m), yaw_rad=wrap_pi(t.yaw_rad + dyaw))
        self.reference.shift(dpos, dyaw)
        self.resets.append((tuple(dpos), dyaw))

    def step(self, time_us: int) -> ActuatorOutputs:
        self.time_us = time_us
        self.scheduler.tick(time_us)
        bus = self.bus
        if not self.armed:  # rotors off; the servos hold (JointShell.hold_q)
            return ActuatorOutputs(time_us, (0.0, 0.0, 0.0, 0.0), bus.joint_tau_nm, False, False)
        if self.idle:
            u = self.idle_cmd
            return ActuatorOutputs(time_us, (u, u, u, u), bus.joint_tau_nm, True, False)
        return ActuatorOutputs(time_us, bus.rotor_cmd, bus.joint_tau_nm, True, bus.saturated)
