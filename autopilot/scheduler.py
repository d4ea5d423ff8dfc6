"""The scheduler: declared loop periods, run on the sensor clock.

Each loop declares its period (from the SCH_* rate parameters). `tick(now_us)` is called once per
primary IMU sample; a loop runs when its next due time has come, in declaration order (estimator
first, actuators last), and is handed the time since its previous run. If the clock jumps by
more than a period (a stalled link), a loop runs once and is rescheduled from now: it never runs
a burst of catch-up iterations.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

LoopFn = Callable[[int, float], None]


@dataclass(slots=True)
class Loop:
    name: str
    period_us: int
    fn: LoopFn
    next_due_us: int | None = None
    last_run_us: int | None = None
    runs: int = 0

    @property
    def rate_hz(self) -> float:
        return 1e6 / self.period_us


class Scheduler:
    def __init__(self, loops: list[Loop]):
        for lp in loops:
            if lp.period_us <= 0:
                raise ValueError(f"loop {lp.name}: period must be positive")
        self.loops = loops

    def tick(self, now_us: int) -> None:
        for lp in self.loops:
            due = lp.next_due_us
            if due is not None and now_us < due:
                continue
            period = lp.period_us
            last = lp.last_run_us
            lp.fn(now_us, period * 1e-6 if last is None else (now_us - last) * 1e-6)
            lp.last_run_us = now_us
            lp.runs += 1
            nxt = (now_us if due is None else due) + period
            # Tolerate up to half a sensor step of jitter; resync after a gap.
            lp.next_due_us = nxt if nxt > now_us else now_us + period

    def reset(self) -> None:
        for lp in self.loops:
            lp.next_due_us = lp.last_run_us = None
            lp.runs = 0


def period_us(rate_hz: float) -> int:
    return int(round(1e6 / rate_hz))
