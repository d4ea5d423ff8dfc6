"""How each end of the lockstep simulator link waits for the other's message (plant and autopilot).

In lockstep the two processes take turns: one computes while the other waits for its message.
A waiting process can spin (poll the socket without sleeping: no wake-up latency, but it holds a
CPU) or block (sleep in select: the kernel wakes it, which costs a few microseconds, and its CPU
is free). Spinning only pays while the other process runs on another CPU; when the CPUs are
contended (a busy machine, a CPU hog on the other core) a spinning process takes the CPU its
peer needs and each step waits out whole spin windows and scheduler slices.

Lockstep is serial: only one of the two processes computes at any time, so one CPU is enough for
both. Pinned together on one CPU (`--cpu N` on both, or `amv-sitl --cpu N`), a blocked process
hands the CPU straight to its peer (a same-CPU switch, a few microseconds) and the pair leaves
every other CPU to the rest of the machine; spinning there is the worst choice, since the spinner
holds the only CPU its peer could answer on. On separate CPUs a blocked process is woken from
another CPU, which on a virtual machine costs a cross-CPU interrupt (here blocking on two CPUs
ran at 0.4 of the spinning speed), so there spinning pays.

Policies (`--lockstep-wait` on amv-plant and amv-autopilot):
- `auto` (the default): `block` when the process may run on one CPU only (pinned, by `--cpu` or
  taskset), else `adaptive`.
- `block`: never spin.
- `spin`: spin up to the spin window every wait, then block.
- `adaptive` (`auto`'s choice on several CPUs, by `bench/bench_sitl.py`): spin while spinning works; after a
  window that ended without the message, block for the next 1, 2, 4, ... 256 waits (doubling
  while spins keep failing), then try a spin again. On a quiet machine it spins like `spin`;
  under contention it blocks like `block`, paying one failed window per 256 waits.

Sans-IO: the caller measures and spins; this only decides the window.
"""

from __future__ import annotations

WAIT_POLICIES = ("auto", "adaptive", "spin", "block")
MAX_BACKOFF_WAITS = 256


def resolve_wait_policy(mode: str, usable_cpus: int) -> str:
    """The policy `mode` means for a process that may run on `usable_cpus` CPUs (`auto`: block on
    one CPU, adaptive on more); any other mode is itself."""
    if mode not in WAIT_POLICIES:
        raise ValueError(f"unknown lockstep wait policy {mode!r} (choose from {', '.join(WAIT_POLICIES)})")
    if mode != "auto":
        return mode
    return "block" if usable_cpus <= 1 else "adaptive"


class WaitPolicy:
    __slots__ = ("mode", "spin_s", "_skip", "_backoff", "spins_ok", "spins_failed", "blocked")

    def __init__(self, mode: str = "adaptive", spin_s: float = 200e-6):
        if mode not in WAIT_POLICIES or mode == "auto":
            raise ValueError(f"unknown lockstep wait policy {mode!r} (choose from adaptive, spin, block; "
                             "resolve `auto` with resolve_wait_policy first)")
        if not spin_s >= 0.0:
            raise ValueError(f"spin window must be >= 0 s, got {spin_s}")
        self.mode = mode
        self.spin_s = spin_s if mode != "block" else 0.0
        self._skip = 0  # waits left to block before the next spin
        self._backoff = 1
        self.spins_ok = self.spins_failed = self.blocked = 0

    def window_s(self) -> float:
        """How long the next wait may spin before it blocks (0: block at once)."""
        if self.spin_s <= 0.0:
            self.blocked += 1
            return 0.0
        if self._skip > 0:
            self._skip -= 1
            self.blocked += 1
            return 0.0
        return self.spin_s

    def spun(self, got_message: bool) -> None:
        """Report a wait that spun (window_s() > 0): did the message arrive within the window?"""
        if got_message:
            self.spins_ok += 1
            self._backoff = 1
            return
        self.spins_failed += 1
        if self.mode == "adaptive":
            self._skip = self._backoff
            self._backoff = min(self._backoff * 2, MAX_BACKOFF_WAITS)

    def summary(self) -> str:
        return (f"{self.mode} wait: {self.spins_ok} spins caught the message, {self.spins_failed} ran out, "
                f"{self.blocked} blocked")
