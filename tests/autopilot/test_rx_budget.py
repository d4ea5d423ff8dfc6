"""The autopilot process's ground receive budget (autopilot/main.py RxBudget): what a flood may cost."""

from __future__ import annotations

from autopilot.main import RxBudget


def test_the_budget_stops_reading_when_it_is_spent_and_starts_saved_up():
    b = RxBudget(share=0.0, burst_s=0.01)  # no refill: only the burst
    assert b.left()
    b.spend(0.004)
    b.refill()
    assert b.left()
    b.spend(0.007)
    b.refill()
    assert not b.left() and b.throttled == 1


def test_the_budget_refills_at_its_share_of_the_wall_clock_up_to_the_burst():
    b = RxBudget(share=1.0, burst_s=0.01)  # a whole core: it is never exhausted for long
    b.spend(1.0)
    assert not b.left()
    b._last -= 2.0  # two seconds later (the clock moved, not the test)
    b.refill()
    assert b.left() and b.tokens_s == 0.01  # capped at the burst


def test_reading_is_charged_in_cpu_time_so_being_preempted_does_not_empty_the_budget():
    """Time the reader spends off the CPU (here asleep, as when another process has the core)
    costs nothing; time it computes does."""
    import time

    b = RxBudget(share=0.0, burst_s=0.01)
    b.charge(time.sleep, 0.05)  # five times the whole budget of wall time, but no CPU
    assert b.left() and b.tokens_s > 0.005

    def busy(seconds):
        end = time.thread_time() + seconds
        while time.thread_time() < end:
            pass

    b.charge(busy, 0.02)
    assert not b.left()


def test_a_ground_receive_share_outside_0_to_1_is_refused_with_one_line(capsys):
    from autopilot.main import main

    for bad in ("0", "1.5", "nan", "-0.1"):
        assert main(["--ground-rx-share", bad, "--duration", "1"]) == 2
        assert "--ground-rx-share must be within 0..1" in capsys.readouterr().err
