"""PX4's offboard contract, from the companion's side. Sans-IO, on the companion's clock.

    ob = Offboard(fc, rate_hz=50)
    ob.engage(now_us, hold_setpoint)     start streaming (hold here), then ask for OFFBOARD
    ob.setpoint = Setpoint(...)          what to stream from now on
    out = ob.poll(now_us)                setpoints due and the mode switch
    ob.phase                             idle, priming, switching, active, lost
    ob.release()                         stop streaming (the caller hands the mode back first)

The rules, as PX4 documents them (docs.px4.io "Offboard Mode", commander's offboard checks):
- PX4 accepts OFFBOARD only once setpoints have been arriving for more than a second (v1.14+:
  the offboard signal counts as valid after 1 s of it; it is lost after COM_OF_LOSS_T without):
  the stream starts first and the switch is asked for after PRIME_US = 1.1 s of it;
- the stream never drops below 2 Hz while offboard is wanted (here it runs at `rate_hz`, 50 Hz);
- the switch is MAV_CMD_DO_SET_MODE with base mode CUSTOM_MODE_ENABLED and PX4's custom main mode
  6 (OFFBOARD), retried as MAVSDK retries commands; a refusal is retried after RETRY_US, at most
  SWITCH_ATTEMPTS times, then `lost`;
- loss handling: if the flight controller leaves OFFBOARD while the companion flies it (the pilot
  or a failsafe took over), the companion stops and never switches back by itself (`lost`); if the
  flight controller link or its state goes stale, the stream stops, so PX4's own offboard-loss
  failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT) acts instead of setpoints from old data.

Setpoints are SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED with position, velocity and
acceleration feed-forward, yaw and yaw rate (type_mask 0: all used, as PX4 takes them; an
acceleration given as NaN, `NO_ACC`, is sent as ignored in the type_mask), or
SET_ATTITUDE_TARGET (attitude quaternion and collective thrust 0..1, rates ignored) when the
position loop runs on the companion.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from mavlink_dialect import mavlink

from companion.fc_client import FC_COMPID, PX4_MAIN_OFFBOARD, FlightController

M = mavlink
PRIME_US = 1_100_000
RETRY_US = 1_000_000
SWITCH_ATTEMPTS = 3
STATE_STALE_US = 300_000
TYPE_MASK_ALL = 0
TYPE_MASK_ACC_IGNORED = (M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
                         | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
NO_ACC = (math.nan, math.nan, math.nan)
ATT_IGNORE_RATES = 0b111  # SET_ATTITUDE_TARGET: body roll, pitch, yaw rates ignored


class Setpoint(NamedTuple):
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    acc_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0


class AttitudeSetpoint(NamedTuple):
    q_wxyz: tuple[float, float, float, float]
    thrust: float  # collective, 0..1 of full thrust


class Offboard:
    def __init__(self, fc: FlightController, rate_hz: float = 50.0):
        self.fc = fc
        self.period_us = int(round(1e6 / rate_hz))
        self.phase = "idle"
        self.setpoint: Setpoint | AttitudeSetpoint | None = None
        self.reason = ""
        self.sent = 0
        self._next_us = 0
        self._since_us = 0
        self._attempts = 0
        self._cmd = None
        self._retry_at: int | None = None
        self._accepted_us: int | None = None
        self._was_offboard = False

    @property
    def streaming(self) -> bool:
        return self.phase in ("priming", "switching", "active")

    @property
    def active(self) -> bool:
        return self.phase == "active"

    def engage(self, now_us: int, hold: Setpoint | AttitudeSetpoint, switch: bool = True) -> None:
        """Stream `hold` and (with `switch`) ask for OFFBOARD once the stream is established.
        Without `switch` the stream only keeps PX4's offboard signal alive (the ground switches)."""
        self.setpoint = hold
        self.reason = ""
        self._attempts = 0
        self._cmd = None
        self._retry_at = None
        self._since_us = now_us
        self._switch = switch
        hb = self.fc.heartbeat
        self._was_offboard = bool(hb and hb.offboard)
        self.phase = "active" if self._was_offboard else "priming"

    def release(self) -> None:
        self.phase = "idle"
        self.setpoint = None

    def _lose(self, why: str) -> None:
        self.phase = "lost"
        self.reason = why

    def poll(self, now_us: int) -> list:
        if not self.streaming:
            return []
        fc = self.fc
        hb = fc.heartbeat
        age = fc.state_age_us(now_us)
        if not fc.alive:
            self._lose("FC link lost")
            return []
        if age is None or age > STATE_STALE_US:
            self._lose("state stale")
            return []
        out = []
        if self.phase == "priming" and self._switch and now_us - self._since_us >= PRIME_US:
            self._ask(now_us)
        elif self.phase == "switching":
            if hb is not None and hb.offboard:
                self.phase = "active"
            elif self._cmd is not None and self._cmd.done:
                if self._cmd.ok:
                    # Accepted: the next HEARTBEAT shows OFFBOARD; one that does not means the
                    # mode was changed again at once (a pilot, a failsafe): lost, as in `active`.
                    if self._accepted_us is None:
                        self._accepted_us = now_us
                    elif hb is not None and hb.time_us > self._accepted_us:
                        self._lose("FC left OFFBOARD")
                        return []
                elif self._attempts >= SWITCH_ATTEMPTS:
                    self._lose("OFFBOARD refused")
                    return []
                elif self._retry_at is None:
                    self._retry_at = now_us + RETRY_US
                elif now_us >= self._retry_at:
                    self._ask(now_us)
        elif self.phase == "active":
            if hb is not None and not hb.offboard:
                self._lose("FC left OFFBOARD")
                return []
        elif self.phase == "priming" and not self._switch and hb is not None and hb.offboard:
            self.phase = "active"
        if now_us >= self._next_us and self.setpoint is not None:
            self._next_us = now_us + self.period_us
            out.append(self.message(now_us))
        return out

    def _ask(self, now_us: int) -> None:
        self._accepted_us = None
        self._attempts += 1
        self._retry_at = None
        self._cmd = self.fc.set_mode(PX4_MAIN_OFFBOARD, 0, now_us)
        self.phase = "switching"

    def message(self, now_us: int):
        sp = self.setpoint
        sysid = self.fc.system_id
        t_ms = self.fc.to_fc_time_boot_ms(now_us)
        self.sent += 1
        if isinstance(sp, AttitudeSetpoint):
            return M.MAVLink_set_attitude_target_message(t_ms, sysid, FC_COMPID, ATT_IGNORE_RATES, list(sp.q_wxyz),
                                                         0.0, 0.0, 0.0, max(0.0, min(1.0, sp.thrust)))
        p, v, a = sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2
        yaw_rate = sp.yaw_rate_rad_s if math.isfinite(sp.yaw_rate_rad_s) else 0.0
        mask = TYPE_MASK_ALL
        if not all(math.isfinite(x) for x in a):
            mask, a = TYPE_MASK_ACC_IGNORED, (0.0, 0.0, 0.0)
        return M.MAVLink_set_position_target_local_ned_message(
            t_ms, sysid, FC_COMPID, M.MAV_FRAME_LOCAL_NED, mask, p[0], p[1], p[2], v[0], v[1], v[2],
            a[0], a[1], a[2], sp.yaw_rad, yaw_rate)
