"""Health and arming checks as PX4's HealthAndArmingChecks: a registry of small checks, each looking at
one part of the vehicle, that together say whether it may arm and which failsafe conditions hold.

    checks = HealthChecks(params, failures)         # the registry (CHECKS), one object per vehicle
    report = checks.run(Context(core, commander, now_us, gps_fix))
    report.arming_failures    # ["no motion capture (ODOMETRY) received: ...", ...]: arming is refused
    report.flags              # {"local_position_invalid": "...", "servo_failure": "..."}: for the failsafes

Every check is run every cycle, armed or not (PX4 runs them all the time: the same code gives the
pre-arm verdict and the in-flight failsafe flags). A failure that blocks arming is reported to the
ground as "Preflight Fail: <text>" (PX4's mavlink_log_critical wording) when the set of failures
changes, and arming is refused with "Arming denied: <the first one>". Sans-IO, on the sensor clock.

| check | fails (refuses arming) when | failsafe flag |
|---|---|---|
| SensorLinkCheck | no sensor data arrives (the simulator link is silent) | sensor_data_lost |
| ImuCheck | no IMU, or its samples time out, are stale or fail the boundary checks | attitude_invalid |
| MocapCheck (EST_AID 0) | motion capture missing, timed out or bad | |
| GpsCheck (EST_AID 1) | no 3D fix, fewer than 6 satellites, eph above 3 m, timed out or bad | |
| BaroCheck, MagCheck (EST_AID 1) | missing, timed out, stale or bad | |
| EstimatorCheck | no valid position estimate (the reason: the aid that is missing or failing); before arming, an innovation test ratio (low-passed over 1 s) above COM_ARM_EKF_POS / _VEL / _HGT / _YAW ("horizontal position unstable", ...); before arming, a fused source rejected by its gate or reset onto its measurement in the last 1 s ("estimate not converged: ev_pos fusion failing ...") | local_position_invalid, local_altitude_invalid |
| AccelBiasCheck | at rest, disarmed: the accelerometer's specific force, turned by the estimated attitude, is more than COM_ARM_EKF_AB from gravity (0.2 s mean): PX4's "High Accelerometer Bias"; here it is also how an accelerometer contradicting the motion capture shows | |
| BatteryCheck | below BAT_CRIT_THR (BAT_LOW_THR: a warning only) | battery_low, battery_critical, battery_emergency |
| OriginCheck | no global position origin yet | |
| JointEncoderCheck | the arm's encoders (once seen) time out or are bad | servo_failure |
| ServoCheck | a joint more than AM_SERVO_ERR from where its servo is told to hold it, not moving towards it, for 0.5 s | servo_failure |
| MotorCheck | a motor failure is injected (MAV_CMD_INJECT_FAILURE; the vehicle has no ESC telemetry) | fd_motor_failure |
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

from autopilot.estimation.filters import rotate
from autopilot.estimation.health import MISSING_AID, MISSING_BARO, MISSING_IMU, MISSING_MAG

G_M_S2 = 9.80665
INNOV_TAU_S = 1.0  # low-pass of the pre-flight innovation test ratios (EKF2 filters its pre-flight innovations)
SERVO_ERR_TIME_US = 500_000
SERVO_APPROACH_RAD_S = 0.05
ESTIMATOR_SETTLE_US = 1_000_000  # after a reset onto a measurement, arming waits this long (EKF2's 1 s EV fail time)
ENCODER_STREAM_SAMPLES = 50  # joint readings before an encoder timeout counts (the stream is established)
ACC_BIAS_SAMPLES = 10  # the mean of the last 10 checks (0.2 s of the 50 Hz commander cycle)


class GpsFix(NamedTuple):
    fix_type: int
    satellites: int
    eph_m: float


@dataclass
class Context:
    """What the checks look at: the flight core (sensors, estimate, outputs), the commander's state."""

    core: object
    armed: bool
    landed: bool
    origin: object | None
    now_us: int
    gps_fix: GpsFix | None = None
    battery_remaining: float | None = None  # 0..1
    commander_position_invalid: str | None = None  # the commander's verdict on the local position (PX4's)


@dataclass
class Report:
    arming_failures: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    flags: dict[str, str] = field(default_factory=dict)  # failsafe flag -> why (its first reason)
    reasons: dict[str, list[str]] = field(default_factory=dict)  # failsafe flag -> every reason (two servos)

    def fail(self, text: str) -> None:
        self.arming_failures.append(text)

    def warn(self, text: str) -> None:
        self.warnings.append(text)

    def flag(self, name: str, why: str) -> None:
        self.flags.setdefault(name, why)
        self.reasons.setdefault(name, []).append(why)


class Check:
    """One check: `run(ctx, report)` adds what it finds."""

    name = ""

    def __init__(self, params, failures=None):
        self.params = params
        self.failures = failures

    def run(self, ctx: Context, report: Report) -> None:  # pragma: no cover - interface
        raise NotImplementedError


def _monitor_problem(mon, now_us: int) -> str | None:
    return mon.problem(now_us) if mon.present or mon.rejected else None


class SensorLinkCheck(Check):
    name = "sensor link"

    def run(self, ctx, report):
        lost = ctx.core.link_lost
        if lost is not None:
            report.fail(f"sensor data lost: {lost}")
            report.flag("sensor_data_lost", lost)


class ImuCheck(Check):
    name = "imu"

    def run(self, ctx, report):
        mon = ctx.core.sensors.imu
        if not mon.present and not mon.rejected:
            report.fail(MISSING_IMU)
            return
        problem = mon.problem(ctx.now_us)
        if problem:
            report.fail(f"no valid data from Accel/Gyro 0 (HIL_SENSOR): {problem}")
        if ctx.armed and (problem or not ctx.core.estimator_health(ctx.now_us).attitude_valid):
            report.flag("attitude_invalid", f"IMU: {problem}" if problem else "no attitude estimate")


class MocapCheck(Check):
    name = "motion capture"

    def run(self, ctx, report):
        if int(self.params["EST_AID"]) != 0:
            return
        problem = _monitor_problem(ctx.core.sensors.mocap, ctx.now_us)
        if problem:
            report.fail(f"motion capture (ODOMETRY): {problem}")


class GpsCheck(Check):
    name = "gps"

    def run(self, ctx, report):
        if int(self.params["EST_AID"]) != 1:
            return
        fix = ctx.gps_fix
        problem = _monitor_problem(ctx.core.sensors.gps, ctx.now_us)
        if fix is None and not problem:
            return  # "no GPS fix received" is the estimator check's (the missing aid, by name)
        if problem:
            report.fail(f"GPS (HIL_GPS): {problem}")
        elif fix.fix_type < 3:
            report.fail("GPS fix too low")
        elif fix.satellites < 6:
            report.fail("not enough GPS Satellites")
        elif not fix.eph_m <= 3.0:
            report.fail("GPS Horizontal Pos Error too high")


class _AirDataCheck(Check):
    monitor = ""
    missing = ""
    label = ""

    def run(self, ctx, report):
        if int(self.params["EST_AID"]) != 1:
            return
        mon = getattr(ctx.core.sensors, self.monitor)
        if not mon.present and not mon.rejected:
            report.fail(self.missing)
            return
        problem = mon.problem(ctx.now_us)
        if problem:
            report.fail(f"{self.label}: {problem}")


class BaroCheck(_AirDataCheck):
    name, monitor, missing, label = "baro", "baro", MISSING_BARO, "barometer (HIL_SENSOR)"


class MagCheck(_AirDataCheck):
    name, monitor, missing, label = "mag", "mag", MISSING_MAG, "magnetometer (HIL_SENSOR)"


PREFLIGHT_INNOVATION = (  # (sources, parameter, PX4's text)
    (("ev_pos", "gnss_pos"), "COM_ARM_EKF_POS", "horizontal position unstable"),
    (("gnss_vel",), "COM_ARM_EKF_VEL", "horizontal velocity unstable"),
    (("baro_hgt",), "COM_ARM_EKF_HGT", "height estimate not stable"),
    (("ev_att", "grav_mag"), "COM_ARM_EKF_YAW", "heading estimate invalid"),
)


class EstimatorCheck(Check):
    name = "estimator"

    def __init__(self, params, failures=None):
        super().__init__(params, failures)
        self._filt: dict[str, float] = {}
        self._last: dict[str, int] = {}
        self._reset_us: dict[str, int] = {}

    def run(self, ctx, report):
        core = ctx.core
        h = core.estimator_health(ctx.now_us)
        if h.problem or not core.state_valid:
            report.fail(h.problem or "no valid position estimate")
        # Pre-flight innovation checks: only fused sources, low-passed, only while disarmed; a reset
        # starts the source's filter again (the innovation before it is not the new estimate's)
        resets = dict(h.resets)
        for src in h.sources:
            last = self._last.get(src.name)
            reset_us = resets.get(src.name)
            if reset_us is not None and reset_us != self._reset_us.get(src.name):
                self._reset_us[src.name] = reset_us
                self._filt.pop(src.name, None)
                self._last[src.name] = src.time_us
            elif src.fused and src.time_us != last:
                dt = 0.0 if last is None else (src.time_us - last) * 1e-6
                k = 1.0 if last is None else min(1.0, dt / INNOV_TAU_S)
                f = self._filt.get(src.name, src.test_ratio)
                self._filt[src.name] = f + k * (src.test_ratio - f)
                self._last[src.name] = src.time_us
            elif not src.fused:
                self._filt.pop(src.name, None)
        if not ctx.armed and not h.problem:
            not_converged = self._not_converged(h, ctx.now_us)
            if not_converged:
                report.fail(not_converged)
            for names, param, text in PREFLIGHT_INNOVATION:
                worst = max((self._filt.get(n, 0.0) for n in names), default=0.0)
                if worst > self.params[param]:
                    report.fail(f"{text} (test ratio {worst:.2f} above {param} {self.params[param]:g})")
                    break
        if ctx.armed and not ctx.landed:
            why = ctx.commander_position_invalid
            if why:
                report.flag("local_position_invalid", why)
            if not h.height_valid:
                report.flag("local_altitude_invalid", h.problem or "no height estimate")


    @staticmethod
    def _not_converged(h, now_us: int) -> str | None:
        """A source being fused whose samples fail their gate, or one reset onto its measurement in
        the last ESTIMATOR_SETTLE_US: the estimate disagrees with its aid (a stale velocity after
        dead reckoning, a wrong accelerometer). EKF2 keeps such a vehicle on the ground through its
        pre-flight innovation checks; here the reason is named."""
        for name in h.rejected:
            src = h.source(name)
            ratio = f" (test ratio {src.test_ratio:.3g})" if src is not None else ""
            return f"estimate not converged: {name} fusion failing, innovation rejected{ratio}"
        recent = [(now_us - t, name) for name, t in h.resets if 0 <= now_us - t < ESTIMATOR_SETTLE_US]
        if recent:
            age_us, name = min(recent)
            return f"estimate not converged: {name} reset onto its measurement {age_us * 1e-6:.1f} s ago"
        return None


class AccelBiasCheck(Check):
    """At rest the specific force, turned into the navigation frame by the estimated attitude, is
    gravity; what is left over is the accelerometer's bias (or its disagreement with the attitude
    source, e.g. the motion capture)."""

    name = "accelerometer bias"

    def __init__(self, params, failures=None):
        super().__init__(params, failures)
        self._resid: deque = deque(maxlen=ACC_BIAS_SAMPLES)
        self._last_us: int | None = None

    def run(self, ctx, report):
        core = ctx.core
        st, mon = core.bus.state, core.sensors.imu
        if ctx.armed or not ctx.landed or st is None or not mon.present:
            self._resid.clear()
            return
        if mon.time_us != self._last_us:
            self._last_us = mon.time_us
            a = rotate(st.q_wxyz, mon.value[0])
            self._resid.append((a[0], a[1], a[2] + G_M_S2))
        r = self._resid
        if len(r) < r.maxlen:
            return
        n = len(r)
        bias = math.sqrt(sum((sum(v[i] for v in r) / n) ** 2 for i in range(3)))
        if bias > self.params["COM_ARM_EKF_AB"]:
            report.fail(f"High Accelerometer Bias: {bias:.2f} m/s^2 from gravity at rest (COM_ARM_EKF_AB "
                        f"{self.params['COM_ARM_EKF_AB']:g}): the accelerometer disagrees with the attitude")


class BatteryCheck(Check):
    """PX4's battery check: below BAT_LOW_THR a warning, below BAT_CRIT_THR (critical) or
    BAT_EMERGEN_THR (emergency) arming is refused; the level is the failsafe flag."""

    name = "battery"

    def run(self, ctx, report):
        r = ctx.battery_remaining
        if r is None or not math.isfinite(r):
            return
        p = self.params
        for level, param in (("emergency", "BAT_EMERGEN_THR"), ("critical", "BAT_CRIT_THR"), ("low", "BAT_LOW_THR")):
            if r < p[param]:
                text = f"battery {level}: {100 * r:.0f} % remaining (below {param} {100 * p[param]:g} %)"
                if level == "low":
                    report.warn(text)
                else:
                    report.fail(text)
                report.flag("battery_" + level, text)
                return


class OriginCheck(Check):
    name = "origin"

    def run(self, ctx, report):
        if ctx.origin is None:
            report.fail("no global position origin yet")


class JointEncoderCheck(Check):
    name = "joint encoders"

    def run(self, ctx, report):
        mon = ctx.core.sensors.joints
        if not (mon.present or mon.rejected):
            return  # a vehicle without an arm (or its servos on a companion)
        if mon.samples < ENCODER_STREAM_SAMPLES and not mon.rejected:
            return  # the stream is still starting (the plant's first reading may come a second early)
        problem = mon.problem(ctx.now_us)
        if problem:
            report.fail(f"arm joint encoders (ARM_JOINT_STATE): {problem}")
            report.flag("servo_failure", f"joint encoders: {problem}")


class ServoCheck(Check):
    """A servo that does not hold its joint where it is told (limp, jammed, failed): the joint's
    angle more than AM_SERVO_ERR from its reference, and not moving towards it (slower than
    SERVO_APPROACH_RAD_S), for 0.5 s. A servo still on its way to a far reference (the CLIK asking
    for a joint limit, a torque-limited move) is not a failure."""

    name = "servos"

    def __init__(self, params, failures=None):
        super().__init__(params, failures)
        self._since: list[int | None] = [None, None]

    def run(self, ctx, report):
        core = ctx.core
        js, ref_q = core.bus.joints, core.joint_reference()
        if js is None or ref_q is None:
            self._since = [None, None]
            return
        lim = self.params["AM_SERVO_ERR"]
        for i in (0, 1):
            e = ref_q[i] - js.q_rad[i]
            err = abs(e)
            if err <= lim or js.qdot_rad_s[i] * math.copysign(1.0, e) > SERVO_APPROACH_RAD_S:
                self._since[i] = None
                continue
            if self._since[i] is None:
                self._since[i] = ctx.now_us
            if ctx.now_us - self._since[i] >= SERVO_ERR_TIME_US:
                text = f"arm joint {i + 1} servo not following: {err:.2f} rad from its reference"
                report.fail(text)
                report.flag("servo_failure", text)


class MotorCheck(Check):
    name = "motors"

    def run(self, ctx, report):
        f = self.failures
        if f is None:
            return
        for i in (1, 2, 3, 4):
            if f.failed("motor", i):
                report.fail(f"motor {i} failure (injected)")
                report.flag("fd_motor_failure", f"motor {i}")


# The order is the order of the reasons: a sensor's own fault (the accelerometer's bias) is named
# before the estimator's disagreement it causes.
CHECKS: tuple[type[Check], ...] = (SensorLinkCheck, ImuCheck, MocapCheck, GpsCheck, BaroCheck, MagCheck,
                                   AccelBiasCheck, EstimatorCheck, BatteryCheck, OriginCheck, JointEncoderCheck,
                                   ServoCheck, MotorCheck)


class HealthChecks:
    """The registry: every check of CHECKS, run in order; the last report is kept."""

    def __init__(self, params, failures=None, checks: tuple[type[Check], ...] = CHECKS):
        self.checks = [cls(params, failures) for cls in checks]
        self.report = Report()
        self._run_key: tuple | None = None

    def run(self, ctx: Context, position_invalid: Callable[[int], str | None] | None = None) -> Report:
        key = (ctx.now_us, ctx.armed, ctx.landed)
        if key == self._run_key:  # several readers in one cycle
            return self.report
        ctx.commander_position_invalid = position_invalid(ctx.now_us) if position_invalid is not None else None
        report = Report()
        for check in self.checks:
            check.run(ctx, report)
        self.report = report
        self._run_key = key
        return report
