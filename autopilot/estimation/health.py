"""Sensor and estimator health: what the vehicle honestly knows about its inputs and its estimate.

Two pieces, both pure bookkeeping (no clock: every call takes the sensor-clock time):

- `SensorMonitor`, one per input stream (IMU, magnetometer, barometer, GPS, motion capture,
  joints): when it was last seen, its last value, and PX4's DataValidator checks: a timeout and
  "stale" data (the same value `STALE_COUNT` times in a row, as a stuck sensor produces; only for
  the noisy inertial and air-data sensors, as PX4 applies it).
- `EstimatorHealth`, the estimator's snapshot (EKF2's estimator_status + estimator_status_flags +
  estimator_aid_src_* in one object): alignment and validity flags, accuracies from the
  covariance, and one `AidSource` per fused measurement stream with its last innovation, the
  innovation variance and the test ratio against its gate.

Interface for innovation gating, health checks and failover (the next change builds on it):
`Estimator.health(now_us)` returns an `EstimatorHealth`; each `AidSource.test_ratio` is
innovation^2 / (gate^2 * innovation variance), the largest over the source's axes, so a ratio above
1 is outside the gate (PX4's definition); `AidSource.fused` says whether the last sample was used.
The estimator computes every innovation before it corrects (`Estimator._fuse_*`), so a gate can
decide there whether to apply it; today every sample is fused.
"""

from __future__ import annotations

import math
from typing import NamedTuple

# PX4's DataValidator: VALUE_EQUAL_COUNT_DEFAULT identical samples in a row make a stream stale.
STALE_COUNT = 100
# How long without a sample before a stream is unhealthy (PX4: sensors time out after a few
# missed samples; GPS after EKF2's 0.5 s; external vision after EKF2_EV_DELAY-scale 0.5 s).
TIMEOUT_US = {"imu": 100_000, "mag": 500_000, "baro": 500_000, "gps": 500_000, "mocap": 500_000,
              "joints": 100_000}
# EKF2_NOAID_TOUT's default (the estimator reads EST_NOAID_TOUT): dead reckoning without any
# position aid for longer than this makes the position estimate invalid.
NO_AID_TIMEOUT_US = 5_000_000

# Why there is no position estimate, per EST_AID (0 motion capture, 1 GPS + baro + mag), and what
# to do about it; the texts name the MAVLink messages that carry each aid.
MISSING_AID = {
    0: "no motion capture (ODOMETRY) received: use --aid gps or send ODOMETRY",
    1: "no GPS fix (HIL_GPS, fix type 3) received: use --aid mocap or send HIL_GPS",
}
MISSING_IMU = "no IMU data (HIL_SENSOR with accel and gyro) received"
MISSING_BARO = "no barometer (HIL_SENSOR abs_pressure) received: GPS aiding needs it"
MISSING_MAG = "no magnetometer (HIL_SENSOR mag) received: GPS aiding needs it"


class SensorMonitor:
    """One input stream: arrival times, last value, and the timeout / stale / finite checks."""

    __slots__ = ("name", "timeout_us", "check_stale", "time_us", "prev_us", "value", "samples", "equal",
                 "rejected", "rejected_us", "reject_reason")

    def __init__(self, name: str, check_stale: bool = False):
        self.name = name
        self.timeout_us = TIMEOUT_US[name]
        self.check_stale = check_stale
        self.time_us: int | None = None
        self.prev_us: int | None = None  # the sample before (its interval is the sampling period)
        self.value: tuple | None = None
        self.samples = 0
        self.equal = 0
        self.rejected = 0  # samples dropped at the boundary (`autopilot.mavlink.hil_checks`)
        self.rejected_us: int | None = None
        self.reject_reason = ""

    def reject(self, time_us: int, reason: str) -> None:
        """A sample of this stream failed the boundary checks: the stream is unhealthy for a timeout."""
        self.rejected += 1
        self.rejected_us = time_us
        self.reject_reason = reason

    def update(self, time_us: int, value: tuple) -> None:
        if self.check_stale:
            self.equal = self.equal + 1 if value == self.value else 0
        self.prev_us = self.time_us
        self.time_us = time_us
        self.value = value
        self.samples += 1

    @property
    def present(self) -> bool:
        return self.samples > 0

    def problem(self, now_us: int) -> str | None:
        """Why the stream is unhealthy now (None if it is healthy)."""
        if self.rejected_us is not None and 0 <= now_us - self.rejected_us <= self.timeout_us:
            return f"bad data ({self.reject_reason})"
        if not self.samples:
            return "never received"
        age = now_us - self.time_us
        if age > self.timeout_us:
            return f"no data for {age * 1e-6:.1f} s"
        if self.check_stale and self.equal >= STALE_COUNT:
            return f"stale (the same value {self.equal + 1} times)"
        if not _finite(self.value):
            return "not finite"
        return None

    def healthy(self, now_us: int) -> bool:
        return self.problem(now_us) is None


def _finite(v) -> bool:
    for x in v:
        if isinstance(x, tuple):
            if not _finite(x):
                return False
        elif not math.isfinite(x):
            return False
    return True


class SensorMonitors:
    """The vehicle's input streams, fed by the flight core's on_* calls."""

    __slots__ = ("imu", "mag", "baro", "gps", "mocap", "joints")

    def __init__(self) -> None:
        self.imu = SensorMonitor("imu", check_stale=True)  # value: (accel_frd_m_s2, gyro_frd_rad_s)
        self.mag = SensorMonitor("mag", check_stale=True)  # value: mag_frd_gauss
        self.baro = SensorMonitor("baro", check_stale=True)  # value: (pressure_hpa, temperature_degc)
        self.gps = SensorMonitor("gps")  # value: (lat_deg, lon_deg, alt_msl_m, vel_ned_m_s)
        self.mocap = SensorMonitor("mocap")  # value: (pos_ned_m, q_wxyz)
        self.joints = SensorMonitor("joints")  # value: (q_rad, qdot_rad_s)

    def all(self) -> tuple[SensorMonitor, ...]:
        return (self.imu, self.mag, self.baro, self.gps, self.mocap, self.joints)


class AidSource(NamedTuple):
    """One fused measurement stream, as EKF2's estimator_aid_source topics."""

    name: str  # "ev_pos", "ev_att", "gnss_pos", "gnss_vel", "baro_hgt", "grav_mag"
    time_us: int  # sensor time of the last sample
    innovation: tuple[float, ...]  # measurement - prediction, per axis (m, m/s or rad)
    innovation_variance: tuple[float, ...]  # its predicted variance, per axis
    gate_sd: float  # the gate, in standard deviations
    test_ratio: float  # max over axes of innovation^2 / (gate^2 variance): > 1 is outside the gate
    fused: bool  # the last sample was applied


class EstimatorHealth(NamedTuple):
    """The estimator's state of health at `time_us` (PX4's estimator_status + _flags)."""

    time_us: int
    aid: str  # configured position aid: "mocap" or "gps"
    tilt_aligned: bool
    yaw_aligned: bool
    attitude_valid: bool
    velocity_valid: bool
    position_valid: bool  # local position aided within EST_NOAID_TOUT
    height_valid: bool
    dead_reckoning: bool  # initialised but no position aid fused for a while
    pos_horiz_accuracy_m: float  # 1-sigma, from the covariance (NaN before alignment)
    pos_vert_accuracy_m: float
    vel_accuracy_m_s: float
    pos_var_ned_m2: tuple[float, float, float]  # the covariance's diagonal (NaN before alignment)
    vel_var_ned_m2_s2: tuple[float, float, float]
    att_var_rad2: tuple[float, float, float]  # attitude error angle, body axes
    sources: tuple[AidSource, ...]
    problem: str | None  # why there is no valid position estimate (None when there is one)
    # The aiding as EKF2's estimator_status_flags tell it (`autopilot.estimation.aiding`):
    aiding: tuple[str, ...] = ()  # the sources being fused now (cs_ev_pos, cs_gnss_pos, ...)
    failing: tuple[str, ...] = ()  # "ev_pos: innovation rejected (test ratio 3.1e+04)", "gnss_pos: no data ..."
    rejected: tuple[str, ...] = ()  # sources whose last sample failed the gate (reject_hor_pos, ...)
    resets: tuple[tuple[str, int], ...] = ()  # (source, sensor time of its last reset onto a measurement)
    pos_reset_counter: int = 0  # resets of the position onto a measurement (EKF2's reset_count_pos_ne)
    quat_reset_counter: int = 0

    def source(self, name: str) -> AidSource | None:
        for s in self.sources:
            if s.name == name:
                return s
        return None

    def ratio(self, *names: str) -> float:
        """The largest test ratio among the named sources that have been fused (0 if none)."""
        r = [s.test_ratio for s in self.sources if s.name in names]
        return max(r) if r else 0.0

    def fusing(self, name: str, now_us: int, within_us: int = 500_000) -> bool:
        s = self.source(name)
        return s is not None and s.fused and now_us - s.time_us <= within_us


def innovation_test_ratio(innovation: tuple[float, ...], variance: tuple[float, ...], gate_sd: float) -> float:
    """PX4's innovation test ratio: max_i innov_i^2 / (gate^2 S_i)."""
    g2 = gate_sd * gate_sd
    return max((y * y) / (g2 * s) if s > 0 else math.inf for y, s in zip(innovation, variance))
