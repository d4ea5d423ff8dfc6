"""`--cpu N` on the three programs that run lockstep: a CPU the process may not use is a one-line
error with exit code 2, before anything binds a port or starts a process."""

from __future__ import annotations

import os

import pytest

import autopilot.main
import sim.launcher
import sitl.main

BAD_CPU = max(os.sched_getaffinity(0)) + 1


@pytest.mark.parametrize("prog, main", [("amv-autopilot", autopilot.main.main), ("amv-plant", sitl.main.main),
                                        ("amv-sitl", sim.launcher.main)])
@pytest.mark.parametrize("cpu", [BAD_CPU, -1])
def test_a_cpu_the_process_may_not_use_is_a_one_line_error(capsys, prog, main, cpu):
    assert main(["--cpu", str(cpu)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [f"{prog}: error: --cpu {cpu}: not a CPU this process may use "
                                f"(usable: {', '.join(map(str, sorted(os.sched_getaffinity(0))))})"]
