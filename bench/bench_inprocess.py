"""Benchmark: the in-process paper task against MuJoCo-only stepping of the same model, and the
start-up of `amv-sim paper ... --no-figures`.

Each repetition measures every case back to back on one core (numpy's BLAS pinned to one thread),
so a ratio compares runs seconds apart; the table gives each case's real-time factor and its ratio
to MuJoCo-only stepping as the median over repetitions with the spread (min..max). The ratio is
given by the wall clock (the target's) and by this process's CPU time: on a machine other work
shares, time spent descheduled lands in the wall-clock figures at random, not in the CPU ones.

    python bench/bench_inprocess.py [--duration S] [--repeat N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402

from sim.runner import RunConfig, run  # noqa: E402
from sitl.plant import Plant  # noqa: E402


def mujoco_only_rtf(preset: str, duration_s: float) -> tuple[float, float]:
    """mj_step alone at 1 kHz with constant hover controls: the physics floor (wall, CPU RTF)."""
    plant = Plant(preset)
    m, d = plant.model, plant.data
    n = int(duration_s * 1000)
    t, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        mujoco.mj_step(m, d)
    return duration_s / (time.perf_counter() - t), duration_s / (time.process_time() - c)


def plant_only_rtf(preset: str, duration_s: float) -> tuple[float, float]:
    """The plant's lockstep cycle (physics + sensor models) with the trim held: no autopilot."""
    plant = Plant(preset, seed=0)
    trim = plant.data.ctrl.copy().tolist()
    n = int(duration_s * 1e6 / plant.step_us)
    t, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        plant.sample()
        plant.apply(trim[:4], trim[4:6])
        plant.advance()
    return duration_s / (time.perf_counter() - t), duration_s / (time.process_time() - c)


def closed_loop_rtf(gains: str, inertia: str, state: str, duration_s: float) -> tuple[float, float]:
    r = run(RunConfig(gains=gains, inertia=inertia, state=state, duration_s=duration_s))
    return r.sim_time_s / r.wall_time_s, r.sim_time_s / r.cpu_time_s


def startup_s(repeat: int) -> tuple[list[float], bool]:
    """Wall time of `amv-sim paper --duration 0.1 --no-figures` (start-up plus a 0.1 s flight),
    and whether matplotlib was imported."""
    import subprocess
    import sys
    import tempfile

    code = ("import sys, time; t = time.perf_counter(); from sim.cli import main; "
            "rc = main(['paper', '--duration', '0.1', '--no-figures', '--out', sys.argv[1]]); "
            "print('matplotlib' in sys.modules)")
    times, mpl = [], False
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            t = time.perf_counter()
            r = subprocess.run([sys.executable, "-c", code, tmp], capture_output=True, text=True, check=True)
            times.append(time.perf_counter() - t)
            mpl = mpl or r.stdout.strip().endswith("True")
    return times, mpl


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds per measurement")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    cases = [
        ("mujoco only (mj_step, paper model)", lambda: mujoco_only_rtf("paper", a.duration)),
        ("plant only (physics + sensors)", lambda: plant_only_rtf("paper", a.duration)),
        ("paper task, paper gains, truth", lambda: closed_loop_rtf("paper", "paper", "truth", a.duration)),
        ("paper task, tuned, realistic, estimated", lambda: closed_loop_rtf("tuned", "realistic", "estimated", a.duration)),
    ]
    results: dict[str, list[float]] = {}
    ratios: dict[str, list[float]] = {}
    cpu_ratios: dict[str, list[float]] = {}
    load = [os.getloadavg()[0]]
    for _ in range(a.repeat):  # interleave the cases so drift hits all of them
        rep = {name: fn() for name, fn in cases}
        base_wall, base_cpu = rep[cases[0][0]]
        for name, (wall, cpu) in rep.items():
            results.setdefault(name, []).append(wall)
            ratios.setdefault(name, []).append(wall / base_wall)
            cpu_ratios.setdefault(name, []).append(cpu / base_cpu)
        load.append(os.getloadavg()[0])
    print(f"{a.repeat} repetitions of {a.duration:g} s; load average {min(load):.2f}..{max(load):.2f}")
    print(f"{'case':44s} {'RTF median':>10s} {'min':>8s} {'max':>8s}   {'vs mujoco: median (min..max)':>28s}"
          f"   {'by CPU time':>22s}")
    for name, vals in results.items():
        r, rc = ratios[name], cpu_ratios[name]
        print(f"{name:44s} {statistics.median(vals):10.1f} {min(vals):8.1f} {max(vals):8.1f}   "
              f"{statistics.median(r):10.3f} ({min(r):.3f}..{max(r):.3f})   "
              f"{statistics.median(rc):.3f} ({min(rc):.3f}..{max(rc):.3f})")
    r = statistics.median(ratios[cases[2][0]])
    rc = statistics.median(cpu_ratios[cases[2][0]])
    print(f"in-process paper task / mujoco only = {r:.3f} (target >= 0.30): {'PASS' if r >= 0.30 else 'BELOW TARGET'}"
          f"; by CPU time {rc:.3f}")
    times, mpl = startup_s(a.repeat)
    print(f"amv-sim paper --duration 0.1 --no-figures: {statistics.median(times):.2f} s "
          f"({min(times):.2f}..{max(times):.2f}); matplotlib imported: {'yes' if mpl else 'no'}")


if __name__ == "__main__":
    main()
