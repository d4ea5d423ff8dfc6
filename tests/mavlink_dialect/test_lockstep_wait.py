"""The lockstep wait policy (mavlink_dialect/lockstep.py): when each end of the simulator link
spins for the other's message and when it blocks."""

from __future__ import annotations

import pytest

from mavlink_dialect.lockstep import MAX_BACKOFF_WAITS, WaitPolicy, resolve_wait_policy


def test_block_never_spins_and_spin_always_does():
    block, spin = WaitPolicy("block", 200e-6), WaitPolicy("spin", 200e-6)
    for _ in range(50):
        assert block.window_s() == 0.0
        assert spin.window_s() == 200e-6
        spin.spun(False)  # a failed spin does not change `spin`
    assert block.blocked == 50 and spin.spins_failed == 50


def test_adaptive_spins_while_spinning_catches_the_message():
    w = WaitPolicy("adaptive", 200e-6)
    for _ in range(100):
        assert w.window_s() == 200e-6
        w.spun(True)
    assert w.spins_ok == 100 and w.blocked == 0


def test_adaptive_backs_off_doubling_after_failed_spins_then_probes_again():
    """Contended CPUs: each failed window blocks the next 1, 2, 4, ... 256 waits, then one probe."""
    w = WaitPolicy("adaptive", 200e-6)
    pattern = []
    for _ in range(2000):
        win = w.window_s()
        pattern.append(win > 0)
        if win > 0:
            w.spun(False)
    spins = [i for i, s in enumerate(pattern) if s]
    gaps = [b - a - 1 for a, b in zip(spins, spins[1:])]
    assert gaps[:9] == [1, 2, 4, 8, 16, 32, 64, 128, 256]
    assert all(g == MAX_BACKOFF_WAITS for g in gaps[9:])
    assert w.spins_failed == len(spins) and w.blocked == 2000 - len(spins)


def test_adaptive_returns_to_spinning_when_a_probe_succeeds():
    w = WaitPolicy("adaptive", 200e-6)
    for _ in range(3):  # three failures: back-off 1, 2, then 4 waits blocked
        while w.window_s() == 0.0:
            pass
        w.spun(False)
    while w.window_s() == 0.0:
        pass
    w.spun(True)  # the probe caught the message: spin from now on
    assert all(w.window_s() > 0 and (w.spun(True) is None) for _ in range(10))


def test_auto_blocks_on_one_cpu_and_adapts_on_several():
    """Pinned to one CPU (the peer on the same CPU) a spin holds the CPU the reply needs: block."""
    assert resolve_wait_policy("auto", 1) == "block"
    assert resolve_wait_policy("auto", 2) == "adaptive"
    assert [resolve_wait_policy(m, 1) for m in ("adaptive", "spin", "block")] == ["adaptive", "spin", "block"]
    with pytest.raises(ValueError):
        resolve_wait_policy("sometimes", 2)


@pytest.mark.parametrize("mode, spin", [("sometimes", 1e-4), ("spin", -1.0), ("adaptive", float("nan")),
                                        ("auto", 1e-4)])
def test_bad_settings_are_refused(mode, spin):
    with pytest.raises(ValueError):
        WaitPolicy(mode, spin)
