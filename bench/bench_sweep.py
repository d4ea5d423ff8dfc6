"""Benchmark: sweep throughput with 1 and 2 workers side by side, and the per-run overhead of the
study machinery (everything of a run but its flight loop: scenario, plant model, metrics, journal,
the pool's messages).

    python bench/bench_sweep.py [--runs N] [--duration S] [--repeat R]

Each repetition runs the same study (the tuned_estimated scenario over N seeds) on 1 worker, then on
2 workers, into fresh folders; throughput is runs per wall second. Overhead per run is
(sweep wall time - sum of the flight loops' wall times) / N on one worker.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from sim.study import PoolExecutor, parse_study, run_study, write_table  # noqa: E402


def sweep(runs: int, duration_s: float, workers: int, out: Path) -> tuple[float, float, float]:
    doc = {"name": "bench", "scenario": "tuned_estimated", "duration_s": duration_s,
           "axis": [{"field": "seed", "values": list(range(runs))}]}
    study = parse_study(doc, text=f"bench {runs} {duration_s}")
    ex = PoolExecutor(workers)
    t0 = time.perf_counter()
    try:
        done = run_study(study, out, ex)
        write_table(study, done, out)
    finally:
        ex.close()
    wall = time.perf_counter() - t0
    with open(out / "timing.csv") as f:
        rows = list(csv.DictReader(f))
    flights = sum(float(r["flight_wall_s"]) for r in rows)
    in_flight = sum(float(r["run_wall_s"]) for r in rows) / wall  # runs going on at once, on average
    return wall, flights, in_flight


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    speedups, overheads, tput1, tput2, conc = [], [], [], [], []
    load0 = os.getloadavg()[0]
    for rep in range(a.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            w1, f1, _ = sweep(a.runs, a.duration, 1, Path(tmp) / "one")
            w2, _, c2 = sweep(a.runs, a.duration, 2, Path(tmp) / "two")
        conc.append(c2)
        tput1.append(a.runs / w1)
        tput2.append(a.runs / w2)
        speedups.append(w1 / w2)
        overheads.append((w1 - f1) / a.runs)
        print(f"repetition {rep + 1}: 1 worker {w1:.2f} s, 2 workers {w2:.2f} s, speed-up {w1 / w2:.2f}, "
              f"overhead {overheads[-1] * 1000:.0f} ms/run", file=sys.stderr, flush=True)

    def s(v, f="{:.2f}"):
        return f"{f.format(statistics.median(v))} ({f.format(min(v))}..{f.format(max(v))})"

    print(f"{a.repeat} repetitions of {a.runs} runs x {a.duration:g} s (tuned_estimated); "
          f"load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after (other processes share the cores)")
    print(f"throughput, 1 worker:  {s(tput1)} runs/s")
    print(f"throughput, 2 workers: {s(tput2)} runs/s")
    print(f"2 workers: runs in flight at once (sum of run times / wall time): {s(conc)}")
    med = statistics.median(speedups)
    print(f"2 workers / 1 worker: {s(speedups)} (target >= 1.7): {'PASS' if med >= 1.7 else 'BELOW TARGET'}")
    ov = statistics.median(overheads)
    print(f"per-run overhead: {s([o * 1000 for o in overheads], '{:.0f}')} ms (target < 200 ms): "
          f"{'PASS' if ov < 0.2 else 'ABOVE TARGET'}")


if __name__ == "__main__":
    main()
