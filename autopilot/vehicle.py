"""The onboard vehicle: flight core, commander, navigator, missions and parameters wired together,
as the autopilot process runs them. Transport-free: the process feeds it sensor samples (the sim
link) and ground-link bytes, and it never reads a clock (time is the sensor clock).

`log_dir` is where the onboard ULogs are (served by the ground links' log and FTP services, the
FTP root's `log` folder as in PX4 SITL); `failures` is the failure injection the sim link applies.
While it may not arm, the first failing health check (`autopilot.health_checks`: the missing aid by
name, a sensor that times out, an accelerometer that disagrees...) is sent as a "Preflight Fail"
STATUSTEXT each time it changes, as PX4 reports a failing preflight check.

Links lost and restored (the process shell calls these; all sans-IO):
- `sensor_link_lost(now_us, why)` while no sensor data arrives: the heartbeat says MAV_STATE_CRITICAL,
  SYS_STATUS reports no healthy sensor, arming is refused, and a CRITICAL STATUSTEXT says why;
  `sensor_link_regained(now_us)` when samples come again (INFO).
- `reinitialize(old_us, new_us)` when the sensor clock jumps (a plant restart or a time
  discontinuity, detected by the sim link): everything that lived on the old clock starts again,
  as after a reboot: disarmed, a new estimator, no targets, home and origin taken anew, the
  commander on the ground in LOITER, injected failures cleared, the ground streams rescheduled.
  Parameters, the mission and the signing key are kept. A CRITICAL STATUSTEXT says what happened."""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

from autopilot.commander import Commander
from autopilot.core import FlightCore
from autopilot.failure_injection import FailureInjector
from autopilot.geo import LocalOrigin
from autopilot.health_checks import GpsFix as GpsFixCheck, HealthChecks
from autopilot.mavlink.ground import GroundLinks
from autopilot.mavlink.mission_service import MissionServer
from autopilot.mavlink.param_service import ParamService
from autopilot.mavlink.signing import SigningPolicy
from autopilot.mavlink.telemetry import GpsFix
from autopilot.navigator import Navigator
from autopilot.params import ParamStore

ROLES = ("onboard", "fc")
# Without GPS (motion capture only) the local frame is tied to PX4's default home.
DEFAULT_ORIGIN = LocalOrigin(47.397742, 8.545594, 488.0)
ORIGIN_WAIT_US = 2_000_000
PREFLIGHT_CHECK_US = 1_000_000  # how often the position estimate's problem is looked at


class Vehicle:
    """`role` "onboard": the whole stack (CLIK, the arm, the end-effector services). "fc": a
    flight controller only, as PX4 is on a vehicle whose companion computer runs the arm (the
    `amv-companion` deployment): no joints are read or driven, no end-effector command, setpoint
    or mission item is accepted (refused as PX4 refuses what it does not know), and only common.xml
    messages are streamed."""

    def __init__(self, params: ParamStore, state_source: str = "estimated", system_id: int = 1,
                 params_file: Path | None = None, component_id: int = 1, signing: SigningPolicy | None = None,
                 role: str = "onboard", log_dir: Path | None = None):
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r} (choose from {', '.join(ROLES)})")
        self.role = role
        self.ee_services = role == "onboard"
        self.params = params
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.ftp_mounts = {"log": self.log_dir} if self.log_dir is not None else {}
        self.system_id = system_id
        self.component_id = component_id
        self.core = FlightCore(params, state_source)
        self.params_service = ParamService(params, params_file, on_change=self._param_changed,
                                           system_id=system_id, component_id=component_id)
        self.load_warnings = self.params_service.load() if params_file is not None else []
        self.missions = MissionServer(system_id, component_id, validate=self._validate, on_change=self._mission_changed)
        self.navigator = Navigator(lambda: self.missions.items(0), lambda: self.missions.current_seq,
                                   self.missions.set_current, ee_items=self.ee_services)
        self.failures = FailureInjector(params, seed=system_id)
        self.commander = self._new_commander()
        self.ground = GroundLinks(self, signing)
        self.boot_us: int = 0
        self.last_gps: GpsFix | None = None
        self.gps_ok = False
        self.load_permille = 0.0
        self._first_state_us: int | None = None
        self._wall0 = time.time()
        self._check_us = 0
        self._problem: str | None = None
        self.reinitializations = 0

    def _new_commander(self) -> Commander:
        c = Commander(self.core, self.params, self.navigator, fence_items=lambda: self.missions.items(1))
        c.health = HealthChecks(self.params, self.failures)
        c.battery_remaining = lambda now_us: self.battery(now_us)[2] / 100.0
        c.gps_fix = lambda: GpsFixCheck(g.fix_type, g.satellites, g.eph_m) if (g := self.last_gps) is not None else None
        return c

    # -- links lost and restored -------------------------------------------------------------
    def sensor_link_lost(self, now_us: int, why: str) -> None:
        if self.core.link_lost is None:
            self.core.link_lost = why
            self.ground.broadcast(self.ground_statustext(2, f"Sensor data lost: {why}"))  # CRITICAL

    def sensor_link_regained(self, now_us: int) -> None:
        if self.core.link_lost is not None:
            self.core.link_lost = None
            self.ground.broadcast(self.ground_statustext(6, "Sensor data regained"))  # INFO

    def reinitialize(self, old_us: int, new_us: int) -> None:
        was = "armed" if self.core.armed else "disarmed"
        self.reinitializations += 1
        self.core.reinitialize()
        self.commander = self._new_commander()
        self.navigator.reset()
        self.failures.faults.clear()
        self.failures.sensor_faults = False
        self.boot_us = 0
        self.last_gps = None
        self.gps_ok = False
        self._first_state_us = None
        self._check_us = 0
        self._problem = None
        self.ground.restart_clock()
        self.ground.broadcast(self.ground_statustext(
            2, f"Sensor time jumped from {old_us * 1e-6:.3f} s to {new_us * 1e-6:.3f} s (simulator restarted?): "
               f"re-initialised ({was} before; now disarmed, estimator reset)"))

    # -- wiring ------------------------------------------------------------------------------
    def _param_changed(self, name: str, value: float) -> None:
        self.core.apply_params()

    def _validate(self, mission_type: int, items: list):
        return self.navigator.validate(self.commander, mission_type, items)

    def _mission_changed(self, mission_type: int, items: list) -> None:
        if mission_type == 0 and self.commander.nav == "MISSION":
            self.commander.switch("MISSION", 0)

    # -- inputs from the sim link ------------------------------------------------------------
    def on_gps(self, lat_deg: float, lon_deg: float, alt_m: float, vel_ned_m_s, eph_m: float, epv_m: float,
               fix_type: int, satellites: int) -> None:
        self.last_gps = GpsFix(lat_deg, lon_deg, alt_m, tuple(vel_ned_m_s), eph_m, epv_m, fix_type, satellites)
        self.gps_ok = fix_type >= 3 and satellites >= 6 and eph_m <= 3.0
        st = self.core.bus.state
        if self.gps_ok and self.commander.origin is None and st is not None:
            # Origin such that the GPS fix maps onto the current local estimate.
            probe = LocalOrigin(lat_deg, lon_deg, alt_m)
            lat0, lon0, alt0 = probe.to_global(-st.pos_ned_m[0], -st.pos_ned_m[1], -st.pos_ned_m[2])
            self.commander.set_origin(LocalOrigin(lat0, lon0, alt0))

    def before_step(self, now_us: int) -> None:
        if self.boot_us == 0:
            self.boot_us = now_us
        if self.commander.origin is None and self.core.state_valid:
            if self._first_state_us is None:
                self._first_state_us = now_us
            elif now_us - self._first_state_us > ORIGIN_WAIT_US and self.last_gps is None:
                self.commander.set_origin(DEFAULT_ORIGIN)
        est = self.core.estimator
        est.in_air = not self.commander.landed
        for text in est.take_events():  # the estimator's aiding changes, as EKF2's information events
            self.ground.broadcast(self.ground_statustext(4 if "reset" in text or "stopped" in text else 6, f"EKF {text}"))
        ev = self.commander.update(now_us)
        for severity, text in ev.texts:
            self.ground.broadcast(self.ground_statustext(severity, text))
        if not self._check_us:
            self._check_us = now_us + PREFLIGHT_CHECK_US  # the sensors get a second to arrive
        elif now_us >= self._check_us:
            self._check_us = now_us + PREFLIGHT_CHECK_US
            failures = [] if self.commander.armed else self.commander.checks(now_us).arming_failures
            problem = failures[0] if failures else None
            key = re.sub(r"[-+]?\d[\d.e+-]*", "#", problem) if problem else None  # the check, not its numbers
            if key != self._problem:
                self._problem = key
                if problem:
                    self.ground.broadcast(self.ground_statustext(4, f"Preflight Fail: {problem}"))  # WARNING

    @staticmethod
    def ground_statustext(severity: int, text: str):
        from autopilot.mavlink.ground import statustext

        return statustext(severity, text)

    # -- what telemetry reports --------------------------------------------------------------
    def battery(self, now_us: int) -> tuple[float, float, float]:
        """A 4S pack draining from boot in SIM_BAT_DRAIN down to SIM_BAT_MIN_PCT, as PX4's SITL
        battery simulator: (volts, amps, percent remaining)."""
        p = self.params
        t_s = max(0.0, (now_us - self.boot_us) * 1e-6)
        pct = max(p["SIM_BAT_MIN_PCT"], 100.0 - 100.0 * t_s / p["SIM_BAT_DRAIN"])
        amps = 15.0 if self.core.armed else 0.5
        return 14.0 + 2.6 * pct / 100.0, amps, pct

    def unix_time_us(self, now_us: int) -> int:
        return int(self._wall0 * 1e6) + max(0, now_us - self.boot_us)

    def scale_failsafe_timeouts(self, speed_factor: float) -> None:
        """PX4's rcS: with PX4_SIM_SPEED_FACTOR the loss timeouts are multiplied by it, so they
        keep their wall-clock length while the sensor clock runs faster.

        Beyond PX4: the mission transfer's retry and protocol timeouts (on the sensor clock, as
        PX4's) are scaled too. Their peer is a ground station on the wall clock: at --lockstep-max
        (about 20x) PX4's 0.5 s retry left a client 25 ms of wall time to answer each request, and a
        Python client on a loaded machine, behind on the ~2800 msg/s API stream, had its uploads
        abandoned ("Operation timeout", bench/bench_soak.py)."""
        if speed_factor > 1.0 and math.isfinite(speed_factor):
            # each capped at its parameter maximum; a MANUAL_CONTROL stream from a joystick or a
            # MAVSDK script comes at wall-clock rates like the heartbeats
            for name, top in (("COM_DL_LOSS_T", 300.0), ("COM_OF_LOSS_T", 60.0), ("COM_RC_LOSS_T", 35.0)):
                self.params.set(name, min(self.params.get(name) * speed_factor, top))
            self.missions.scale_timeouts(speed_factor)
