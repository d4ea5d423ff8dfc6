"""Failsafes, checked every commander cycle in PX4's priority (PX4: commander/failsafe/).

1. Attitude failure detector: |roll| > FD_FAIL_R or |pitch| > FD_FAIL_P for 0.3 s (PX4's
   FD_FAIL_R_TTRI / FD_FAIL_P_TTRI default): motors off (PX4's default action for a multicopter).
2. Geofence (autopilot.geofence, in the air): the actual position, or with GF_PREDICT the point
   where the vehicle would stop braking at MPC_ACC_HOR / MPC_ACC_*_MAX; GF_ACTION 0 none,
   1 warning, 2 hold, 3 return, 4 terminate, 5 land; once per breach.
3. Data-link loss: NAV_DLL_ACT after COM_DL_LOSS_T without a GCS heartbeat (in the air, once a
   GCS was seen).
4. RC loss: NAV_RCL_ACT after COM_RC_LOSS_T without MANUAL_CONTROL, once manual control was used
   while armed; COM_RCL_EXCEPT bits 0 mission, 1 hold, 2 offboard are exempt, RTL and LAND always.
5. Offboard loss: COM_OBL_RC_ACT after COM_OF_LOSS_T without a setpoint (in OFFBOARD).

Actions use NAV_DLL_ACT / NAV_RCL_ACT numbers (0 none, 1 hold, 2 return, 3 land, 5 terminate,
6 disarm); each says what it did in a STATUSTEXT. A return or a landing is delayed as PX4 delays it
(COM_FAIL_ACT_T, its failsafe framework): the vehicle holds first ("Failsafe activated: entering
Hold for N seconds") and takes the action when the delay ends, unless the user selects a mode
meanwhile (any mode command cancels it, as PX4's user-intended-mode change); hold, terminate and
disarm act at once. Sans-IO: `update(now_us)` on the commander's clock; the commander forwards
heartbeats, manual input, arming and mode switches.
"""

from __future__ import annotations

import math

from mavlink_dialect import mavlink as R

TILT_TRIGGER_US = 300_000  # PX4's FD_FAIL_R_TTRI / FD_FAIL_P_TTRI default
GF_ACTIONS = {2: 1, 3: 2, 4: 5, 5: 3}  # GF_ACTION -> failsafe action (2 hold, 3 return, 4 terminate, 5 land)
OBL_ACTIONS = {0: 1, 1: 1, 2: 1, 3: 2, 4: 3, 5: 1, 6: 6, 7: 6}  # COM_OBL_RC_ACT -> action (no RC here: 0..2 hold)


class Failsafes:
    def __init__(self, commander):
        self.c = commander
        self.active = False  # a failsafe acted since arming (SYS_STATUS: MAV_STATE_CRITICAL)
        self.gcs_last_us: int | None = None
        self.gcs_lost = False
        self.manual_used_armed = False
        self.rc_lost = False
        self.fence_breached = False
        self.tilt_since: int | None = None
        self.pending: tuple[int, int, str] | None = None  # (due_us, action, why): a delayed return or landing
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

    def mode_switched(self) -> None:
        """A mode was selected: by the user (or a mode of its own), not by a failsafe: a delayed
        action is dropped (PX4 removes it when the user-intended mode changes)."""
        if not self._acting:
            self.pending = None

    # -- the periodic part -------------------------------------------------------------------
    def update(self, now_us: int) -> None:
        c, p = self.c, self.c.params
        st = c.core.bus.state
        if c.armed and st is not None and self._attitude_failure(now_us, st):
            return
        self._navigation_failure(now_us)
        if self.pending is not None:
            due, act, why = self.pending
            if not c.armed or c.landed:
                self.pending = None
            elif now_us >= due:
                self.pending = None
                self._take(now_us, act, why)
        if c.armed and not c.landed and st is not None:
            self._geofence(now_us, st)
        if c.armed and not c.landed and self.gcs_last_us is not None and not self.gcs_lost \
                and now_us - self.gcs_last_us > p["COM_DL_LOSS_T"] * 1e6:
            self.gcs_lost = True
            c.say(R.MAV_SEVERITY_CRITICAL, "Data link lost")
            self.act(now_us, int(p["NAV_DLL_ACT"]), "data link loss")
        if c.armed and self.manual_used_armed and not self.rc_lost and c.manual is not None \
                and not c.manual_fresh(now_us):
            self.rc_lost = True
            c.say(R.MAV_SEVERITY_CRITICAL, "Manual control lost")
            if not c.landed and not self._rc_loss_exempt():
                self.act(now_us, int(p["NAV_RCL_ACT"]), "manual control loss")
        if c.nav == "OFFBOARD" and c.armed and not c.modes["OFFBOARD"].fresh(now_us):
            c.say(R.MAV_SEVERITY_CRITICAL, "Offboard signal lost")
            self.act(now_us, OBL_ACTIONS.get(int(p["COM_OBL_RC_ACT"]), 1), "offboard loss", force=True)

    def _attitude_failure(self, now_us: int, st) -> bool:
        p = self.c.params
        r_lim, p_lim = math.radians(p["FD_FAIL_R"]), math.radians(p["FD_FAIL_P"])
        if not ((r_lim > 0 and abs(st.roll_rad) > r_lim) or (p_lim > 0 and abs(st.pitch_rad) > p_lim)):
            self.tilt_since = None
            return False
        if self.tilt_since is None:
            self.tilt_since = now_us
            return False
        if now_us - self.tilt_since <= TILT_TRIGGER_US:
            return False
        self.c.core.disarm()
        self.active = True
        self.c.say(R.MAV_SEVERITY_EMERGENCY, "Attitude failure detected: motors off")
        self.c.events.mode_changed = True
        return True

    def _navigation_failure(self, now_us: int) -> None:
        """PX4's mode fallback for a mode that flies on the local position when there is none: Hold,
        Return and Land need it, so Descend (level, height only, landing) is what is left, at once.
        When the position is back, hold there (PX4 would resume the mode the user had chosen; an
        aerial manipulator's task needs the user to decide again)."""
        c = self.c
        if not c.armed or c.landed or not c.core.state_valid:
            return  # (no estimate yet at all: an in-air start before its first sample)
        uses_position = c.flies_on_position()
        why = c.position_invalid(now_us) if uses_position or c.nav == "DESCEND" else None
        if uses_position and why is not None:
            c.say(R.MAV_SEVERITY_CRITICAL, f"Navigation failure: {why}")
            c.say(R.MAV_SEVERITY_CRITICAL, "Failsafe (navigation failure): autopilot disengaged, descending")
            self.active = True
            self.pending = None
            self._take(now_us, 4, "navigation failure", quiet=True)
        elif c.nav == "DESCEND" and why is None:
            c.say(R.MAV_SEVERITY_INFO, "Position estimate regained: holding position")
            self._take(now_us, 1, "position regained", quiet=True)

    def _rc_loss_exempt(self) -> bool:
        bits, nav = int(self.c.params["COM_RCL_EXCEPT"]), self.c.nav
        return (nav in ("RTL", "LAND") or (nav == "MISSION" and bits & 1) or (nav == "LOITER" and bits & 2)
                or (nav == "OFFBOARD" and bits & 4))

    def _geofence(self, now_us: int, st) -> None:
        p = self.c.params
        point = st.pos_ned_m
        if int(p["GF_PREDICT"]):
            vx, vy, vz = st.vel_ned_m_s
            k = 0.5 * math.hypot(vx, vy) / p["MPC_ACC_HOR"]
            kz = 0.5 * abs(vz) / min(p["MPC_ACC_UP_MAX"], p["MPC_ACC_DOWN_MAX"])
            point = (point[0] + vx * k, point[1] + vy * k, point[2] + vz * kz)
        reason = self.c.geofence_violation(point)
        if reason is None:
            self.fence_breached = False
            return
        if self.fence_breached:
            return
        self.fence_breached = True
        act = int(p["GF_ACTION"])
        if act == 0:
            return
        self.c.say(R.MAV_SEVERITY_CRITICAL, f"Geofence violation: {reason}")
        if act != 1:
            self.act(now_us, GF_ACTIONS.get(act, 1), "geofence", force=True)

    def act(self, now_us: int, act: int, why: str, force: bool = False) -> None:
        """Take action `act` (NAV_DLL_ACT numbering); 0 does nothing unless `force` (then: hold).
        A return or a landing waits COM_FAIL_ACT_T in hold first."""
        if act == 0 and not force:
            return
        self.active = True
        delay_s = self.c.params["COM_FAIL_ACT_T"]
        if act in (2, 3) and delay_s > 0.1:
            if self.pending is None:
                self.pending = (now_us + int(delay_s * 1e6), act, why)
                self._take(now_us, 1, why, quiet=True)
                self.c.say(R.MAV_SEVERITY_CRITICAL,
                           f"Failsafe activated: entering Hold for {int(delay_s + 0.5)} seconds")
            return
        self._take(now_us, act, why)

    def _take(self, now_us: int, act: int, why: str, quiet: bool = False) -> None:
        self._acting = True
        try:
            self._do(now_us, act, why, quiet)
        finally:
            self._acting = False

    def _do(self, now_us: int, act: int, why: str, quiet: bool) -> None:
        c = self.c
        if act in (5, 6):
            c.core.disarm()
            c.say(R.MAV_SEVERITY_CRITICAL, f"Failsafe ({why}): {'terminating' if act == 5 else 'disarming'}")
            c.events.mode_changed = True
        elif act == 2 and c.rtl(now_us).result == R.MAV_RESULT_ACCEPTED:
            c.say(R.MAV_SEVERITY_WARNING, f"Failsafe ({why}): returning")
        elif act == 3:
            c.land(now_us)
            c.say(R.MAV_SEVERITY_WARNING, f"Failsafe ({why}): landing")
        elif act == 4:  # Descend (no position: PX4's fallback; not a NAV_DLL_ACT value)
            c.switch("DESCEND", now_us)
        else:
            c.hold(now_us)
            if not quiet:
                c.say(R.MAV_SEVERITY_WARNING, f"Failsafe ({why}): holding position")
