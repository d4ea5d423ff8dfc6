"""Commander: arming, PX4 flight modes, the auto modes' flight tasks, failsafes, land detection.

Sans-IO and on the sensor clock: every call takes `now_us` (the HIL_SENSOR time, as PX4's hrt in
lockstep), so failsafe timeouts are in simulated seconds; with a speed factor F the process
multiplies COM_DL_LOSS_T and COM_OF_LOSS_T by F at start, as PX4's rcS does, so they keep their
wall-clock length. The commander drives the flight core (targets, arming, idle) and returns
events (STATUSTEXT lines) for the ground links; it opens no socket.

Modes are PX4's (custom_mode = main << 16 | sub << 24). Without a manual-control input the
manual modes (MANUAL, ALTCTL, ACRO, STABILIZED) are refused; POSCTL holds position.
Mission execution is `autopilot.navigator.Navigator`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from mavlink_dialect import mavlink

from autopilot.core import FlightCore
from autopilot.geo import LocalOrigin
from autopilot.params import ParamStore
from autopilot.topics import EeTarget, PositionTarget

MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "TAKEOFF": (4, 2), "LOITER": (4, 3),
    "MISSION": (4, 4), "RTL": (4, 5), "LAND": (4, 6), "ACRO": (5, 0), "OFFBOARD": (6, 0), "STABILIZED": (7, 0),
}
MODE_BY_NUMBERS = {v: k for k, v in MODES.items()}
NEEDS_MANUAL_INPUT = {"MANUAL", "ALTCTL", "ACRO", "STABILIZED"}
FORCE_MAGIC = 21196  # PX4's "skip the checks" value of COMPONENT_ARM_DISARM param2

R = mavlink  # short alias for enums


class Result(NamedTuple):
    result: int  # MAV_RESULT
    reason: str = ""


ACCEPTED = Result(R.MAV_RESULT_ACCEPTED)


def custom_mode(nav: str) -> int:
    main, sub = MODES[nav]
    return (main << 16) | (sub << 24)


@dataclass
class OffboardSetpoint:
    time_us: int
    kind: str  # "position", "velocity", "attitude", "ee"
    data: tuple
    yaw_rad: float = math.nan


@dataclass
class Events:
    texts: list[tuple[int, str]] = field(default_factory=list)  # (MAV_SEVERITY, text)
    mode_changed: bool = False

    def say(self, severity: int, text: str) -> None:
        self.texts.append((severity, text))


class Commander:
    def __init__(self, core: FlightCore, params: ParamStore, navigator=None):
        self.core = core
        self.params = params
        self.navigator = navigator
        self.nav = "LOITER"
        self.landed = True
        self.landed_state = R.MAV_LANDED_STATE_ON_GROUND
        self.home: tuple[float, float, float] | None = None  # local NED of home
        self.origin: LocalOrigin | None = None
        self.events = Events()
        self.offboard: OffboardSetpoint | None = None
        self._gcs_last_us: int | None = None
        self._gcs_lost = False
        self._land_still_since: int | None = None
        self._landed_since: int | None = None
        self._failsafe = False
        self._now_us = 0
        self._last_update_us: int | None = None
        self._ee_target: EeTarget | None = None
        self._tilt_since: int | None = None

    # -- state the links report -------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self.core.armed

    @property
    def custom_mode(self) -> int:
        return custom_mode(self.nav)

    @property
    def base_mode(self) -> int:
        b = R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | R.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            b |= R.MAV_MODE_FLAG_SAFETY_ARMED
        if self.nav in ("TAKEOFF", "LOITER", "MISSION", "RTL", "LAND", "POSCTL"):
            b |= R.MAV_MODE_FLAG_AUTO_ENABLED | R.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.nav == "OFFBOARD":
            b |= R.MAV_MODE_FLAG_GUIDED_ENABLED
        return b

    @property
    def system_status(self) -> int:
        if not self.core.state_valid:
            return R.MAV_STATE_UNINIT
        if self.armed:
            return R.MAV_STATE_CRITICAL if self._failsafe else R.MAV_STATE_ACTIVE
        return R.MAV_STATE_STANDBY

    def prearm_problems(self) -> list[str]:
        """Why arming would be refused now (empty: SYS_STATUS reports PREARM_CHECK healthy)."""
        out = []
        problem = self.core.estimator_health().problem  # names the missing aid
        if problem or not self.core.state_valid:
            out.append(problem or "no valid position estimate")
        if self.origin is None:
            out.append("no global position origin yet")
        return out

    def ee_position(self) -> tuple[float, float, float] | None:
        return self.core.ee_position_ned()

    # -- inputs ------------------------------------------------------------------------------
    def set_origin(self, origin: LocalOrigin) -> None:
        if self.origin is None:
            self.origin = origin

    def gcs_heartbeat(self, now_us: int) -> None:
        self._gcs_last_us = now_us
        if self._gcs_lost:
            self._gcs_lost = False
            self.events.say(R.MAV_SEVERITY_INFO, "Data link regained")

    def offboard_setpoint(self, now_us: int, sp: OffboardSetpoint) -> None:
        self.offboard = sp
        if self.nav == "OFFBOARD" and self.armed:
            self._apply_offboard(sp)

    # -- commands ----------------------------------------------------------------------------
    def _pos(self) -> tuple[float, float, float]:
        st = self.core.bus.state
        return st.pos_ned_m if st is not None else (0.0, 0.0, 0.0)

    def _yaw(self) -> float:
        st = self.core.bus.state
        return st.yaw_rad if st is not None else 0.0

    def _hold_here(self) -> None:
        self.core.set_attitude_override(None)
        self.core.set_position_target(PositionTarget(self._pos(), self._yaw()))

    def _enter(self, nav: str) -> None:
        if nav != self.nav:
            self.nav = nav
            self.events.mode_changed = True

    def arm(self, now_us: int, force: bool = False) -> Result:
        if self.armed:
            return ACCEPTED
        problems = self.prearm_problems()
        if problems and not force:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, f"Arming denied: {problems[0]}")
        if self.nav in NEEDS_MANUAL_INPUT:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: no manual control input")
        if self.nav == "OFFBOARD" and not self._offboard_fresh(now_us):
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: no offboard signal")
        self.core.arm()
        self.home = self._pos()
        self._failsafe = False
        # Stow the arm (q = 0 by default: links forward) before any EE task. A drooped arm puts
        # the end-effector well below the centre of mass, and CLIK, which sees the measured roll
        # and pitch, then couples quadrotor tilt into its references strongly enough to go unstable
        # with the tuned gains (observed: a 0.2 m lever diverged, 0.12 m is fine).
        self.core.set_joint_target((self.params["AM_STOW_Q1"], self.params["AM_STOW_Q2"]))
        if self.landed:
            self.core.set_idle(True)
            self.core.set_position_target(PositionTarget(self._pos(), self._yaw()))
        self.events.say(R.MAV_SEVERITY_INFO, "Armed by external command")
        self.events.mode_changed = True
        return ACCEPTED

    def arm_in_air(self) -> None:
        """Simulation-only scenario start: armed and flying at the current state (home is set
        at the first state estimate)."""
        self.core.arm()
        self.landed = False
        self.landed_state = R.MAV_LANDED_STATE_IN_AIR

    def disarm(self, now_us: int, force: bool = False) -> Result:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Disarming denied: not landed")
        self.core.disarm()
        self.events.say(R.MAV_SEVERITY_INFO, "Disarmed by external command" if not force else "Disarmed (forced)")
        self.events.mode_changed = True
        return ACCEPTED

    def terminate(self, now_us: int) -> Result:
        if not self.armed:
            return Result(R.MAV_RESULT_DENIED, "Termination denied: not armed")
        self.core.disarm()
        self._failsafe = True
        self.events.say(R.MAV_SEVERITY_CRITICAL, "Flight termination: motors off")
        return ACCEPTED

    def set_mode(self, now_us: int, main: int, sub: int) -> Result:
        if main == 4 and sub == 0:
            sub = 4  # PX4 maps AUTO with no sub mode to MISSION
        nav = MODE_BY_NUMBERS.get((main, sub))
        if nav is None:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED if main == 4 else R.MAV_RESULT_UNSUPPORTED,
                          f"Unsupported mode {main}/{sub}")
        if nav in NEEDS_MANUAL_INPUT:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, f"Switching to {nav} denied: no manual control input")
        return {"POSCTL": lambda t: self.hold(t, "POSCTL"), "LOITER": self.hold, "TAKEOFF": self.takeoff,
                "LAND": self.land,
                "RTL": self.rtl, "MISSION": self.start_mission, "OFFBOARD": self.start_offboard}[nav](now_us)

    def hold(self, now_us: int, nav: str = "LOITER") -> Result:
        if self.armed and not self.landed:
            self._hold_here()
        self._enter(nav)
        return ACCEPTED

    def takeoff(self, now_us: int, alt_amsl_m: float = math.nan) -> Result:
        if not self.armed:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Takeoff denied: disarmed")
        if not self.core.state_valid:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Takeoff denied: no position estimate")
        home_d = (self.home or self._pos())[2]
        if math.isfinite(alt_amsl_m) and self.origin is not None:
            target_d = -(alt_amsl_m - self.origin.alt_m)
        else:
            target_d = home_d - self.params["MIS_TAKEOFF_ALT"]
        if not self._altitude_ok(target_d):
            return Result(R.MAV_RESULT_DENIED, "Takeoff denied: altitude outside the geofence")
        n, e, d = self._pos()
        if target_d > d and not self.landed:
            self._hold_here()
            self._enter("LOITER")
            return ACCEPTED
        self.core.set_attitude_override(None)
        self.core.set_idle(False)
        self.landed = False
        self.landed_state = R.MAV_LANDED_STATE_TAKEOFF
        self.core.set_position_target(PositionTarget((n, e, target_d), self._yaw(), self.params["MPC_TKO_SPEED"]))
        self._takeoff_d = target_d
        self._enter("TAKEOFF")
        return ACCEPTED

    def land(self, now_us: int, at_ne: tuple[float, float] | None = None) -> Result:
        """Descend at MPC_LAND_SPEED above `at_ne` (default: here) until the land detector sees
        the ground. The reference moves down as a constant-speed ramp (`_descend`), so the
        vehicle keeps descending until it touches down."""
        if self.armed and not self.landed:
            n, e, d = self._pos()
            if at_ne is not None:
                n, e = at_ne
            self.core.set_attitude_override(None)
            self._descent_d = d
            self.core.set_position_target(PositionTarget((n, e, d), self._yaw()))
            self.landed_state = R.MAV_LANDED_STATE_LANDING
            self._land_still_since = None
        self._enter("LAND")
        return ACCEPTED

    def _descend(self, dt_s: float) -> None:
        """One step of the landing ramp: move the reference down, at most 0.5 m below the vehicle
        (so it cannot run away while the vehicle sits on something)."""
        t = self.core.bus.position_target
        st = self.core.bus.state
        if t is None or st is None:
            return
        d = min(self._descent_d + self.params["MPC_LAND_SPEED"] * dt_s, st.pos_ned_m[2] + 0.5)
        self._descent_d = d
        self.core.set_position_target(PositionTarget((t.pos_ned_m[0], t.pos_ned_m[1], d), t.yaw_rad))

    def rtl(self, now_us: int) -> Result:
        if self.home is None:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Return denied: no home position")
        if self.armed and not self.landed:
            self._rtl_phase = "climb"
            n, e, d = self._pos()
            climb_d = min(d, self.home[2] - self.params["RTL_RETURN_ALT"])
            self.core.set_attitude_override(None)
            self.core.set_position_target(PositionTarget((n, e, climb_d), self._yaw(), self.params["MPC_TKO_SPEED"]))
        self._enter("RTL")
        return ACCEPTED

    def reposition(self, now_us: int, pos_ned_m, yaw_rad: float = math.nan) -> Result:
        if not self.armed or self.landed:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Reposition denied: not flying")
        reason = self.geofence_violation(pos_ned_m)
        if reason:
            return Result(R.MAV_RESULT_DENIED, f"Reposition denied: {reason}")
        yaw = yaw_rad if math.isfinite(yaw_rad) else self._yaw()
        self.core.set_attitude_override(None)
        self.core.set_position_target(PositionTarget(tuple(pos_ned_m), yaw, self.params["MPC_XY_CRUISE"]))
        self._enter("LOITER")
        return ACCEPTED

    def ee_goto(self, now_us: int, target: EeTarget) -> Result:
        """Send the end-effector to a target (hold mode; offboard uses `offboard_setpoint`)."""
        if not self.armed or self.landed:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "End-effector target denied: not flying")
        reason = self.ee_target_problem(target)
        if reason:
            return Result(R.MAV_RESULT_DENIED, f"End-effector target denied: {reason}")
        self.core.set_attitude_override(None)
        self.core.set_ee_target(target)
        self._enter("LOITER")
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

    def start_mission(self, now_us: int) -> Result:
        nav = self.navigator
        if nav is None or not nav.has_mission():
            return Result(R.MAV_RESULT_DENIED, "Mission start denied: no valid mission")
        self.core.set_attitude_override(None)
        nav.start(now_us)
        self._enter("MISSION")
        return ACCEPTED

    def _offboard_fresh(self, now_us: int) -> bool:
        sp = self.offboard
        return sp is not None and now_us - sp.time_us <= self.params["COM_OF_LOSS_T"] * 1e6

    def start_offboard(self, now_us: int) -> Result:
        if not self._offboard_fresh(now_us):
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Switching to OFFBOARD denied: no offboard signal")
        if not self.core.state_valid:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Switching to OFFBOARD denied: no position estimate")
        self._enter("OFFBOARD")
        if self.armed:
            if self.landed:
                self.core.set_idle(False)
                self.landed = False
                self.landed_state = R.MAV_LANDED_STATE_IN_AIR
            self._apply_offboard(self.offboard)
        return ACCEPTED

    def _apply_offboard(self, sp: OffboardSetpoint) -> None:
        core = self.core
        yaw = sp.yaw_rad if math.isfinite(sp.yaw_rad) else self._yaw()
        if sp.kind == "attitude":
            core.set_attitude_override(sp.data)
        elif sp.kind == "ee":
            core.set_attitude_override(None)
            if self.ee_target_problem(sp.data) is None:
                core.set_ee_target(sp.data)
        elif sp.kind == "velocity":
            core.set_attitude_override(None)  # the reference is moved at this velocity by update()
            if core.bus.position_target is None:
                core.set_position_target(PositionTarget(self._pos(), yaw))
        else:
            core.set_attitude_override(None)
            if self.geofence_violation(sp.data) is None:
                core.set_position_target(PositionTarget(tuple(sp.data), yaw))

    def offboard_position_reference(self) -> tuple[float, float, float]:
        """Where the position reference is now (for setpoints that leave some axes alone)."""
        t = self.core.bus.position_target
        return tuple(t.pos_ned_m) if t is not None else self._pos()

    def _offboard_velocity_step(self, dt_s: float) -> None:
        sp = self.offboard
        t = self.core.bus.position_target
        if sp is None or sp.kind != "velocity" or t is None:
            return
        vn, ve, vd = sp.data
        n, e, d = t.pos_ned_m
        yaw = sp.yaw_rad if math.isfinite(sp.yaw_rad) else t.yaw_rad
        self.core.set_position_target(PositionTarget((n + vn * dt_s, e + ve * dt_s, d + vd * dt_s), yaw))

    # -- validation --------------------------------------------------------------------------
    def _altitude_ok(self, d_m: float) -> bool:
        home_d = (self.home or (0.0, 0.0, 0.0))[2]
        vmax = self.params["GF_MAX_VER_DIST"]
        return not (vmax > 0 and home_d - d_m > vmax)

    def geofence_violation(self, pos_ned_m) -> str | None:
        if not all(math.isfinite(v) for v in pos_ned_m):
            return "not a finite position"
        home = self.home or (0.0, 0.0, 0.0)
        hmax = self.params["GF_MAX_HOR_DIST"]
        if hmax > 0 and math.hypot(pos_ned_m[0] - home[0], pos_ned_m[1] - home[1]) > hmax:
            return f"more than GF_MAX_HOR_DIST {hmax:g} m from home"
        if not self._altitude_ok(pos_ned_m[2]):
            return f"higher than GF_MAX_VER_DIST {self.params['GF_MAX_VER_DIST']:g} m above home"
        return None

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
        """Run the flight tasks, land detector and failsafes; returns (and clears) the events."""
        self._now_us = now_us
        if self._last_update_us is not None and now_us - self._last_update_us < 20_000:
            return self._take_events()
        dt_s = 0.02 if self._last_update_us is None else min((now_us - self._last_update_us) * 1e-6, 0.1)
        self._last_update_us = now_us
        st = self.core.bus.state
        if self.nav == "OFFBOARD" and self.armed and self._offboard_fresh(now_us):
            self._offboard_velocity_step(dt_s)
        if st is not None:
            if self.nav == "TAKEOFF" and self.armed and abs(st.pos_ned_m[2] - self._takeoff_d) < 0.1:
                self.landed_state = R.MAV_LANDED_STATE_IN_AIR
                self.events.say(R.MAV_SEVERITY_INFO, "Takeoff complete")
                self._enter("LOITER")
            elif self.nav == "LAND" and self.armed and not self.landed:
                self._detect_landing(now_us, st, dt_s)
            elif self.nav == "RTL" and self.armed and not self.landed:
                self._rtl_step(now_us, st)
            elif self.nav == "MISSION" and self.armed and self.navigator is not None:
                self.navigator.update(now_us, self)
            if self.landed and self.armed:
                self._auto_disarm(now_us)
            if self.home is None:
                self.home = st.pos_ned_m
        self._failsafes(now_us)
        return self._take_events()

    def _take_events(self) -> Events:
        ev, self.events = self.events, Events()
        return ev

    def _detect_landing(self, now_us: int, st, dt_s: float = 0.02) -> None:
        """While descending: landed when the vehicle has stopped (vertical speed below 0.1 m/s)
        for a second although the reference keeps going down."""
        self._descend(dt_s)
        still = abs(st.vel_ned_m_s[2]) < 0.1 and math.hypot(st.vel_ned_m_s[0], st.vel_ned_m_s[1]) < 0.3
        if not still:
            self._land_still_since = None
            return
        if self._land_still_since is None:
            self._land_still_since = now_us
        elif now_us - self._land_still_since > 1_000_000:
            self.landed = True
            self.landed_state = R.MAV_LANDED_STATE_ON_GROUND
            self._landed_since = now_us
            self.core.set_idle(True)
            self.core.set_position_target(PositionTarget(st.pos_ned_m, st.yaw_rad))
            self.events.say(R.MAV_SEVERITY_INFO, "Landing detected")

    def _auto_disarm(self, now_us: int) -> None:
        t = self.params["COM_DISARM_LAND"]
        if t < 0 or self._landed_since is None:
            return
        if now_us - self._landed_since >= t * 1e6:
            self._landed_since = None
            self.core.disarm()
            self.events.say(R.MAV_SEVERITY_INFO, "Disarmed after landing")
            self.events.mode_changed = True

    def _rtl_step(self, now_us: int, st) -> None:
        phase = getattr(self, "_rtl_phase", "climb")
        tgt = self.core.bus.position_target
        if tgt is None:
            return
        err = math.dist(st.pos_ned_m, tgt.pos_ned_m)
        if phase == "climb" and err < 0.2:
            self._rtl_phase = "return"
            h = self.home
            self.core.set_position_target(PositionTarget((h[0], h[1], tgt.pos_ned_m[2]), self._yaw(),
                                                         self.params["MPC_XY_CRUISE"]))
        elif phase == "return" and err < 0.2:
            self._rtl_phase = "land"
            self.events.say(R.MAV_SEVERITY_INFO, "Return: landing at home")
            nav_before = self.nav
            self.land(now_us, at_ne=(self.home[0], self.home[1]))
            self.nav = nav_before  # PX4 reports RTL until landed
            self.events.mode_changed = False
        elif phase == "land":
            self._detect_landing(now_us, st)

    def _failsafes(self, now_us: int) -> None:
        p = self.params
        st = self.core.bus.state
        if self.armed and st is not None:
            r_lim, p_lim = math.radians(p["FD_FAIL_R"]), math.radians(p["FD_FAIL_P"])
            if (r_lim > 0 and abs(st.roll_rad) > r_lim) or (p_lim > 0 and abs(st.pitch_rad) > p_lim):
                if self._tilt_since is None:
                    self._tilt_since = now_us
                elif now_us - self._tilt_since > 300_000:  # PX4's FD_FAIL_R_TTRI default
                    self.core.disarm()
                    self._failsafe = True
                    self.events.say(R.MAV_SEVERITY_EMERGENCY, "Attitude failure detected: motors off")
                    self.events.mode_changed = True
            else:
                self._tilt_since = None
        if self.armed and not self.landed and self._gcs_last_us is not None and not self._gcs_lost \
                and now_us - self._gcs_last_us > p["COM_DL_LOSS_T"] * 1e6:
            self._gcs_lost = True
            self.events.say(R.MAV_SEVERITY_CRITICAL, "Data link lost")
            self._failsafe_action(now_us, int(p["NAV_DLL_ACT"]), "data link loss")
        if self.nav == "OFFBOARD" and self.armed and not self._offboard_fresh(now_us):
            self.events.say(R.MAV_SEVERITY_CRITICAL, "Offboard signal lost")
            act = int(p["COM_OBL_RC_ACT"])
            self._failsafe_action(now_us, {0: 1, 1: 1, 2: 1, 3: 2, 4: 3, 5: 1, 6: 6, 7: 6}.get(act, 1),
                                  "offboard loss", force=True)

    def _failsafe_action(self, now_us: int, act: int, why: str, force: bool = False) -> None:
        """NAV_DLL_ACT numbering: 0 none, 1 hold, 2 return, 3 land, 5/6 disarm."""
        if act == 0 and not force:
            return
        self._failsafe = True
        if act in (5, 6):
            self.core.disarm()
            self.events.say(R.MAV_SEVERITY_CRITICAL, f"Failsafe ({why}): disarming")
        elif act == 2 and self.rtl(now_us).result == R.MAV_RESULT_ACCEPTED:
            self.events.say(R.MAV_SEVERITY_WARNING, f"Failsafe ({why}): returning")
        elif act == 3:
            self.land(now_us)
            self.events.say(R.MAV_SEVERITY_WARNING, f"Failsafe ({why}): landing")
        else:
            self.hold(now_us)
            self.events.say(R.MAV_SEVERITY_WARNING, f"Failsafe ({why}): holding position")
