"""The companion-computer deployment end to end: `amv-sitl --companion --lockstep-max` (plant with
the servos on the emulated Dynamixel bus, the autopilot as a flight controller only, amv-companion)
flies the unchanged `missions/paper_reach.py` (MAVSDK) over a clean flight-controller link, and the
`companion_degraded_link` scenario (20 ms latency, 5 % loss) from the companion's own timeline.
Judged from the logs: the plant's record (true end-effector error, tilt, saturation) and the
flight-controller link's tlog, read with pymavlink's stock common dialect.

Why the degraded link is not flown with MAVSDK here: MAVSDK's mission upload never resends its
last item, so a lost final MISSION_ACK (5 % of uploads at 5 % loss) fails the upload whatever the
vehicle does; that failure is MAVSDK's, and wall-clock dependent, so it stays out of the suite."""

from __future__ import annotations

import csv
import math
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 240
TARGET = np.array([0.77587, -0.5, -1.3816])

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def true_ee_error_and_tilt(out: Path) -> tuple[float, float, float]:
    """Mean true EE error over the last 5 s at the target, the largest tilt after takeoff and the
    fraction of saturated samples, from the plant's and autopilot's records."""
    rows = list(csv.DictReader(open(out / "timeseries.csv")))
    t = np.array([float(r["time_s"]) for r in rows])
    ee = np.array([[float(r[k]) for k in ("ee_n_m", "ee_e_m", "ee_d_m")] for r in rows])
    d = np.linalg.norm(ee - TARGET, axis=1)
    near = np.where(d < 0.01)[0]
    assert len(near), "the end-effector never came within 1 cm of the target"
    end = t[near[-1]]
    window = (t >= end - 5.0) & (t <= end)
    roll = np.array([float(r["quad_roll_rad"]) for r in rows])
    pitch = np.array([float(r["quad_pitch_rad"]) for r in rows])
    tilt = np.degrees(np.arccos(np.cos(roll) * np.cos(pitch)))
    airborne = t > t[np.argmax(-np.array([float(r["quad_d_m"]) for r in rows]) > 1.5)]
    sat = np.array([float(r["saturated"]) for r in rows])
    return float(d[window].mean()), float(tilt[airborne].max()), float(sat[airborne].mean())


def run_stack(tmp_path: Path, instance: int, *args: str) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "sim.launcher", "--instance", str(instance), "--lockstep-max", "--companion",
            "--out", str(out), *args]
    env = dict(os.environ, XDG_STATE_HOME=str(tmp_path / "state"))
    return subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=TIMEOUT_S), out


def judge(p: subprocess.CompletedProcess, out: Path, bound_mm: float) -> str:
    tail = f"exit {p.returncode}\n{p.stdout[-5000:]}\n{p.stderr[-3000:]}"
    assert p.returncode == 0, tail
    err, tilt, sat = true_ee_error_and_tilt(out)
    assert err * 1000 <= bound_mm, f"true end-effector error {err * 1000:.2f} mm\n{tail}"
    assert tilt < 15.0 and sat < 0.01, f"tilt {tilt:.1f} deg, saturated {sat:.3f}\n{tail}"
    assert "0 CRC errors" in p.stdout and "0 servo read errors" in p.stdout, tail
    check_fc_link_tlog(out / "fc_link.tlog")
    return tail


def test_paper_reach_through_the_companion(free_instance, record_flight_time, tmp_path):
    instance = free_instance()
    cmd = " ".join(shlex.quote(a) for a in (sys.executable, str(REPO / "missions" / "paper_reach.py"), "--connect",
                                              f"udpin://0.0.0.0:{14540 + instance}", "--hold", "6",
                                              "--max-error-mm", "3"))
    t0 = time.perf_counter()
    p, out = run_stack(tmp_path, instance, "--run", cmd)
    record_flight_time("paper_reach via the companion", time.perf_counter() - t0, instance)
    tail = judge(p, out, 3.0)
    reported = float(re.search(r"final end-effector error ([0-9.]+) mm", p.stdout).group(1))
    assert reported <= 3.0, tail
    check_fc_link_tlog(out / "fc_link.tlog", mission=True)


def test_degraded_flight_controller_link_scenario(free_instance, record_flight_time, tmp_path):
    instance = free_instance()
    t0 = time.perf_counter()
    p, out = run_stack(tmp_path, instance, "--scenario", "companion_degraded_link", "--duration", "22")
    record_flight_time("companion, 20 ms + 5 % loss", time.perf_counter() - t0, instance)
    tail = judge(p, out, 10.0)
    assert "impaired: 20 ms latency" in p.stdout, tail
    lost = int(re.search(r"FC link lost ([0-9]+) datagrams", p.stdout).group(1))
    assert lost > 0, tail
    age = float(re.search(r"state age median ([0-9.]+) ms", p.stdout).group(1))
    assert age >= 20.0, f"the added latency shows in the state's age: {age} ms\n{tail}"


def check_fc_link_tlog(path: Path, mission: bool = False) -> None:
    """The flight-controller link opens with pymavlink's stock common dialect, no unknown message."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    types: dict[str, int] = {}
    while True:
        m = log.recv_match()
        if m is None:
            break
        types[m.get_type()] = types.get(m.get_type(), 0) + 1
    assert types, "empty flight-controller tlog"
    bad = {k: v for k, v in types.items() if k.startswith("UNKNOWN") or k == "BAD_DATA"}
    assert not bad, f"not common.xml on the flight-controller link: {bad}"
    needed = ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
              "COMMAND_LONG", "COMMAND_ACK", "TIMESYNC"] + (["MISSION_ITEM_INT"] if mission else [])
    for needed in needed:
        assert types.get(needed), f"no {needed} on the flight-controller link: {types}"
    assert math.isfinite(sum(types.values()))
