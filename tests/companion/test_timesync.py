"""TIMESYNC offset estimation (companion.timesync) with fake clocks and link delays."""

from __future__ import annotations

import random

import pytest
from mavlink_dialect import mavlink as M

from companion.timesync import TimeSync

OFFSET_US = 5_000_000  # local minus remote


def exchange(ts: TimeSync, local_us: int, up_us: int, down_us: int):
    req = ts.request(local_us)
    remote_at = local_us + up_us - OFFSET_US
    reply = M.MAVLink_timesync_message(tc1=remote_at * 1000, ts1=req.ts1)
    ts.handle(reply, local_us + up_us + down_us)


def test_answers_requests_with_its_own_clock():
    ts = TimeSync()
    reply = ts.handle(M.MAVLink_timesync_message(tc1=0, ts1=123), 777)
    assert reply.tc1 == 777_000 and reply.ts1 == 123


def test_symmetric_delay_cancels_and_the_estimate_converges():
    ts = TimeSync()
    rng = random.Random(1)
    t = 10_000_000
    for _ in range(600):
        d = 20_000 + rng.randint(-300, 300)
        exchange(ts, t, d, d)
        t += 100_000
    assert ts.converged
    assert ts.offset_us == pytest.approx(OFFSET_US, abs=300)
    assert ts.remote_to_local_us(1_000_000) == pytest.approx(6_000_000, abs=300)
    assert ts.rejected == 0, "a steady 40 ms round trip is usable (PX4 would drop every sample)"


def test_a_sample_delayed_on_one_leg_is_rejected():
    ts = TimeSync()
    t = 0
    for _ in range(50):
        exchange(ts, t, 2_000, 2_000)
        t += 100_000
    before = ts.offset_us
    exchange(ts, t, 2_000, 40_000)  # 40 ms late on the way back: biased by 19 ms
    assert ts.rejected == 1 and ts.offset_us == pytest.approx(before, abs=50)


def test_a_time_jump_on_the_other_side_resets_the_filter():
    global OFFSET_US
    ts = TimeSync()
    t = 0
    for _ in range(550):
        exchange(ts, t, 1_000, 1_000)
        t += 100_000
    assert ts.converged
    saved = OFFSET_US
    try:
        OFFSET_US = saved + 3_000_000  # the flight controller rebooted
        for _ in range(12):
            exchange(ts, t, 1_000, 1_000)
            t += 100_000
        assert not ts.converged and ts.offset_us == pytest.approx(OFFSET_US, abs=100)
    finally:
        OFFSET_US = saved
