"""Commander: arming, the PX4 flight modes and the switches between them, landing, failsafes.

Sans-IO and on the sensor clock: every call takes `now_us` (the HIL_SENSOR time, as PX4's hrt in
lockstep), so failsafe timeouts are in simulated seconds; with a speed factor F the process
multiplies COM_DL_LOSS_T and COM_OF_LOSS_T by F at start, as PX4's rcS does, so they keep their
wall-clock length. The commander drives the flight core (arming, idle) and returns events
(STATUSTEXT lines) for the ground links; it opens no socket.

Modes are PX4's (custom_mode = main << 16 | sub << 24), one module each in autopilot.modes; the
commander owns one object per mode and `switch`es between them. ACRO is refused: flown as PX4
flies it (body rates, no attitude limit) it would leave MPC_TILTMAX_AIR, which no setpoint may.

Every cycle (at most every 20 ms): the active mode's update, the land detector (any mode, as
PX4's), the auto-disarm (COM_DISARM_LAND after a landing, COM_DISARM_PRFLT after an arming with no
takeoff, each with PX4's "Disarmed by ..." text), and the failsafes (autopilot.failsafe:
failure detector, geofence, data-link, RC and offboard loss, in PX4's priority).
"""

from __future__ import annotations

import math

from mavlink_dialect import mavlink

from autopilot.control.shaping import TranslationShaper
from autopilot.core import FlightCore
from autopilot.failsafe import Failsafes
from autopilot.geo import LocalOrigin
from autopilot.geofence import Geofence
from autopilot.health_checks import Context, HealthChecks, Report
from autopilot.land_detector import LandDetector
from autopilot.modes.base import ACCEPTED, Events, FlightMode, Result, auto_limits
from autopilot.modes.descend import DescendMode
from autopilot.modes.follow_target import FollowTargetMode, TargetFix
from autopilot.modes.land import LandMode
from autopilot.modes.loiter import LoiterMode
from autopilot.modes.manual import AltitudeMode, ManualInput, ManualStabilizedMode, PositionMode, StabilizedMode
from autopilot.modes.mission import MissionMode
from autopilot.modes.offboard import OffboardMode, OffboardSetpoint
from autopilot.modes.orbit import OrbitMode
from autopilot.modes.rtl import RtlMode
from autopilot.modes.takeoff import TakeoffMode, takeoff_altitude_d
from autopilot.params import ParamStore
from autopilot.topics import EeTarget, TrajectorySetpoint

MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "ORBIT": (3, 1), "TAKEOFF": (4, 2), "LOITER": (4, 3),
    "MISSION": (4, 4), "RTL": (4, 5), "LAND": (4, 6), "FOLLOW_TARGET": (4, 8), "ACRO": (5, 0), "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
MODE_BY_NUMBERS = {v: k for k, v in MODES.items()}
MODE_CLASSES = (ManualStabilizedMode, AltitudeMode, PositionMode, OrbitMode, TakeoffMode, LoiterMode, MissionMode,
                RtlMode, LandMode, FollowTargetMode, OffboardMode, StabilizedMode, DescendMode)
# Failsafe-only navigation states and the custom mode PX4 reports for them (get_px4_custom_mode).
REPORTED_AS = {"DESCEND": "LAND"}
# Modes that fly on the local position (PX4's mode_req_local_position); OFFBOARD only for
# trajectory and end-effector setpoints, not attitude ones.
NEEDS_POSITION = {"POSCTL", "ORBIT", "TAKEOFF", "LOITER", "MISSION", "RTL", "LAND", "FOLLOW_TARGET", "OFFBOARD"}
FORCE_MAGIC = 21196  # PX4's "skip the checks" value of COMPONENT_ARM_DISARM param2
UPDATE_PERIOD_US = 20_000  # the commander (modes, failsafes) runs at 50 Hz

R = mavlink  # short alias for enums

__all__ = ["ACCEPTED", "Commander", "Events", "FORCE_MAGIC", "MODES", "ManualInput", "OffboardSetpoint", "Result",
           "TargetFix", "custom_mode"]


def custom_mode(nav: str) -> int:
    main, sub = MODES[REPORTED_AS.get(nav, nav)]
    return (main << 16) | (sub << 24)


class Commander:
    def __init__(self, core: FlightCore, params: ParamStore, navigator=None, fence_items=lambda: []):
        self.core = core
        self.params = params
        self.navigator = navigator
        self.geofence = Geofence(params, fence_items)
        self.land_detector = LandDetector(params)
        self.landed = True
        self.home: tuple[float, float, float] | None = None  # local NED of home
        self.origin: LocalOrigin | None = None
        self.events = Events()
        self.manual: ManualInput | None = None
        self.modes: dict[str, FlightMode] = {cls.name: cls(self) for cls in MODE_CLASSES}
        self.mode: FlightMode = self.modes["LOITER"]
        self.failsafes = Failsafes(self)
        self.cruise_m_s = 0.0  # DO_CHANGE_SPEED for the active mode (0: MPC_XY_CRUISE), as PX4's navigator
        self._landed_since: int | None = None
        self._armed_at_us: int | None = None  # None once the vehicle has left the ground since arming
        self._now_us = 0
        self._last_update_us: int | None = None
        # PX4's HealthAndArmingChecks (autopilot.health_checks); the vehicle gives it the failure
        # injection and the GPS fix (`gps_fix`: () -> health_checks.GpsFix | None).
        self.health = HealthChecks(params)
        self.gps_fix = lambda: None
        self.battery_remaining = lambda now_us: None  # 0..1 (the vehicle's battery), None: no battery

    # -- state the links report -------------------------------------------------------------
    @property
    def nav(self) -> str:
        return self.mode.name

    @property
    def armed(self) -> bool:
        return self.core.armed

    @property
    def custom_mode(self) -> int:
        return custom_mode(self.nav)

    @property
    def offboard(self) -> OffboardSetpoint | None:
        return self.modes["OFFBOARD"].setpoint

    @property
    def base_mode(self) -> int:
        b = R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | R.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            b |= R.MAV_MODE_FLAG_SAFETY_ARMED
        if self.nav in ("TAKEOFF", "LOITER", "MISSION", "RTL", "LAND", "FOLLOW_TARGET", "POSCTL", "ORBIT",
                        "DESCEND"):
            b |= R.MAV_MODE_FLAG_AUTO_ENABLED | R.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.nav == "OFFBOARD":
            b |= R.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode.needs_manual_input:
            b |= R.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        return b

    @property
    def system_status(self) -> int:
        if self.core.link_lost is not None:
            return R.MAV_STATE_CRITICAL  # no sensor data: whatever the state says is stale
        if not self.core.state_valid:
            return R.MAV_STATE_UNINIT
        if self.armed:
            return R.MAV_STATE_CRITICAL if self.failsafes.active else R.MAV_STATE_ACTIVE
        return R.MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state as PX4 derives it: on the ground when landed, else the
        active mode's takeoff or landing phase, else in the air."""
        if self.landed or not self.armed:
            return R.MAV_LANDED_STATE_ON_GROUND
        return self.mode.landed_phase() or R.MAV_LANDED_STATE_IN_AIR

    def checks(self, now_us: int | None = None) -> Report:
        """The health and arming checks now (run at most once per cycle time)."""
        t = self.core.time_us if now_us is None else now_us
        ctx = Context(self.core, self.armed, self.landed, self.origin, t, self.gps_fix(), self.battery_remaining(t))
        return self.health.run(ctx, self.position_invalid)

    def prearm_problems(self) -> list[str]:
        """Why arming would be refused now, first the most basic (empty: SYS_STATUS reports
        PREARM_CHECK healthy): the failures of the health and arming checks."""
        return list(self.checks().arming_failures)

    def ee_position(self) -> tuple[float, float, float] | None:
        return self.core.ee_position_ned()

    # -- what the modes use -------------------------------------------------------------------
    def say(self, severity: int, text: str) -> None:
        self.events.say(severity, text)

    def pos(self) -> tuple[float, float, float]:
        st = self.core.bus.state
        return st.pos_ned_m if st is not None else (0.0, 0.0, 0.0)

    def yaw(self) -> float:
        st = self.core.bus.state
        return st.yaw_rad if st is not None else 0.0

    def ref_pos(self) -> tuple[float, float, float]:
        """The body reference now (where the vehicle is meant to be), else the estimate."""
        ref = self.core.bus.reference
        if ref is not None and all(math.isfinite(v) for v in ref.pos_ned_m):
            return tuple(ref.pos_ned_m)
        return self.pos()

    def ref_yaw(self) -> float:
        ref = self.core.bus.reference
        return ref.yaw_rad if ref is not None and math.isfinite(ref.yaw_rad) else self.yaw()

    def height(self) -> float:
        """Height above home (m, up)."""
        return (self.home or self.pos())[2] - self.pos()[2]

    def stopping_point(self, limits) -> tuple[float, float, float]:
        """Where the body reference comes to rest braking now within `limits` (the estimate when
        there is no body reference yet)."""
        shaper = self.core.reference.translation
        if self.core.bus.reference is None or not self.core.reference.body_active:
            st = self.core.bus.state
            if st is None:
                return (0.0, 0.0, 0.0)
            shaper = TranslationShaper(shaper.dt_s)  # from the vehicle's own motion
            shaper.reset(st.pos_ned_m, st.vel_ned_m_s, st.acc_ned_m_s2)
        return shaper.stopping_point(limits)

    def hold_limits(self, speed_xy_m_s: float = 0.0):
        """The limits a hold brakes with: the auto limits (PX4's loiter), its accelerations and jerk
        raised to those of the setpoint being flown (offboard's MPC_ACC_HOR_MAX, POSCTL's
        MPC_JERK_MAX), so a hold never brakes more weakly than the motion it stops was made (PX4
        brakes at MPC_ACC_HOR / MPC_JERK_AUTO whatever the mode was)."""
        lim = auto_limits(self, speed_xy_m_s)
        t = self.core.bus.trajectory_setpoint
        if t is None or t.limits is None or not self.core.reference.body_active:
            return lim
        f = t.limits
        return lim._replace(acc_xy_m_s2=max(lim.acc_xy_m_s2, f.acc_xy_m_s2), acc_up_m_s2=max(lim.acc_up_m_s2, f.acc_up_m_s2),
                            acc_down_m_s2=max(lim.acc_down_m_s2, f.acc_down_m_s2), jerk_m_s3=max(lim.jerk_m_s3, f.jerk_m_s3))

    def braking_point(self) -> tuple[float, float, float]:
        """Where a hold started now brings the vehicle to rest (GF_PREDICT's test point): the body
        reference braking within `hold_limits` (MPC_ACC_HOR, MPC_JERK_AUTO, MPC_ACC_UP_MAX /
        MPC_ACC_DOWN_MAX, raised to the flown setpoint's) from its velocity and the acceleration it has under way, as LOITER's hold
        point, plus one commander period of travel at that velocity (PX4's check-interval term: the
        next check may come one period late).

        PX4's predictor (GeofenceBreachAvoidance::computeBrakingDistanceMultirotor) brakes with
        the same limits but from an assumed worst-case acceleration max(MPC_ACC_HOR,
        MPC_ACC_HOR_MAX) along the motion: with the defaults that is 5.4 m at rest, so a fence
        smaller than that would be "breached" by a hovering vehicle (PX4 has since removed GF_PREDICT
        as experimental). The reference's own acceleration is known here, so it is used instead."""
        shaper = self.core.reference.translation
        if self.core.bus.reference is not None and self.core.reference.body_active:
            vel = shaper.vel
        else:
            st = self.core.bus.state
            vel = st.vel_ned_m_s if st is not None else (0.0, 0.0, 0.0)
        stop = self.stopping_point(self.hold_limits())
        dt = UPDATE_PERIOD_US * 1e-6
        return (stop[0] + vel[0] * dt, stop[1] + vel[1] * dt, stop[2] + vel[2] * dt)

    def shaper_locked(self) -> bool:
        """The body reference has reached the mode's setpoint (and follows it)."""
        return self.core.reference.locked

    def manual_fresh(self, now_us: int) -> bool:
        m = self.manual
        return m is not None and now_us - m.time_us <= self.params["COM_RC_LOSS_T"] * 1e6

    def switch(self, name: str, now_us: int) -> Result:
        mode = self.modes[name]
        r = mode.enter(now_us)
        if r.result != R.MAV_RESULT_ACCEPTED:
            return r
        if mode is not self.mode:
            self.mode.exit(now_us)
            self.mode = mode
            self.cruise_m_s = 0.0  # PX4 resets the cruising speed when a navigation mode starts
            self.events.mode_changed = True
        self.failsafes.mode_switched()
        return r

    def lift_off(self) -> None:
        """Leave the ground: rotors from idle to flight control."""
        if self.landed:
            self.core.set_idle(False)
            self.landed = False
            self._landed_since = None
            self._armed_at_us = None
            self.land_detector.reset()

    # -- inputs ------------------------------------------------------------------------------
    def set_origin(self, origin: LocalOrigin) -> None:
        if self.origin is None:
            self.origin = origin

    def gcs_heartbeat(self, now_us: int) -> None:
        self.failsafes.gcs_heartbeat(now_us)

    def offboard_setpoint(self, now_us: int, sp: OffboardSetpoint) -> None:
        self.modes["OFFBOARD"].receive(now_us, sp)

    def manual_control(self, now_us: int, inp: ManualInput) -> None:
        self.manual = inp
        self.failsafes.manual_control()

    def follow_target(self, now_us: int, fix: TargetFix) -> None:
        self.modes["FOLLOW_TARGET"].receive(fix)

    # -- commands ----------------------------------------------------------------------------
    def arm(self, now_us: int, force: bool = False) -> Result:
        if self.armed:
            return ACCEPTED
        problems = self.prearm_problems()
        if problems and not force:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, f"Arming denied: {problems[0]}")
        if self.mode.needs_manual_input and not self.manual_fresh(now_us):
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: no manual control input")
        if self.nav == "OFFBOARD" and not self.modes["OFFBOARD"].fresh(now_us):
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: no offboard signal")
        self.core.arm()
        self._armed_at_us = now_us if self.landed else None
        self.home = self.pos()
        self.failsafes.armed(self.manual_fresh(now_us))
        # Stow the arm (q = 0 by default: links forward) before any EE task. A drooped arm puts
        # the end-effector well below the centre of mass, and CLIK, which sees the measured roll
        # and pitch, then couples quadrotor tilt into its references strongly enough to go unstable
        # with the tuned gains (observed: a 0.2 m lever diverged, 0.12 m is fine).
        self.core.set_joint_target((self.params["AM_STOW_Q1"], self.params["AM_STOW_Q2"]))
        if self.landed:
            self.core.set_idle(True)
            self.core.set_trajectory_setpoint(TrajectorySetpoint(now_us, self.pos(), yaw_rad=self.yaw()))
        self.say(R.MAV_SEVERITY_INFO, "Armed by external command")
        self.events.mode_changed = True
        return ACCEPTED

    def arm_in_air(self) -> None:
        """Simulation-only scenario start: armed and flying at the current state (home is set
        at the first state estimate)."""
        self.core.arm()
        self.landed = False

    def disarm(self, now_us: int, force: bool = False) -> Result:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Disarming denied: not landed")
        self.core.disarm()
        self.say(R.MAV_SEVERITY_INFO, "Disarmed by external command" if not force else "Disarmed (forced)")
        self.events.mode_changed = True
        return ACCEPTED

    def terminate(self, now_us: int) -> Result:
        if not self.armed:
            return Result(R.MAV_RESULT_DENIED, "Termination denied: not armed")
        self.core.disarm()
        self.failsafes.active = True
        self.say(R.MAV_SEVERITY_CRITICAL, "Flight termination: motors off")
        return ACCEPTED

    def set_mode(self, now_us: int, main: int, sub: int) -> Result:
        if main == 4 and sub == 0:
            sub = 4  # PX4 maps AUTO with no sub mode to MISSION
        nav = MODE_BY_NUMBERS.get((main, sub))
        if nav is None:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED if main == 4 else R.MAV_RESULT_UNSUPPORTED,
                          f"Unsupported mode {main}/{sub}")
        if nav == "ACRO":
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED,
                          "Switching to ACRO denied: no manual control input" if not self.manual_fresh(now_us)
                          else "Switching to ACRO denied: not supported (unlimited tilt)")
        if nav == "TAKEOFF":
            return self.takeoff(now_us)
        if nav == "ORBIT":
            return self.orbit(now_us, math.nan, math.nan, math.nan, None, math.nan)
        return self.switch(nav, now_us)

    def hold(self, now_us: int, nav: str = "LOITER") -> Result:
        return self.switch(nav, now_us)

    def takeoff(self, now_us: int, alt_amsl_m: float = math.nan) -> Result:
        if not self.armed:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Takeoff denied: disarmed")
        if not self.core.state_valid:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Takeoff denied: no position estimate")
        target_d, text, severity = takeoff_altitude_d(self, alt_amsl_m)
        n, e, d = self.pos()
        reason = self.geofence_violation((n, e, target_d))
        if reason:
            return Result(R.MAV_RESULT_DENIED, f"Takeoff denied: {reason}")
        if text:
            self.say(severity, text)
        if not self.landed and target_d >= d:
            self.say(R.MAV_SEVERITY_CRITICAL, "Already higher than takeoff altitude")
            return self.switch("LOITER", now_us)
        self.lift_off()
        self.modes["TAKEOFF"].start(now_us, target_d)
        return self.switch("TAKEOFF", now_us)

    def land(self, now_us: int, at_ne: tuple[float, float] | None = None) -> Result:
        self.modes["LAND"].land_at(at_ne)
        return self.switch("LAND", now_us)

    def rtl(self, now_us: int) -> Result:
        return self.switch("RTL", now_us)

    def reposition(self, now_us: int, pos_ned_m, yaw_rad: float = math.nan, speed_m_s: float = 0.0) -> Result:
        if not self.armed or self.landed:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Reposition denied: not flying")
        reason = self.geofence_violation(pos_ned_m)
        if reason:
            return Result(R.MAV_RESULT_DENIED, f"Reposition denied: {reason}")
        self.modes["LOITER"].reposition(now_us, pos_ned_m, yaw_rad, speed_m_s)
        return self.switch("LOITER", now_us)

    def orbit(self, now_us: int, radius: float, velocity: float, yaw_behaviour: float, center_ne,
              alt_d: float) -> Result:
        if not self.armed or self.landed:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Orbit denied: not flying")
        mode = self.modes["ORBIT"]
        reason = mode.configure(radius, velocity, yaw_behaviour, center_ne, alt_d)
        if reason:
            return Result(R.MAV_RESULT_DENIED, reason)
        if self.mode is mode:
            mode.recommand(now_us)
            return ACCEPTED
        return self.switch("ORBIT", now_us)

    def ee_goto(self, now_us: int, target: EeTarget) -> Result:
        """Send the end-effector to a target (hold mode; offboard uses `offboard_setpoint`)."""
        if not self.armed or self.landed:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "End-effector target denied: not flying")
        reason = self.ee_target_problem(target)
        if reason:
            return Result(R.MAV_RESULT_DENIED, f"End-effector target denied: {reason}")
        self.core.set_attitude_target(None)
        self.core.set_ee_target(target)
        if self.mode is not self.modes["LOITER"]:
            self.mode = self.modes["LOITER"]
            self.events.mode_changed = True
        return ACCEPTED

    def set_joints(self, now_us: int, q1_norm: float, q2_norm: float) -> Result:
        """DO_SET_ACTUATOR for the arm: -1..1 over each joint's range, NaN = keep."""
        if self.core.bus.ee_target is not None:
            return Result(R.MAV_RESULT_DENIED, "Arm is under end-effector control: switch to hold first")
        lo, hi = self.params["AM_Q_MIN_RAD"], self.params["AM_Q_MAX_RAD"]
        cur = self.core.bus.joint_target or (self.core.bus.reference.q_rad if self.core.bus.reference else (0.0, 0.0))
        q = []
        for v, c in zip((q1_norm, q2_norm), cur):
            if math.isnan(v):
                q.append(c)
            elif not -1.0 <= v <= 1.0:
                return Result(R.MAV_RESULT_DENIED, "Actuator value outside -1..1")
            else:
                q.append(lo + (v + 1.0) * 0.5 * (hi - lo))
        self.core.set_joint_target((q[0], q[1]))
        return ACCEPTED

    def change_speed(self, now_us: int, speed_m_s: float) -> Result:
        """DO_CHANGE_SPEED: the horizontal speed of the active auto mode until the next mode change
        (PX4's cruising speed; MPC_XY_CRUISE stays as it is), within MPC_XY_VEL_MAX."""
        self.cruise_m_s = speed_m_s
        self.mode.speed_changed(now_us)
        return ACCEPTED

    def start_mission(self, now_us: int) -> Result:
        return self.switch("MISSION", now_us)

    def start_offboard(self, now_us: int) -> Result:
        r = self.switch("OFFBOARD", now_us)
        if r.result == R.MAV_RESULT_ACCEPTED:
            self.modes["OFFBOARD"].apply(now_us)
        return r

    def offboard_position_reference(self) -> tuple[float, float, float]:
        """Where the position setpoint is now (for setpoints that leave some axes alone)."""
        t = self.core.bus.trajectory_setpoint
        if t is not None and all(math.isfinite(v) for v in t.pos_ned_m):
            return tuple(t.pos_ned_m)
        return self.ref_pos()

    # -- validation --------------------------------------------------------------------------
    def geofence_violation(self, pos_ned_m) -> str | None:
        return self.geofence.violation(pos_ned_m, self.home, self.origin)

    def ee_target_problem(self, target: EeTarget) -> str | None:
        """Why an end-effector target cannot be flown (None if it can)."""
        p = target.pos_ned_m
        if not all(math.isfinite(v) for v in (*p, target.yaw_rad, target.pitch_rad)):
            return "not finite"
        fence = self.geofence_violation(p)
        if fence:
            return fence
        home = self.home or (0.0, 0.0, 0.0)
        if home[2] - p[2] < self.params["EE_MIN_ALT"]:
            return f"below the {self.params['EE_MIN_ALT']:g} m minimum end-effector altitude"
        lo, hi = self.params["AM_Q_MIN_RAD"], self.params["AM_Q_MAX_RAD"]
        if not (-(hi - lo) / 2 <= target.pitch_rad <= (hi - lo) / 2) or abs(target.pitch_rad) > math.radians(80):
            return "pitch outside the arm's reach"
        return None

    # -- the periodic part -------------------------------------------------------------------
    def update(self, now_us: int) -> Events:
        """Run the active mode, the land detector and the failsafes; returns (and clears) the events."""
        self._now_us = now_us
        if self._last_update_us is not None and now_us - self._last_update_us < UPDATE_PERIOD_US:
            return self._take_events()
        dt_s = 0.02 if self._last_update_us is None else min((now_us - self._last_update_us) * 1e-6, 0.1)
        self._last_update_us = now_us
        self._follow_estimator_resets()
        st = self.core.bus.state
        if st is not None:
            if self.home is None:
                self.home = st.pos_ned_m
            if self.armed:
                self.mode.update(now_us, dt_s)
            if self.armed and not self.landed:
                self._detect_landing(now_us, st)
            if self.landed and self.armed:
                self._auto_disarm(now_us)
        self.failsafes.update(now_us)
        return self._take_events()

    def _take_events(self) -> Events:
        ev, self.events = self.events, Events()
        return ev

    def _detect_landing(self, now_us: int, st) -> None:
        sp = self.core.bus.attitude_sp
        if sp is None or self.mode.landed_phase() == R.MAV_LANDED_STATE_TAKEOFF:
            return
        vel = st.vel_ned_m_s if not self.mode.level_only else (0.0, 0.0, st.vel_ned_m_s[2])
        if self.land_detector.update(now_us, vel, sp.thrust_n):
            self.touched_down(now_us, st)

    def touched_down(self, now_us: int, st) -> None:
        """On the ground: rotors at idle, the setpoint where the vehicle is, the failsafe-only mode left."""
        self.landed = True
        self._landed_since = now_us
        if self.nav == "DESCEND":
            self.mode.exit(now_us)
            self.mode = self.modes["LOITER"]
            self.events.mode_changed = True
        self.core.set_idle(True)
        self.core.set_attitude_target(None)
        if st is not None:
            self.core.set_trajectory_setpoint(TrajectorySetpoint(now_us, st.pos_ned_m, yaw_rad=st.yaw_rad))
        self.say(R.MAV_SEVERITY_INFO, "Landing detected")

    def _auto_disarm(self, now_us: int) -> None:
        """PX4's commander: armed on the ground and never off it since arming, COM_DISARM_PRFLT after
        the arming; once it has flown, COM_DISARM_LAND after the landing. A value <= 0 disables it
        (PX4 documents -1 as off; its check is `> 0`)."""
        if self._armed_at_us is not None:
            t, since, reason = self.params["COM_DISARM_PRFLT"], self._armed_at_us, "auto preflight disarming"
        else:
            t, since, reason = self.params["COM_DISARM_LAND"], self._landed_since, "landing"
        if t <= 0 or since is None or now_us - since < t * 1e6:
            return
        self._landed_since = self._armed_at_us = None
        self.core.disarm()
        self.say(R.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
        self.events.mode_changed = True

    # -- estimator resets and the local position ---------------------------------------------
    def _follow_estimator_resets(self) -> None:
        """The estimate jumped onto a new measurement (the core has moved the setpoints): move home
        with it, as PX4's home position follows EKF resets, and tell the active mode."""
        resets = self.core.resets
        for dpos, dyaw in resets:
            if self.home is not None:
                h = self.home
                self.home = (h[0] + dpos[0], h[1] + dpos[1], h[2] + dpos[2])
            self.mode.estimator_reset(dpos, dyaw)
        resets.clear()

    def position_invalid(self, now_us: int) -> str | None:
        """Why the local position cannot be flown on (PX4's local_position_invalid: the estimator's
        validity, or an accuracy worse than COM_POS_FS_EPH), None while it can."""
        h = self.core.estimator_health(now_us)
        if not h.position_valid:
            return h.problem or "no valid position estimate"
        eph = h.pos_horiz_accuracy_m
        if eph > self.params["COM_POS_FS_EPH"]:
            return f"horizontal accuracy {eph:.1f} m worse than COM_POS_FS_EPH {self.params['COM_POS_FS_EPH']:g} m"
        return None

    def flies_on_position(self) -> bool:
        """The active mode needs the local position (PX4's mode requirements)."""
        off = self.offboard
        attitude_only = self.nav == "OFFBOARD" and off is not None and off.kind == "attitude"
        return self.nav in NEEDS_POSITION and not attitude_only
