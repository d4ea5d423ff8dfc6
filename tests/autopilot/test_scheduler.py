"""Behaviour of the scheduler: declared loop periods run on the sensor clock.

Pinned (autopilot/scheduler.py docstring): each loop runs at its declared rate when ticked by the
500 Hz sensor clock; loops due in the same tick run in declaration order; dt is the time since the
loop's previous run (the period in steady state); after a clock gap each loop runs once (no
catch-up burst) and is rescheduled from then; the schedule is anchored to due times (sensor jitter
below half a step does not change the rates); non-positive periods are rejected.
"""

from __future__ import annotations

import random

import pytest

from autopilot.params import ParamStore
from autopilot.scheduler import Loop, Scheduler, period_us

P = ParamStore("paper")
# Declaration order of autopilot.core.FlightCore: estimator -> CLIK -> position -> attitude -> joints.
LOOPS = (("estimator", "SCH_EST_HZ"), ("clik", "SCH_CLIK_HZ"), ("position", "SCH_POS_HZ"),
         ("attitude", "SCH_ATT_HZ"), ("joint", "SCH_JNT_HZ"))
TICK_US = 2000  # 500 Hz sensor samples


class Recorder:
    def __init__(self) -> None:
        self.calls: list[tuple[str, int, float]] = []

    def loop(self, name: str, rate_hz: float) -> Loop:
        return Loop(name, period_us(rate_hz), lambda now_us, dt_s: self.calls.append((name, now_us, dt_s)))

    def of(self, name: str) -> list[tuple[int, float]]:
        return [(t, dt) for n, t, dt in self.calls if n == name]


def default_scheduler() -> tuple[Scheduler, Recorder]:
    rec = Recorder()
    return Scheduler([rec.loop(name, P[param]) for name, param in LOOPS]), rec


def test_period_us_from_rate():
    """period_us rounds 1e6 / rate to whole microseconds."""
    assert period_us(500) == 2000
    assert period_us(250) == 4000
    assert period_us(50) == 20000
    assert period_us(3) == 333333


def test_default_rates_over_one_second():
    """At 500 Hz ticks each loop runs at its SCH_* rate: joint 500, attitude 250, estimator 250, CLIK/position 50."""
    # Given the default loops ticked by the 500 Hz sensor clock
    sched, rec = default_scheduler()
    # When one second of ticks runs (t = 0 .. 998 ms)
    for k in range(500):
        sched.tick(k * TICK_US)
    # Then each loop ran at its declared rate
    runs = {lp.name: lp.runs for lp in sched.loops}
    assert runs == {"joint": 500, "attitude": 250, "estimator": 250, "clik": 50, "position": 50}
    assert {lp.name: lp.rate_hz for lp in sched.loops} == pytest.approx(
        {"joint": 500.0, "attitude": 250.0, "estimator": 250.0, "clik": 50.0, "position": 50.0})


def test_dt_equals_period_in_steady_state():
    """dt handed to a loop is the time since its previous run: its period at a steady clock."""
    sched, rec = default_scheduler()
    for k in range(500):
        sched.tick(k * TICK_US)
    for lp in sched.loops:
        dts = [dt for _, dt in rec.of(lp.name)]
        assert dts == pytest.approx([lp.period_us * 1e-6] * len(dts)), lp.name
        times = [t for t, _ in rec.of(lp.name)]
        assert all(b - a == lp.period_us for a, b in zip(times, times[1:])), lp.name


def test_loops_run_in_declaration_order_within_a_tick():
    """Within one tick the due loops run in declaration order (estimator first, joints last)."""
    sched, rec = default_scheduler()
    for k in range(100):
        sched.tick(k * TICK_US)
    by_tick: dict[int, list[str]] = {}
    for name, t, _ in rec.calls:
        by_tick.setdefault(t, []).append(name)
    order = [name for name, _ in LOOPS]
    assert by_tick[0] == order  # everything is due at start-up
    for t, names in by_tick.items():
        assert names == [n for n in order if n in names], t


def test_clock_gap_runs_each_loop_once_and_resumes():
    """A 100 ms clock gap (stalled link) runs each loop once, with dt = the gap, then the rates resume."""
    # Given a scheduler that has run steadily for 1 s
    sched, rec = default_scheduler()
    for k in range(500):
        sched.tick(k * TICK_US)
    before = {lp.name: lp.runs for lp in sched.loops}
    last = {lp.name: rec.of(lp.name)[-1][0] for lp in sched.loops}
    # When the next sample arrives 100 ms late
    t_gap = 998_000 + 100_000
    sched.tick(t_gap)
    # Then every loop ran exactly once (no burst of catch-up iterations), with dt = time since its last run
    for lp in sched.loops:
        assert lp.runs == before[lp.name] + 1, lp.name
        t, dt = rec.of(lp.name)[-1]
        assert t == t_gap
        assert dt == pytest.approx((t_gap - last[lp.name]) * 1e-6)
        assert dt > 0.09
    # And the ticks that follow run at the declared rates again, rescheduled from the gap
    after = {lp.name: lp.runs for lp in sched.loops}
    for k in range(1, 501):
        sched.tick(t_gap + k * TICK_US)
    for lp in sched.loops:
        assert lp.runs - after[lp.name] == pytest.approx(lp.rate_hz, abs=1), lp.name
        dts = [dt for _, dt in rec.of(lp.name)[-10:]]
        assert dts == pytest.approx([lp.period_us * 1e-6] * 10), lp.name


def test_sensor_jitter_does_not_change_rates():
    """The schedule is anchored to due times: timestamps jittered by up to +-0.4 ms keep the rates."""
    rng = random.Random(5)
    sched, _ = default_scheduler()
    for lp in sched.loops:
        if lp.name == "joint":
            lp.period_us = 4000  # a loop slower than the sensor so that jitter can make it late
    for k in range(1, 2501):  # 5 s
        sched.tick(k * TICK_US + rng.randint(-400, 400))
    runs = {lp.name: lp.runs for lp in sched.loops}
    assert runs["attitude"] == pytest.approx(1250, abs=1)
    assert runs["estimator"] == pytest.approx(1250, abs=1)
    assert runs["clik"] == pytest.approx(250, abs=1)
    assert runs["position"] == pytest.approx(250, abs=1)


@pytest.mark.parametrize("period", [0, -2000])
def test_non_positive_period_is_rejected(period):
    """A loop with period <= 0 is refused when the scheduler is built."""
    with pytest.raises(ValueError):
        Scheduler([Loop("ok", 2000, lambda t, dt: None), Loop("bad", period, lambda t, dt: None)])


def test_reset_restarts_the_schedule():
    """reset() clears run counts and due times: the next tick runs every loop again."""
    sched, rec = default_scheduler()
    for k in range(10):
        sched.tick(k * TICK_US)
    sched.reset()
    assert all(lp.runs == 0 and lp.next_due_us is None for lp in sched.loops)
    sched.tick(10 * TICK_US)
    assert all(lp.runs == 1 for lp in sched.loops)
    # The first run after a reset is handed one period as dt
    for lp in sched.loops:
        assert rec.of(lp.name)[-1][1] == pytest.approx(lp.period_us * 1e-6)


def test_first_run_dt_is_one_period():
    """On the very first run a loop gets its period as dt (no division by an undefined interval)."""
    sched, rec = default_scheduler()
    sched.tick(123_456)
    for lp in sched.loops:
        assert rec.of(lp.name)[0] == (123_456, pytest.approx(lp.period_us * 1e-6))
