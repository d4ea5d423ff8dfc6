"""Which measurements the estimator fuses: PX4 EKF2's per-source control logic, one stream at a time.

`SourceControl` is the bookkeeping of one aid source (motion-capture position or attitude, GPS
position or velocity, barometric height, gravity + magnetometer): whether it is being fused (EKF2's
`control_status` flag), the innovation gate, the timeouts and when a reset is allowed. Pure: every
call takes the estimator's time, nothing here touches the filter. The estimator computes the
innovation of each sample first and asks `decide()` what to do with it:

- "fuse": the test ratio (innovation^2 / (gate^2 S), PX4's) is at most 1: the sample is applied. A
  source that was not being fused starts without a reset when its first sample passes (EKF2's
  "start fusing without a reset if possible").
- "reject": outside the gate (a jump, an outlier, garbage): the filter is not touched. A source that
  keeps being rejected for `fail_us` (EKF2: `no_aid_timeout_max` 1 s for external vision,
  `reset_timeout_max` 7 s for GNSS, `hgt_fusion_timeout_max` 5 s for height) stops being fused
  ("fusion failing") unless a reset is allowed.
- "reset": the state is reset onto the measurement. Only on a consistent new source: the rejected
  samples of the last `fail_us` must agree with each other (each innovation within the gate of the
  one before, measured against twice the measurement noise plus the state's variance). A source
  that merely jumped once and then runs on consistently (a re-calibrated motion capture, a GPS
  that changed its solution) is taken after `fail_us`; garbage, whose samples disagree among
  themselves, never is. External vision allows at most `resets_in_air` resets in the air, as EKF2
  (`_nb_ev_pos_reset_available` = 5). `reset_kind` says which it was: "jump" when the innovation
  stayed where it jumped to (the source moved: the controllers move their setpoints with the
  estimate, as PX4's), "drift" when it kept growing (the prediction ran away from a source that
  agrees with itself: an IMU fault, or a velocity left wrong by one; the source is right about
  where the vehicle is, and the setpoints stay). `reset_rate` is how fast the innovation grew over
  the window: after a "drift" it is the velocity error of the prediction, which the estimator takes
  out of its velocity with the position (a position-only reset kept the stale velocity, so the
  prediction ran away again within the next second, forever).
- A source that sends nothing for `timeout_us` stops being fused (EKF2: twice EV_MAX_INTERVAL for
  vision, GNSS_MAX_INTERVAL for GNSS, twice BARO_MAX_INTERVAL for the barometer).

`problem` says why a source is not being fused ("no data for 0.6 s", "innovation rejected for 1.2 s
(test ratio 3.1e+04)", "inconsistent samples"), for the health flags and the STATUSTEXTs.
"""

from __future__ import annotations

import math

EV_TIMEOUT_US = 400_000  # 2 * EKF2's EV_MAX_INTERVAL
GNSS_TIMEOUT_US = 1_000_000  # 2 * GNSS_MAX_INTERVAL (EKF2: intermittent beyond it)
BARO_TIMEOUT_US = 400_000  # 2 * BARO_MAX_INTERVAL
MAG_TIMEOUT_US = 500_000
EV_FAIL_US = 1_000_000  # no_aid_timeout_max
GNSS_FAIL_US = 7_000_000  # reset_timeout_max
HGT_FAIL_US = 5_000_000  # hgt_fusion_timeout_max
ATT_FAIL_US = 1_000_000
EV_RESETS_IN_AIR = 5


class SourceControl:
    __slots__ = ("name", "gate_sd", "timeout_us", "fail_us", "resets_in_air", "active", "time_us", "last_fuse_us",
                 "rejected", "ratio", "resets", "resets_left", "_window_us", "_prev", "stop_reason", "reset_kind",
                 "_first", "reset_us", "reset_rate")

    def __init__(self, name: str, gate_sd: float, timeout_us: int, fail_us: int, resets_in_air: int | None = None):
        self.name = name
        self.gate_sd = max(gate_sd, 1.0)  # EKF2: math::max(gate, 1)
        self.timeout_us = timeout_us
        self.fail_us = fail_us
        self.resets_in_air = resets_in_air
        self.active = False  # being fused (EKF2's control_status flag)
        self.time_us: int | None = None  # last sample
        self.last_fuse_us: int | None = None
        self.rejected = False  # the last sample was rejected
        self.ratio = 0.0  # the last sample's test ratio
        self.resets = 0
        self.resets_left = resets_in_air
        self._window_us: int | None = None  # first of the current run of mutually consistent rejected samples
        self._prev: tuple | None = None  # (innovation, variance) of the previous rejected sample
        self._first: tuple | None = None  # (innovation, variance) of the first sample of the window
        self.reset_kind = ""
        self.reset_us: int | None = None  # the last reset
        self.reset_rate: tuple[float, ...] = ()  # how fast the innovation grew over the window (per axis, per s)
        self.stop_reason = ""

    def start_active(self, now_us: int) -> None:
        """The source initialised the state (the estimator's first alignment on it)."""
        self.active = True
        self.time_us = self.last_fuse_us = now_us
        self._clear()

    def _clear(self) -> None:
        self._window_us = None
        self._prev = self._first = None
        self.rejected = False

    def stop(self, reason: str) -> None:
        if self.active:
            self.active = False
            self.stop_reason = reason
        self._clear()

    def poll(self, now_us: int) -> None:
        """Stop fusing a source that sends nothing (its timeout)."""
        if self.time_us is not None and now_us - self.time_us > self.timeout_us and (self.active or self._prev):
            self.stop(f"no data for {(now_us - self.time_us) * 1e-6:.1f} s")

    def decide(self, now_us: int, innovation, innovation_var, obs_var, reset_allowed: bool = True,
               in_air: bool = False) -> str:
        """"fuse", "reject" or "reset" for a sample with this innovation (per axis), innovation
        variance S and observation variance R (per axis)."""
        g2 = self.gate_sd * self.gate_sd
        ratio = 0.0
        for y, s in zip(innovation, innovation_var):
            r = (y * y) / (g2 * s) if s > 0 else math.inf
            if not r <= ratio:  # also NaN
                ratio = r
        self.ratio = ratio
        self.time_us = now_us
        if ratio <= 1.0:
            if not self.active:
                self.active = True
                self.stop_reason = ""
            self.last_fuse_us = now_us
            self._clear()
            return "fuse"
        self.rejected = True
        # Is this rejected sample consistent with the one before (the same offset, moving as predicted)?
        prev = self._prev
        consistent = prev is not None and self._agree(innovation, innovation_var, obs_var, prev, g2)
        self._prev = (tuple(innovation), tuple(innovation_var))
        if not consistent:
            self._window_us = now_us  # a new run of consistent samples starts here
            self._first = self._prev
        failing = not self.active or self.last_fuse_us is None or now_us - self.last_fuse_us >= self.fail_us
        if failing and reset_allowed and now_us - self._window_us >= self.fail_us:
            budget = not in_air or self.resets_left is None or self.resets_left > 0
            if budget:
                if in_air and self.resets_left is not None:
                    self.resets_left -= 1
                self.active = True
                self.stop_reason = ""
                self.last_fuse_us = now_us
                self.resets += 1
                self.reset_kind = "jump" if self._agree(innovation, innovation_var, obs_var, self._first, g2) \
                    else "drift"
                span_s = (now_us - self._window_us) * 1e-6
                self.reset_rate = tuple((y - y0) / span_s for y, y0 in zip(innovation, self._first[0])) \
                    if span_s > 0 else tuple(0.0 for _ in innovation)
                self.reset_us = now_us
                self._clear()
                return "reset"
        if self.active and failing:  # stop, but keep judging the samples' consistency for a reset
            self.active = False
            self.stop_reason = f"fusion failing: innovation rejected for {self.rejected_for_s(now_us):.1f} s"
        return "reject"

    @staticmethod
    def _agree(innovation, innovation_var, obs_var, other, g2: float) -> bool:
        """The innovation is within the gate of `other` (innovation, variance): against twice the
        observation noise plus both states' variances."""
        for y, s, r, yp, sp in zip(innovation, innovation_var, obs_var, other[0], other[1]):
            d = y - yp
            if not d * d <= g2 * (2.0 * r + max(s - r, 0.0) + max(sp - r, 0.0)):
                return False
        return True

    def landed(self) -> None:
        """On the ground the in-air reset budget is restored (EKF2 counts resets in the air only)."""
        self.resets_left = self.resets_in_air

    def rejected_for_s(self, now_us: int) -> float:
        return (now_us - self.last_fuse_us) * 1e-6 if self.last_fuse_us is not None else math.inf

    @property
    def problem(self) -> str | None:
        """Why this source is not being fused (None while it is)."""
        if self.active and not self.rejected:
            return None
        if not self.active and self.stop_reason:
            return self.stop_reason
        if self.rejected:
            return f"innovation rejected (test ratio {self.ratio:.3g})"
        return "not started"
