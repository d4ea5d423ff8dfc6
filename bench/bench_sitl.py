"""Benchmark: the paper scenario in-process and across processes in lockstep, side by side, and a
real-time run with the autopilot's loop periods.

    python bench/bench_sitl.py [--duration S] [--repeat N] [--realtime S] [--instance I]

Lockstep real-time factor is the plant's in-flight figure (simulated time over wall time from
the first actuator reply to the end, so process start-up is not counted); the in-process figure
is the runner's. The real-time run (`--speed-factor 1`) reports, per loop, the wall-clock period
p50 / p99 / max and overruns (a period above 1.5x nominal), measured in the autopilot process.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from sim.runner import run  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def in_process_rtf(scenario: str, duration_s: float) -> float:
    r = run(load_scenario(scenario).run_config(duration_s))
    return r.sim_time_s / r.wall_time_s


def two_process(scenario: str, duration_s: float, instance: int, speed: list[str],
                extra_ap: list[str] | None = None) -> tuple[str, str]:
    path = str(load_scenario(scenario).path)
    py = sys.executable
    plant = subprocess.Popen([py, "-m", "sitl.main", "--instance", str(instance), "--scenario", path,
                              "--wait-first-actuator", "--duration", str(duration_s), *speed],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        time.sleep(0.1)
        ap = subprocess.run([py, "-m", "autopilot.main", "--instance", str(instance), "--scenario", path,
                             "--duration", str(duration_s), *(extra_ap or [])],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                            timeout=duration_s * 20 + 60)
        out, _ = plant.communicate(timeout=60)
    finally:
        if plant.poll() is None:
            plant.kill()
    return out, ap.stdout


def lockstep_rtf(scenario: str, duration_s: float, instance: int) -> float:
    plant_out, _ = two_process(scenario, duration_s, instance, ["--lockstep-max"])
    m = re.search(r"([0-9.]+)x real time in flight", plant_out)
    if not m:
        raise RuntimeError(f"no real-time factor in the plant's output:\n{plant_out}")
    return float(m.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per lockstep measurement")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--realtime", type=float, default=30.0, help="seconds of the real-time run (0: skip)")
    ap.add_argument("--instance", type=int, default=7)
    ap.add_argument("--spin-us", type=float, default=2500.0, help="autopilot link spin in the real-time run")
    a = ap.parse_args()
    rows: dict[str, list[float]] = {}
    for _ in range(a.repeat):  # interleaved, so machine drift hits both paths alike
        for scen in ("paper", "tuned_estimated"):
            rows.setdefault(f"{scen}: in-process", []).append(in_process_rtf(scen, a.duration))
            rows.setdefault(f"{scen}: two processes, lockstep", []).append(lockstep_rtf(scen, a.duration, a.instance))
    print(f"{'case':42s} {'RTF median':>10s} {'min':>7s} {'max':>7s}")
    for name, vals in rows.items():
        print(f"{name:42s} {statistics.median(vals):10.1f} {min(vals):7.1f} {max(vals):7.1f}")
    for scen in ("paper", "tuned_estimated"):
        ip = statistics.median(rows[f"{scen}: in-process"])
        ls = statistics.median(rows[f"{scen}: two processes, lockstep"])
        print(f"{scen}: lockstep / in-process = {ls / ip:.3f}; lockstep {ls:.1f}x "
              f"(target >= 15x): {'PASS' if ls >= 15 else 'BELOW TARGET'}")
    if a.realtime > 0:
        with tempfile.TemporaryDirectory() as tmp:
            timing = Path(tmp) / "timing.json"
            plant_out, _ = two_process("tuned_estimated", a.realtime, a.instance, ["--speed-factor", "1"],
                                       ["--timing", str(timing), "--spin-us", str(a.spin_us)])
            rep = json.loads(timing.read_text())
        print(f"real time (--speed-factor 1) for {a.realtime:g} s, autopilot --spin-us {a.spin_us:g}:")
        print(f"{'loop':10s} {'nominal':>8s} {'p50':>8s} {'p99':>8s} {'max':>8s} {'overruns':>9s}  [ms]")
        for name, r in rep.items():
            print(f"{name:10s} {r['nominal_ms']:8.3f} {r['period_p50_ms']:8.3f} {r['period_p99_ms']:8.3f} "
                  f"{r['period_max_ms']:8.3f} {r['overruns']:9d}")
        att = rep["attitude"]
        ok = att["period_p99_ms"] - att["nominal_ms"] <= 0.5
        print(f"attitude p99 - nominal = {att['period_p99_ms'] - att['nominal_ms']:.3f} ms (target <= 0.5): "
              f"{'PASS' if ok else 'ABOVE TARGET'}; overruns {att['overruns']}")
        m = re.search(r"([0-9]+) lockstep misses", plant_out)
        print(f"plant lockstep misses: {m.group(1) if m else '?'}")


if __name__ == "__main__":
    main()
