"""Latency, jitter and loss on a link, for testing the companion's margin. Sans-IO, on the caller's clock.

    imp = Impairment(latency_us=20_000, jitter_us=5_000, loss=0.05, seed=1)
    imp.push(datagram, now_us)        kept (due at now + latency + U(0, jitter)) or lost
    for d in imp.pop_due(now_us): ... what has arrived by now

Decisions: a datagram is the unit of loss (a UDP link loses datagrams; the flight controller packs
one poll's messages into one datagram, so a loss takes all of them); delivery keeps the order
(jitter delays, it never reorders: a serial link cannot reorder either); the random draws come from
one seeded generator, so a run is reproducible for a given order of traffic.
"""

from __future__ import annotations

import random
from collections import deque


class Impairment:
    def __init__(self, latency_us: int = 0, jitter_us: int = 0, loss: float = 0.0, seed: int = 0):
        if latency_us < 0 or jitter_us < 0 or not (0.0 <= loss < 1.0):
            raise ValueError("latency and jitter must be >= 0 and loss within [0, 1)")
        self.latency_us, self.jitter_us, self.loss = int(latency_us), int(jitter_us), float(loss)
        self._rng = random.Random(seed)
        self._queue: deque[tuple[int, bytes]] = deque()
        self._last_due = 0
        self.passed = 0
        self.lost = 0

    @property
    def active(self) -> bool:
        return bool(self.latency_us or self.jitter_us or self.loss)

    def push(self, data: bytes, now_us: int) -> None:
        if self.loss and self._rng.random() < self.loss:
            self.lost += 1
            return
        delay = self.latency_us + (self._rng.randint(0, self.jitter_us) if self.jitter_us else 0)
        due = max(self._last_due, now_us + delay)
        self._last_due = due
        self._queue.append((due, data))

    def pop_due(self, now_us: int) -> list[bytes]:
        out = []
        q = self._queue
        while q and q[0][0] <= now_us:
            out.append(q.popleft()[1])
        self.passed += len(out)
        return out

    @property
    def next_due_us(self) -> int | None:
        return self._queue[0][0] if self._queue else None
