"""Clock offset to the flight controller from MAVLink TIMESYNC, as PX4 and MAVSDK estimate it. Sans-IO.

    ts = TimeSync()
    msg = ts.request(now_us)                 TIMESYNC(tc1=0, ts1=now ns) to send (every TIMESYNC_PERIOD_US)
    reply = ts.handle(msg, now_us)           a request from the other side is answered (tc1 = our now);
                                             a reply to ours updates the estimate
    ts.remote_to_local_us(t), ts.local_to_remote_us(t), ts.offset_us, ts.converged, ts.rtt_us

The sample: offset = ((ts1 + now) - 2 tc1) / 2 in ns, local minus remote at the midpoint of the
round trip, so a symmetric link delay cancels. The filter is PX4's (src/lib/timesync): double
exponential smoothing of offset and skew whose gains go from 0.05 to 0.003 over the first 500
samples (sigmoid schedule), a sample more than 100 ms from a converged estimate is rejected, and
more than 10 such in a row reset the filter (a time jump on the other side).

Decision (differs from PX4 and MAVSDK, which drop every sample whose round trip exceeds 10 ms): the
round-trip gate is max(10 ms, 1.5 x the lowest round trip of the last 32 samples), so a slow but
steady link (a radio, 20 ms each way) still synchronises, while a sample delayed on one leg only
(asymmetric: biased by half its excess) is still rejected.
"""

from __future__ import annotations

import math
from collections import deque

from mavlink_dialect import mavlink

TIMESYNC_PERIOD_US = 100_000  # PX4 streams TIMESYNC at 10 Hz on onboard links
ALPHA_INITIAL, BETA_INITIAL = 0.05, 0.05
ALPHA_FINAL, BETA_FINAL = 0.003, 0.003
CONVERGENCE_WINDOW = 500
MAX_RTT_US = 10_000
MAX_DEVIATION_US = 100_000
MAX_CONSECUTIVE_HIGH_DEVIATION = 10
RTT_WINDOW = 32
RTT_FACTOR = 1.5


class TimeSync:
    def __init__(self) -> None:
        self.reset()
        self._rtts: deque[int] = deque(maxlen=RTT_WINDOW)
        self.rtt_us: int | None = None
        self.samples = 0
        self.rejected = 0

    def reset(self) -> None:
        self._sequence = 0
        self._offset = 0.0
        self._skew = 0.0
        self._alpha, self._beta = ALPHA_INITIAL, BETA_INITIAL
        self._high_deviation = 0

    @property
    def converged(self) -> bool:
        return self._sequence >= CONVERGENCE_WINDOW

    @property
    def valid(self) -> bool:
        return self._sequence > 0

    @property
    def offset_us(self) -> float:
        """Local minus remote clock."""
        return self._offset

    def remote_to_local_us(self, t_remote_us: float) -> float:
        return t_remote_us + self._offset

    def local_to_remote_us(self, t_local_us: float) -> float:
        return t_local_us - self._offset

    def request(self, now_us: int):
        return mavlink.MAVLink_timesync_message(tc1=0, ts1=int(now_us) * 1000)

    def handle(self, msg, now_us: int):
        """A TIMESYNC from the other side: the reply to send for a request, else None."""
        if msg.tc1 == 0:
            return mavlink.MAVLink_timesync_message(tc1=int(now_us) * 1000, ts1=msg.ts1)
        if msg.ts1 <= 0:
            return None
        rtt = now_us - msg.ts1 // 1000
        if rtt < 0:
            return None  # not one of ours (or a clock that went back): no information
        self.rtt_us = rtt
        self._rtts.append(rtt)
        gate = max(MAX_RTT_US, RTT_FACTOR * min(self._rtts))
        if rtt > gate:
            self.rejected += 1
            return None
        self.samples += 1
        self._update((msg.ts1 + now_us * 1000 - 2 * msg.tc1) / 2000.0)
        return None

    def _update(self, offset_us: float) -> None:
        deviation = abs(self._offset - offset_us)
        if self.converged and deviation > MAX_DEVIATION_US:
            self._high_deviation += 1
            if self._high_deviation > MAX_CONSECUTIVE_HIGH_DEVIATION:
                self.reset()
            return
        if not self.converged:
            progress = self._sequence / CONVERGENCE_WINDOW
            p = 1.0 - math.exp(0.5 * (1.0 - 1.0 / (1.0 - progress)))
            self._alpha = p * ALPHA_FINAL + (1.0 - p) * ALPHA_INITIAL
            self._beta = p * BETA_FINAL + (1.0 - p) * BETA_INITIAL
        else:
            self._alpha, self._beta = ALPHA_FINAL, BETA_FINAL
        prev = self._offset
        if self._sequence == 0:
            self._offset = offset_us
        else:
            self._offset = self._alpha * offset_us + (1.0 - self._alpha) * (self._offset + self._skew)
            self._skew = self._beta * (self._offset - prev) + (1.0 - self._beta) * self._skew
        self._sequence += 1
        self._high_deviation = 0
