"""Benchmark: the in-process paper task against MuJoCo-only stepping of the same model.

Both are measured in the same run, one after the other, on one core (numpy's BLAS pinned to one
thread), so machine noise affects both alike. Prints real-time factors and their ratio.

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


def mujoco_only_rtf(preset: str, duration_s: float) -> float:
    """mj_step alone at 1 kHz with constant hover controls: the physics floor."""
    plant = Plant(preset)
    m, d = plant.model, plant.data
    n = int(duration_s * 1000)
    t = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d)
    return duration_s / (time.perf_counter() - t)


def plant_only_rtf(preset: str, duration_s: float) -> float:
    """The plant's lockstep cycle (physics + sensor models) with the trim held: no autopilot."""
    plant = Plant(preset, seed=0)
    trim = plant.data.ctrl.copy().tolist()
    n = int(duration_s * 1e6 / plant.step_us)
    t = time.perf_counter()
    for _ in range(n):
        plant.sample()
        plant.apply(trim[:4], trim[4:6])
        plant.advance()
    return duration_s / (time.perf_counter() - t)


def closed_loop_rtf(gains: str, inertia: str, state: str, duration_s: float) -> float:
    r = run(RunConfig(gains=gains, inertia=inertia, state=state, duration_s=duration_s))
    return r.sim_time_s / r.wall_time_s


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
    results = {}
    for _ in range(a.repeat):  # interleave the cases so drift hits all of them
        for name, fn in cases:
            results.setdefault(name, []).append(fn())
    base = statistics.median(results[cases[0][0]])
    print(f"{'case':44s} {'RTF median':>10s} {'min':>8s} {'max':>8s} {'vs mujoco':>10s}")
    for name, vals in results.items():
        med = statistics.median(vals)
        print(f"{name:44s} {med:10.1f} {min(vals):8.1f} {max(vals):8.1f} {med / base:10.3f}")
    target = statistics.median(results[cases[2][0]])
    print(f"in-process paper task: {target:.1f}x real time (target >= 30x on one core): "
          f"{'PASS' if target >= 30 else 'BELOW TARGET'}")


if __name__ == "__main__":
    main()
