"""Plant and autopilot as two processes in lockstep give the in-process run's trajectory.

`amv-sitl --scenario S --lockstep-max --duration 5 --out DIR` (python -m sim.launcher) against
`sim.runner.run(load_scenario(S).run_config(5))`, column by column; two lockstep runs with the
same seed are identical; and the plant survives its flight stack being SIGKILLed mid-flight.
"""

from __future__ import annotations

import os
import random
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sim.runner import run
from sim.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)

REPO = Path(__file__).resolve().parents[2]
SCENARIO_DIR = REPO / "missions" / "scenarios"
DURATION_S = 5.0
EE = ("ee_n_m", "ee_e_m", "ee_d_m")


def _bindable(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
            return True
        except OSError:
            return False


def free_instance() -> int:
    """An instance 3..9 whose PX4-style ports (sim TCP 4560+I, ground UDP 14580+I, 18570+I) are free."""
    inst = list(range(3, 10))
    random.shuffle(inst)
    for i in inst:
        if _bindable(socket.SOCK_STREAM, 4560 + i) and all(
                _bindable(socket.SOCK_DGRAM, p) for p in (14580 + i, 18570 + i)):
            return i
    pytest.skip("no free vehicle instance among 3..9")


def stop(proc: subprocess.Popen, sig=signal.SIGTERM, timeout_s: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def launch(scenario: str, out: Path, instance: int | None = None, extra: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    instance = free_instance() if instance is None else instance
    argv = [sys.executable, "-m", "sim.launcher", "--scenario", scenario, "--lockstep-max",
            "--duration", str(DURATION_S), "--out", str(out), "--instance", str(instance), *extra]
    p = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        so, se = p.communicate(timeout=90)
    finally:
        stop(p)
    return subprocess.CompletedProcess(argv, p.returncode, so, se)


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {c: data[:, i] for i, c in enumerate(header)}


_runs: dict[str, tuple[Path, subprocess.CompletedProcess]] = {}
_in_process: dict[str, dict] = {}


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    def get(scenario: str, tag: str = "", extra: tuple[str, ...] = ()) -> tuple[Path, subprocess.CompletedProcess]:
        key = scenario + tag
        if key not in _runs:
            out = tmp_path_factory.mktemp(f"sitl_{scenario}{tag}")
            res = launch(scenario, out / "run", extra=extra)
            assert res.returncode == 0, f"amv-sitl failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
            _runs[key] = (out / "run", res)
        return _runs[key]

    yield get
    _runs.clear()
    _in_process.clear()


def compare(scenario: str, run_dir: Path, res) -> dict[str, float]:
    two = read_csv(run_dir / "timeseries.csv")
    if scenario not in _in_process:
        _in_process[scenario] = run(load_scenario(scenario).run_config(DURATION_S)).record
    one = _in_process[scenario]
    n = min(len(one["time_s"]), len(two["time_s"]))
    assert n >= DURATION_S * 100, f"only {n} common rows"
    assert abs(len(one["time_s"]) - len(two["time_s"])) <= 1
    assert np.array_equal(one["time_s"][:n], two["time_s"][:n]), "the two paths logged different sample times"
    assert set(one) == set(two)
    worst = {}
    for c in two:
        a, b = np.asarray(one[c][:n], dtype=float), two[c][:n]
        assert np.array_equal(np.isfinite(a), np.isfinite(b)), f"{c}: NaN in one path only"
        ok = np.isfinite(a)
        worst[c] = float(np.max(np.abs(a[ok] - b[ok]))) if ok.any() else 0.0
    ee = max(worst[c] for c in EE)
    rtf = re.search(r"([\d.]+)x real time in flight", res.stdout)
    print(f"\n{scenario}: worst cross-process EE difference {ee:.3e} m over {n} rows"
          f"{', plant RTF %sx' % rtf.group(1) if rtf else ''}")
    for c, v in sorted(worst.items(), key=lambda kv: -kv[1])[:6]:
        print(f"  {c:20s} {v:.3e}")
    return worst


def test_paper_lockstep_matches_the_in_process_run(lockstep_run):
    run_dir, res = lockstep_run("paper")
    worst = compare("paper", run_dir, res)
    assert max(worst[c] for c in EE) <= 1e-4
    assert max(worst[c] for c in ("quad_n_m", "quad_e_m", "quad_d_m", "q1_rad", "q2_rad")) <= 1e-4
    for c in ("ee_target_n_m", "ee_target_e_m", "ee_target_d_m", "saturated"):
        assert worst[c] == 0.0
    assert "0 lockstep misses" in res.stdout and "0 bad frames" in res.stdout


def test_tuned_estimated_lockstep_matches_the_in_process_run(lockstep_run):
    run_dir, res = lockstep_run("tuned_estimated")
    worst = compare("tuned_estimated", run_dir, res)
    assert max(worst[c] for c in EE) <= 1e-4


def test_tuned_estimated_lockstep_stays_close_to_the_in_process_run(lockstep_run):
    """A looser bound, kept so a regression of the exact agreement above reads as a size, not only a fail."""
    run_dir, res = lockstep_run("tuned_estimated")
    worst = compare("tuned_estimated", run_dir, res)
    assert max(worst[c] for c in EE) <= 1e-3
    assert "0 lockstep misses" in res.stdout


def test_two_lockstep_runs_with_the_same_seed_are_identical_free_or_pinned_on_one_cpu(lockstep_run):
    """The second run has both processes on one CPU (`--cpu`), where `auto` blocks instead of
    spinning: how the processes wait never changes what they compute."""
    a, res_a = lockstep_run("paper")
    cpu = min(os.sched_getaffinity(0))
    b, res_b = lockstep_run("paper", "_one_cpu", ("--cpu", str(cpu)))
    ta, tb = (a / "timeseries.csv").read_bytes(), (b / "timeseries.csv").read_bytes()
    assert len(ta) > 10_000
    assert ta == tb, "two lockstep runs with the same seed differ"
    pinned = res_b.stdout + res_b.stderr
    assert "block wait:" in pinned and " 0 lockstep misses" in pinned, pinned
    free = res_a.stdout + res_a.stderr
    assert ("adaptive wait:" in free) == (len(os.sched_getaffinity(0)) > 1), free


# -- the flight stack dies mid-flight ----------------------------------------------------------------


def wait_text(path: Path, text: str, count: int = 1, timeout_s: float = 30.0, procs=()) -> str:
    deadline = time.monotonic() + timeout_s
    while True:
        body = path.read_text(errors="replace") if path.exists() else ""
        if body.count(text) >= count:
            return body
        if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
            raise AssertionError(f"{text!r} x{count} not in {path.name}:\n{body}")
        time.sleep(0.02)


def test_plant_keeps_the_vehicle_when_the_autopilot_is_killed_and_accepts_a_new_one(tmp_path):
    instance = free_instance()
    scenario = str(SCENARIO_DIR / "paper.toml")
    procs: list[subprocess.Popen] = []

    def start(name: str, argv: list[str]) -> tuple[subprocess.Popen, Path]:
        out = tmp_path / f"{name}.out"
        with open(out, "w") as f:
            p = subprocess.Popen([sys.executable, "-m", *argv], cwd=REPO, stdout=f, stderr=subprocess.STDOUT)
        procs.append(p)
        return p, out

    try:
        plant, plant_out = start("plant", ["sitl.main", "--instance", str(instance), "--lockstep-max",
                                           "--scenario", scenario])
        wait_text(plant_out, "waiting for a flight stack", procs=[plant])
        ap1, ap1_out = start("ap1", ["autopilot.main", "--instance", str(instance), "--scenario", scenario])
        wait_text(ap1_out, "simulator connected", procs=[ap1])
        wait_text(plant_out, "flight stack connected", procs=[plant])
        time.sleep(1.0)  # about a second of flight (many more of sim time at lockstep-max)
        assert ap1.poll() is None and plant.poll() is None
        ap1.send_signal(signal.SIGKILL)
        ap1.wait(10)
        wait_text(plant_out, "disconnected", procs=[plant])
        ap2, ap2_out = start("ap2", ["autopilot.main", "--instance", str(instance), "--scenario", scenario,
                                     "--duration", "1"])
        wait_text(plant_out, "flight stack connected", count=2, procs=[plant])
        body = wait_text(ap2_out, "1 s of flight done", procs=[])
        assert ap2.wait(20) == 0, body
        assert "simulator connected" in body
        assert plant.poll() is None, "the plant died"
        stop(plant)
        log = plant_out.read_text()
        assert plant.returncode == 0, log
        assert log.count("flight stack connected") == 2
        m = re.search(r"(\d+) steps, (\d+) connection\(s\)", log)
        assert m, log
        assert int(m.group(1)) > 1000 and int(m.group(2)) == 2
        assert "Traceback" not in log
    finally:
        for p in procs:
            stop(p, timeout_s=5)
