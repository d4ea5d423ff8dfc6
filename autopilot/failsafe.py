"""Failsafes as PX4's failsafe framework (commander/failsafe/): one table of condition -> action.

Every commander cycle the conditions of `RULES` are evaluated in PX4's priority order. A
condition is a small detector here (`_<condition>`: it keeps its own timer or edge and returns
why it has just become true, once per occurrence, or None), fed by the commander's state and the
in-flight flags of the health checks (`autopilot.health_checks`, PX4's failsafe_flags). The row
says which PX4 parameter chooses the action and how its values map onto the actions:

| condition | parameter | action |
|---|---|---|
| attitude failure: roll or pitch beyond FD_FAIL_R / FD_FAIL_P for 0.3 s (FD_FAIL_*_TTRI) | - | terminate (motors off) |
| attitude invalid: the IMU timed out, stale or bad (ImuCheck) for ATT_INVALID_TRIGGER_US 0.5 s | - | terminate (nothing can be flown without it: PX4's last fallback) |
| navigation failure: the mode flies on the local position and it is invalid (no aid for EST_NOAID_TOUT, eph above COM_POS_FS_EPH) | - | descend (PX4's mode fallback, at once) |
| the local position is back while descending | - | hold |
| actuator failure: an arm servo or joint encoder (ServoCheck, JointEncoderCheck), an injected motor failure (MotorCheck) | COM_ACT_FAIL_ACT | 0 warning, 1 hold, 2 land, 3 return, 4 terminate |
| battery below BAT_EMERGEN_THR / BAT_CRIT_THR / BAT_LOW_THR (BatteryCheck), each once per flight | COM_LOW_BAT_ACT | emergency: 0 warning, 2-3 land; critical: 0 warning, 2 land, 3 return; low: a warning |
| geofence breach (actual or, with GF_PREDICT, where a hold started now would stop: `Commander.braking_point`) | GF_ACTION | 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land |
| data-link loss: no GCS heartbeat for COM_DL_LOSS_T, once one was seen | NAV_DLL_ACT | 0 none, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm |
| RC loss: no MANUAL_CONTROL for COM_RC_LOSS_T once used armed (COM_RCL_EXCEPT exempts) | NAV_RCL_ACT | as NAV_DLL_ACT |
| offboard loss: no setpoint for COM_OF_LOSS_T in OFFBOARD | COM_OBL_RC_ACT | 0-2, 5 hold, 3 return, 4 land, 6-7 disarm |

All but the attitude failure act in the air only. An arm servo failure in flight also ends an
end-effector task first (the arm can no longer do it; the body holds where it is), whatever the
action. A return or a landing is delayed as PX4 delays it (COM_FAIL_ACT_T): the vehicle holds
first ("Failsafe activated: entering Hold for N seconds") and takes the action when the delay ends,
unless the user selects a mode meanwhile (PX4's user-intended-mode change); the other actions act
at once. Each action says what it did in a STATUSTEXT. Sans-IO: `update(now_us)` on the commander's
clock; the commander forwards heartbeats, manual input, arming and mode switches.

The battery is PX4 SITL's simulated one (`Vehicle.battery`): it drains from boot over
SIM_BAT_DRAIN down to SIM_BAT_MIN_PCT (50 %, as PX4's), so by default it never reaches BAT_LOW_THR.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from mavlink_dialect import mavlink as R

TILT_TRIGGER_US = 300_000  # PX4's FD_FAIL_R_TTRI / FD_FAIL_P_TTRI default
ATT_INVALID_TRIGGER_US = 500_000  # an IMU gap this long is a lost IMU, not a late sample
ACT_HEALTHY_US = 1_000_000  # no actuator failing this long: "Actuators healthy again" (a limp joint swings past its reference)

# Actions (NAV_DLL_ACT numbering where PX4 has one; WARN and DESCEND are this table's)
WARN, NONE, HOLD, RETURN, LAND, DESCEND, TERMINATE, DISARM = -1, 0, 1, 2, 3, 4, 5, 6
ACTION_NAMES = {WARN: "warning", NONE: "none", HOLD: "hold", RETURN: "return", LAND: "land", DESCEND: "descend",
                TERMINATE: "terminate", DISARM: "disarm"}
SEVERITY = {WARN: 0, NONE: 0, HOLD: 1, RETURN: 2, LAND: 3, DESCEND: 4, DISARM: 5, TERMINATE: 6}  # PX4's order
DLL_ACTIONS = {0: NONE, 1: HOLD, 2: RETURN, 3: LAND, 5: TERMINATE, 6: DISARM}  # NAV_DLL_ACT, NAV_RCL_ACT
GF_ACTIONS = {0: NONE, 1: WARN, 2: HOLD, 3: RETURN, 4: TERMINATE, 5: LAND}  # GF_ACTION
OBL_ACTIONS = {0: HOLD, 1: HOLD, 2: HOLD, 3: RETURN, 4: LAND, 5: HOLD, 6: DISARM, 7: DISARM}  # COM_OBL_RC_ACT (no RC)
ACT_FAIL_ACTIONS = {0: WARN, 1: HOLD, 2: LAND, 3: RETURN, 4: TERMINATE}  # COM_ACT_FAIL_ACT
LOW_BAT_CRITICAL_ACTIONS = {0: WARN, 2: LAND, 3: RETURN}  # COM_LOW_BAT_ACT at BAT_CRIT_THR
LOW_BAT_EMERGENCY_ACTIONS = {0: WARN, 2: LAND, 3: LAND}  # ... at BAT_EMERGEN_THR


class Rule(NamedTuple):
    condition: str  # the detector `Failsafes._<condition>`
    param: str | None  # the PX4 parameter that chooses the action (None: `fixed`)
    actions: dict[int, int] | None  # parameter value -> action
    fixed: int = NONE  # the action without a parameter, or for a value not in `actions`
    in_air_only: bool = True


RULES: tuple[Rule, ...] = (  # PX4's priority: the first rule that acts ends the cycle's evaluation
    Rule("attitude_failure", None, None, TERMINATE, in_air_only=False),
    Rule("attitude_invalid", None, None, TERMINATE, in_air_only=False),
    Rule("navigation_failure", None, None, DESCEND),
    Rule("position_regained", None, None, HOLD),
    Rule("actuator_failure", "COM_ACT_FAIL_ACT", ACT_FAIL_ACTIONS, WARN),
    Rule("battery_emergency", "COM_LOW_BAT_ACT", LOW_BAT_EMERGENCY_ACTIONS, WARN),
    Rule("battery_critical", "COM_LOW_BAT_ACT", LOW_BAT_CRITICAL_ACTIONS, WARN),
    Rule("battery_low", None, None, WARN),
    Rule("geofence", "GF_ACTION", GF_ACTIONS, HOLD),
    Rule("data_link_loss", "NAV_DLL_ACT", DLL_ACTIONS, NONE),
    Rule("rc_loss", "NAV_RCL_ACT", DLL_ACTIONS, NONE, in_air_only=False),
    Rule("offboard_loss", "COM_OBL_RC_ACT", OBL_ACTIONS, HOLD, in_air_only=False),
)


def rule_action(rule: Rule, params) -> int:
    """The action a rule takes with the current parameters."""
    if rule.param is None:
        return rule.fixed
    return rule.actions.get(int(params[rule.param]), rule.fixed)


class Failsafes:
    def __init__(self, commander):
        self.c = commander
        self.active = False  # a failsafe is in charge (HEARTBEAT MAV_STATE_CRITICAL, vehicle_status.failsafe)
        self.gcs_last_us: int | None = None
        self.gcs_lost = False
        self.manual_used_armed = False
        self.rc_lost = False
        self.fence_breached = False
        self.actuator_failed = False
        self.actuators_said: set[str] = set()  # the failing actuators named since arming ("arm joint 2 ...")
        self.actuators_ok_since: int | None = None  # no actuator failing since (healthy again after ACT_HEALTHY_US)
        self.battery_said = ""  # the worst battery level said since arming
        self.tilt_since: int | None = None
        self.att_invalid_since: int | None = None
        self.pending: tuple[int, int, str] | None = None  # (due_us, action, why): a delayed return or landing
        self.report = None  # the health checks' report of this cycle
        self._acting = False

    # -- inputs ------------------------------------------------------------------------------
    def gcs_heartbeat(self, now_us: int) -> None:
        self.gcs_last_us = now_us
        if self.gcs_lost:
            self.gcs_lost = False
            self.c.say(R.MAV_SEVERITY_INFO, "Data link regained")

    def manual_control(self) -> None:
        if self.c.armed:
            self.manual_used_armed = True
        if self.rc_lost:
            self.rc_lost = False
            self.c.say(R.MAV_SEVERITY_INFO, "Manual control regained")

    def armed(self, manual_fresh: bool) -> None:
        self.active = False
        self.manual_used_armed = manual_fresh
        self.pending = None
        self.actuator_failed = False
        self.actuators_said.clear()
        self.battery_said = ""

    def mode_switched(self) -> None:
        """A mode was selected: by the user (or a mode of its own), not by a failsafe: a delayed
        action is dropped (PX4 removes it when the user-intended mode changes) and the user is in
        charge again: PX4's vehicle_status.failsafe clears on a user takeover, so the heartbeat
        goes back from MAV_STATE_CRITICAL to ACTIVE (it stayed CRITICAL until disarming, so a GCS
        showed the manual_control example's whole POSCTL flight as a failsafe)."""
        if not self._acting:
            self.pending = None
            self.active = False

    # -- the periodic part -------------------------------------------------------------------
    def update(self, now_us: int) -> None:
        c = self.c
        self.report = c.checks(now_us)
        if self.pending is not None:
            due, act, why = self.pending
            if not c.armed or c.landed:
                self.pending = None
            elif now_us - due >= 0:
                self.pending = None
                self._take(now_us, act, why)
        for rule in RULES:
            if not c.armed or (rule.in_air_only and c.landed):
                if rule.condition == "attitude_failure":
                    self.tilt_since = self.att_invalid_since = None
                continue
            why = getattr(self, "_" + rule.condition)(now_us)
            if why is None:
                continue
            if self.act(now_us, rule_action(rule, c.params), why, rule) and rule.fixed == TERMINATE:
                return

    # -- the conditions: why each has just become true (None: it has not) ---------------------
    def _attitude_failure(self, now_us: int) -> str | None:
        c, p = self.c, self.c.params
        st = c.core.bus.state
        if st is None:
            return None
        r_lim, p_lim = math.radians(p["FD_FAIL_R"]), math.radians(p["FD_FAIL_P"])
        if not ((r_lim > 0 and abs(st.roll_rad) > r_lim) or (p_lim > 0 and abs(st.pitch_rad) > p_lim)):
            self.tilt_since = None
            return None
        if self.tilt_since is None:
            self.tilt_since = now_us
            return None
        if now_us - self.tilt_since <= TILT_TRIGGER_US:
            return None
        return "attitude failure"

    def _attitude_invalid(self, now_us: int) -> str | None:
        why = self.report.flags.get("attitude_invalid")
        if why is None:
            self.att_invalid_since = None
            return None
        if self.att_invalid_since is None:
            self.att_invalid_since = now_us
        if now_us - self.att_invalid_since < ATT_INVALID_TRIGGER_US:
            return None
        self.c.say(R.MAV_SEVERITY_EMERGENCY, f"Attitude invalid: {why}")
        return "attitude invalid"

    def _navigation_failure(self, now_us: int) -> str | None:
        """The mode flies on the local position and it is invalid (the health checks' flag)."""
        c = self.c
        if not c.core.state_valid or not c.flies_on_position():
            return None  # (no estimate yet at all: an in-air start before its first sample)
        why = self.report.flags.get("local_position_invalid")
        if why is None:
            return None
        c.say(R.MAV_SEVERITY_CRITICAL, f"Navigation failure: {why}")
        return "navigation failure"

    def _position_regained(self, now_us: int) -> str | None:
        """While descending for want of a position: it is back. Hold there (PX4 would resume the
        mode the user had chosen; an aerial manipulator's task needs the user to decide again)."""
        if self.c.nav != "DESCEND" or "local_position_invalid" in self.report.flags:
            return None
        self.c.say(R.MAV_SEVERITY_INFO, "Position estimate regained: holding position")
        return "position regained"

    def _actuator_failure(self, now_us: int) -> str | None:
        """An actuator has just been seen failing: each one (a servo, a motor) is named once per
        flight, by the part of its reason before the numbers ("arm joint 2 servo not following"),
        so a second servo failing after the first is reported and acted on (COM_ACT_FAIL_ACT) too,
        and one whose check flickers (a limp joint swinging past its reference) is not named again.
        "Actuators healthy again" after ACT_HEALTHY_US without a failure."""
        c = self.c
        reasons = self.report.reasons
        servos, motors = reasons.get("servo_failure", ()), reasons.get("fd_motor_failure", ())
        if not servos and not motors:
            if self.actuator_failed:
                if self.actuators_ok_since is None:
                    self.actuators_ok_since = now_us
                if now_us - self.actuators_ok_since >= ACT_HEALTHY_US:
                    self.actuator_failed = False
                    c.say(R.MAV_SEVERITY_INFO, "Actuators healthy again")
            return None
        self.actuators_ok_since = None
        self.actuator_failed = True
        new = ""
        for kind, whys in (("Arm servo failure", servos), ("Motor failure", motors)):
            for why in whys:
                key = why.split(":", 1)[0]
                if key not in self.actuators_said:
                    self.actuators_said.add(key)
                    c.say(R.MAV_SEVERITY_CRITICAL, f"{kind}: {why}")
                    new = new or kind.lower()
        if new == "arm servo failure" and c.core.bus.ee_target is not None:  # the arm cannot do the task any more
            c.say(R.MAV_SEVERITY_WARNING, "End-effector task ended: holding position")
            c.hold(now_us)
        return new or None

    def _battery(self, level: str) -> str | None:
        """The battery has just reached `level` (or worse: each level once per flight)."""
        order = ("", "low", "critical", "emergency")
        worst = next((lv for lv in reversed(order[1:]) if "battery_" + lv in self.report.flags), "")
        if order.index(worst) < order.index(level) or order.index(self.battery_said) >= order.index(level):
            return None
        self.battery_said = level
        self.c.say(R.MAV_SEVERITY_WARNING if level == "low" else R.MAV_SEVERITY_CRITICAL,
                   "Battery " + self.report.flags["battery_" + worst].removeprefix("battery "))
        return f"battery {level}"

    def _battery_emergency(self, now_us: int) -> str | None:
        return self._battery("emergency")

    def _battery_critical(self, now_us: int) -> str | None:
        return self._battery("critical")

    def _battery_low(self, now_us: int) -> str | None:
        return self._battery("low")

    def _geofence(self, now_us: int) -> str | None:
        c, p = self.c, self.c.params
        st = c.core.bus.state
        if st is None:
            return None
        # GF_PREDICT: where the hold would bring the vehicle to rest (jerk and the acceleration under
        # way included), so the hold starts while it can still stop inside
        point = c.braking_point() if int(p["GF_PREDICT"]) else st.pos_ned_m
        reason = c.geofence_violation(point)
        if reason is None:
            self.fence_breached = False
            return None
        if self.fence_breached:
            return None
        self.fence_breached = True
        if int(p["GF_ACTION"]) != 0:
            c.say(R.MAV_SEVERITY_CRITICAL, f"Geofence violation: {reason}")
        return "geofence"

    def _data_link_loss(self, now_us: int) -> str | None:
        c = self.c
        if self.gcs_last_us is None or self.gcs_lost or now_us - self.gcs_last_us <= c.params["COM_DL_LOSS_T"] * 1e6:
            return None
        self.gcs_lost = True
        c.say(R.MAV_SEVERITY_CRITICAL, "Data link lost")
        return "data link loss"

    def _rc_loss(self, now_us: int) -> str | None:
        c = self.c
        if not self.manual_used_armed or self.rc_lost or c.manual is None or c.manual_fresh(now_us):
            return None
        self.rc_lost = True
        c.say(R.MAV_SEVERITY_CRITICAL, "Manual control lost")
        return None if c.landed or self._rc_loss_exempt() else "manual control loss"

    def _offboard_loss(self, now_us: int) -> str | None:
        c = self.c
        if c.nav != "OFFBOARD" or c.modes["OFFBOARD"].fresh(now_us):
            return None
        c.say(R.MAV_SEVERITY_CRITICAL, "Offboard signal lost")
        return "offboard loss"

    def _rc_loss_exempt(self) -> bool:
        bits, nav = int(self.c.params["COM_RCL_EXCEPT"]), self.c.nav
        return (nav in ("RTL", "LAND", "DESCEND") or (nav == "MISSION" and bits & 1) or (nav == "LOITER" and bits & 2)
                or (nav == "OFFBOARD" and bits & 4))

    # -- the actions -------------------------------------------------------------------------
    def act(self, now_us: int, act: int, why: str, rule: Rule | None = None) -> bool:
        """Take action `act`; NONE and WARN do nothing more (the condition has said what it saw).
        A return or a landing waits COM_FAIL_ACT_T in hold first. True when the vehicle acted."""
        if act in (NONE, WARN):
            return False
        self.active = True
        if rule is not None and rule.condition in ("navigation_failure", "position_regained"):
            self.pending = None  # a mode fallback replaces a delayed action
            if rule.condition == "navigation_failure":
                self.c.say(R.MAV_SEVERITY_CRITICAL, f"Failsafe ({why}): autopilot disengaged, descending")
            self._take(now_us, act, why, quiet=True)
            return True
        delay_s = self.c.params["COM_FAIL_ACT_T"]
        if act in (RETURN, LAND) and delay_s > 0.1:
            if self.pending is None:
                self.pending = (now_us + int(delay_s * 1e6), act, why)
                self._take(now_us, HOLD, why, quiet=True)
                self.c.say(R.MAV_SEVERITY_CRITICAL,
                           f"Failsafe activated: entering Hold for {int(delay_s + 0.5)} seconds")
            elif SEVERITY[act] > SEVERITY[self.pending[1]]:  # a worse condition: its action, on the same delay
                self.pending = (self.pending[0], act, why)
            return True
        self._take(now_us, act, why)
        return True

    def _take(self, now_us: int, act: int, why: str, quiet: bool = False) -> None:
        self._acting = True
        try:
            self._do(now_us, act, why, quiet)
        finally:
            self._acting = False

    def _do(self, now_us: int, act: int, why: str, quiet: bool) -> None:
        c = self.c
        if why == "attitude failure":
            c.core.disarm()
            c.say(R.MAV_SEVERITY_EMERGENCY, "Attitude failure detected: motors off")
            c.events.mode_changed = True
        elif act in (TERMINATE, DISARM):
            c.core.disarm()
            c.say(R.MAV_SEVERITY_CRITICAL, f"Failsafe ({why}): {'terminating' if act == TERMINATE else 'disarming'}")
            c.events.mode_changed = True
        elif act == RETURN and c.rtl(now_us).result == R.MAV_RESULT_ACCEPTED:
            c.say(R.MAV_SEVERITY_WARNING, f"Failsafe ({why}): returning")
        elif act == LAND:
            c.land(now_us)
            c.say(R.MAV_SEVERITY_WARNING, f"Failsafe ({why}): landing")
        elif act == DESCEND:
            c.switch("DESCEND", now_us)
        else:
            c.hold(now_us)
            if not quiet:
                c.say(R.MAV_SEVERITY_WARNING, f"Failsafe ({why}): holding position")
