"""Benchmark: in-process against two processes in lockstep, side by side, for every lockstep wait
policy and with both processes pinned on one CPU, on a quiet machine and with a CPU hog pinned on
the other core; and a real-time run with the autopilot's loop periods.

    python bench/bench_sitl.py [--duration S] [--repeat N] [--scenarios paper,tuned_estimated]
                               [--policies one-cpu,adaptive,spin,block] [--no-hog] [--realtime S] [--instance I]
                               [--floor-steps N]

Paths: `adaptive`, `spin`, `block` are the two processes free to run on any CPU with that
`--lockstep-wait` (`adaptive` is what `auto`, the default, picks there); `one-cpu` is both run with
`--cpu C` on the first CPU (never the hog's) and the default `auto`, which picks `block` there.

Each repetition measures, back to back, the in-process run and one lockstep run per policy, so a
ratio compares runs seconds apart; the table gives the median ratio and its spread (min..max)
over the repetitions. Lockstep real-time factor is the plant's in-flight figure (simulated over
wall time from the first actuator reply, so process start-up is not counted). The hog variant
starts a busy loop pinned to the last CPU before the repetition and stops it after.

The link floor (`bench/_linkfloor.py`) is measured in the same repetitions: one step's exchange
with no physics and no control on either side, quiet with the two halves spinning on two CPUs,
under the hog blocking on the one free CPU. Lockstep / in-process can never exceed
in-process step / (in-process step + floor): the table prints that ceiling beside the targets.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _linkfloor  # noqa: E402
from sim.runner import run  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
POLICIES = ("one-cpu", "adaptive", "spin", "block")
HOG_SRC = "import os, sys\nos.sched_setaffinity(0, {int(sys.argv[1])})\nwhile True:\n    pass\n"


def in_process_rtf(scenario: str, duration_s: float) -> float:
    r = run(load_scenario(scenario).run_config(duration_s))
    return r.sim_time_s / r.wall_time_s


def two_process(scenario: str, duration_s: float, instance: int, plant_args: list[str],
                ap_args: list[str] | None = None) -> tuple[str, str]:
    path = str(load_scenario(scenario).path)
    py = sys.executable
    plant = subprocess.Popen([py, "-m", "sitl.main", "--instance", str(instance), "--scenario", path,
                              "--wait-first-actuator", "--duration", str(duration_s), *plant_args],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        time.sleep(0.1)
        ap = subprocess.run([py, "-m", "autopilot.main", "--instance", str(instance), "--scenario", path,
                             "--duration", str(duration_s), *(ap_args or [])],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                            timeout=duration_s * 20 + 60)
        out, _ = plant.communicate(timeout=60)
    finally:
        if plant.poll() is None:
            plant.kill()
    return out, ap.stdout


def lockstep_rtf(scenario: str, duration_s: float, instance: int, policy: str) -> float:
    """The plant's in-flight real-time factor; another instance if this one's ports are taken
    (other work on the machine may be using them)."""
    wait = ["--cpu", str(min(os.sched_getaffinity(0)))] if policy == "one-cpu" else ["--lockstep-wait", policy]
    for inst in [instance, *(i for i in range(3, 10) if i != instance)]:
        plant_out, _ = two_process(scenario, duration_s, inst, ["--lockstep-max", *wait], wait)
        if "is busy" in plant_out:
            continue
        m = re.search(r"([0-9.]+)x real time in flight", plant_out)
        if not m:
            raise RuntimeError(f"no real-time factor in the plant's output:\n{plant_out}")
        return float(m.group(1))
    raise RuntimeError("no free simulator instance among 3..9")


class Hog:
    """A busy loop pinned to one CPU for the duration of a `with` block."""

    def __init__(self, cpu: int):
        self.cpu = cpu
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> "Hog":
        self.proc = subprocess.Popen([sys.executable, "-c", HOG_SRC, str(self.cpu)])
        time.sleep(0.2)
        return self

    def __exit__(self, *exc) -> None:
        self.proc.kill()
        self.proc.wait()


def spread(vals: list[float]) -> str:
    return f"{statistics.median(vals):6.3f} ({min(vals):.3f}..{max(vals):.3f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per measurement")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenarios", default="paper,tuned_estimated")
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--no-hog", action="store_true", help="skip the CPU-hog variant")
    ap.add_argument("--realtime", type=float, default=0.0, help="seconds of a real-time run (0: skip)")
    ap.add_argument("--instance", type=int, default=7)
    ap.add_argument("--spin-us", type=float, default=2500.0, help="autopilot link spin in the real-time run")
    ap.add_argument("--floor-steps", type=int, default=20000, help="steps of each link-floor measurement (0: skip)")
    a = ap.parse_args()
    scenarios = a.scenarios.split(",")
    policies = a.policies.split(",")
    loads = ["quiet"] + ([] if a.no_hog else ["hog"])
    hog_cpu = max(os.sched_getaffinity(0))
    rtf: dict[tuple, list[float]] = {}
    ratio: dict[tuple, list[float]] = {}
    floor: dict[tuple, list[float]] = {}  # (load, mode) -> us per step
    cpu0 = min(os.sched_getaffinity(0))
    for rep in range(a.repeat):
        for load in loads:
            for scen in scenarios:
                ctx = Hog(hog_cpu) if load == "hog" else None
                if ctx:
                    ctx.__enter__()
                try:
                    if scen == scenarios[0] and a.floor_steps > 0:
                        for mode in ("bytes", "codec"):
                            us = (_linkfloor.measure(mode, a.floor_steps, "block", (cpu0, cpu0)) if load == "hog"
                                  else _linkfloor.measure(mode, a.floor_steps, "spin", (cpu0, hog_cpu)))
                            floor.setdefault((load, mode), []).append(us)
                    ip = in_process_rtf(scen, a.duration)
                    rtf.setdefault((load, scen, "in-process"), []).append(ip)
                    for pol in policies:
                        ls = lockstep_rtf(scen, a.duration, a.instance, pol)
                        rtf.setdefault((load, scen, pol), []).append(ls)
                        ratio.setdefault((load, scen, pol), []).append(ls / ip)
                finally:
                    if ctx:
                        ctx.__exit__()
            print(f"repetition {rep + 1}/{a.repeat} ({load}) done", file=sys.stderr, flush=True)
    print(f"{a.repeat} repetitions of {a.duration:g} s; hog: a busy loop pinned to CPU {hog_cpu}; "
          f"load average now {os.getloadavg()[0]:.2f}")
    print(f"{'load':6s} {'scenario':16s} {'path':12s} {'RTF median (min..max)':>26s} {'lockstep / in-process':>30s}")
    for load in loads:
        for scen in scenarios:
            for path in ("in-process", *policies):
                vals = rtf[(load, scen, path)]
                r = spread(ratio[(load, scen, path)]) if path != "in-process" else ""
                print(f"{load:6s} {scen:16s} {path:12s} {statistics.median(vals):9.1f} "
                      f"({min(vals):6.1f}..{max(vals):6.1f}) {r:>30s}")
    if floor:
        scen = scenarios[0]
        print(f"link floor per step (no physics, no control; quiet: spin on CPUs {cpu0}+{hog_cpu}, "
              f"hog: block on CPU {cpu0}) and the ceiling it sets for lockstep / in-process ({scen}):")
        for load in loads:
            step_us = _linkfloor.SENSOR_STEP_US / statistics.median(rtf[(load, scen, "in-process")])  # wall us
            for mode in ("bytes", "codec"):
                us = statistics.median(floor[(load, mode)])
                print(f"  {load:6s} {mode:6s} floor {spread(floor[(load, mode)])} us; in-process step "
                      f"{step_us:5.1f} us; ceiling {step_us / (step_us + us):.3f}")
    for scen in scenarios:
        for load, target in (("quiet", 0.6), ("hog", 0.3)):
            for pol in policies:
                if (load, scen, pol) in ratio and pol in ("one-cpu", "adaptive"):
                    med = statistics.median(ratio[(load, scen, pol)])
                    print(f"{scen}, {load}: lockstep ({pol}) / in-process = {med:.3f} "
                          f"(target >= {target}): {'PASS' if med >= target else 'BELOW TARGET'}")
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
