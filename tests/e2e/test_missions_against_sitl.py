"""Every mission script flown end to end: `amv-sitl --lockstep-max --run "<python> missions/NAME.py
--connect udpin://0.0.0.0:{14540+I}"` (plant + autopilot + the script), on a free instance each.
The launcher exits with the script's code; the script's key output lines are checked too."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 180

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

NUM = r"([0-9]+(?:\.[0-9]+)?)"
OK = re.compile(r"^OK$", re.M)


def fly(script: str, instance: int, tmp_path: Path, *extra: str) -> tuple[subprocess.CompletedProcess, float]:
    cmd = " ".join(shlex.quote(a) for a in (sys.executable, str(REPO / "missions" / f"{script}.py"),
                                              "--connect", f"udpin://0.0.0.0:{14540 + instance}", *extra))
    # The launcher keeps parameters and flight logs under XDG_STATE_HOME: keep the user's untouched.
    env = dict(os.environ, XDG_STATE_HOME=str(tmp_path / "state"))
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "sim.launcher", "--instance", str(instance), "--lockstep-max",
                            "--run", cmd], cwd=REPO, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired as e:
        out = (e.stdout or b"").decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or "")
        pytest.fail(f"{script} did not finish within {TIMEOUT_S} s; output tail:\n{out[-3000:]}")
    return p, time.perf_counter() - t0


def _tail(p: subprocess.CompletedProcess) -> str:
    return f"exit {p.returncode}\n--- stdout ---\n{p.stdout[-4000:]}\n--- stderr ---\n{p.stderr[-3000:]}"


@pytest.fixture
def flight(free_instance, record_flight_time, tmp_path):
    def run(script: str, *extra: str) -> subprocess.CompletedProcess:
        instance = free_instance()
        p, seconds = fly(script, instance, tmp_path, *extra)
        record_flight_time(script, seconds, instance)
        assert p.returncode == 0, _tail(p)
        assert f"autopilot MAV_SYS_ID {instance + 1}" in p.stdout, _tail(p)
        p.flight_logs = sorted((tmp_path / "state").rglob("flight_*.ulg"))  # the autopilot's ULogs
        return p

    return run


def test_takeoff_and_land(flight, judge_log):
    p = flight("takeoff_and_land")
    out = p.stdout
    for line in ("arming", "taking off", "landing", "landed and disarmed: OK"):
        assert line in out, _tail(p)
    alt = float(re.search(rf"in the air at {NUM} m", out).group(1))
    # the script waits for a relative altitude above 1.5 m and prints it to 2 decimals: 1.50 is a pass
    assert alt >= 1.5, _tail(p)
    assert_flew_clean(p, judge_log)


def assert_flew_clean(p: subprocess.CompletedProcess, judge_log) -> dict:
    """Issue 8's judgement from the onboard log: within MPC_TILTMAX_AIR (45 deg, default), no rotor
    saturated longer than 0.5 s, and no failure-detector, failsafe or link-loss STATUSTEXT (MAVSDK prints
    them)."""
    assert len(p.flight_logs) == 1, p.flight_logs
    log = judge_log(p.flight_logs[0])
    assert log["max_tilt_deg"] <= 45.0, log
    assert log["saturated_s"] <= 0.5, log
    for bad in ("failure detected", "Failsafe", "termination", "lost"):
        assert bad not in p.stdout, _tail(p)
    return log


def test_offboard_position_steps(flight, judge_log):
    # MAVSDK's offboard_position_ned example as a mission script: steps of 5 m and 10 m with a 90 deg
    # yaw step, given as bare position setpoints; the shaping layer makes them flyable.
    p = flight("offboard_steps")
    out = p.stdout
    assert "starting offboard" in out and out.count("  reached, heading") == 3, _tail(p)
    assert "landed and disarmed" in out and OK.search(out), _tail(p)
    log = assert_flew_clean(p, judge_log)
    assert log["nav_states"][:2] == [4, 14] and log["nav_states"][-1] == 18, log  # LOITER, OFFBOARD, .., LAND


def test_paper_reach(flight):
    p = flight("paper_reach")
    out = p.stdout
    m = re.search(rf"final end-effector error {NUM} mm", out)
    assert m, _tail(p)
    assert float(m.group(1)) <= 2.0, _tail(p)
    assert "landed and disarmed" in out and OK.search(out), _tail(p)


def test_ee_square(flight):
    p = flight("ee_square")
    out = p.stdout
    corners = re.findall(rf"corner ([1-4]) at NED \([^)]*\): reached, best end-effector error {NUM} mm; "
                         rf"end of the hold: end-effector error {NUM} mm", out)
    assert [c for c, _, _ in corners] == ["1", "2", "3", "4"], _tail(p)
    assert all(float(best) <= 5.0 for _, best, _ in corners), _tail(p)
    # At the end of each 2 s hold the end-effector is within a few mm (it may still be settling
    # from the overshoot after the 0.3 m step: up to ~6 mm seen); far more is a control problem.
    assert all(float(end) <= 15.0 for _, _, end in corners), _tail(p)
    assert "mission finished; landing" in out and "landed and disarmed" in out and OK.search(out), _tail(p)


def test_offboard_ee(flight):
    p = flight("offboard_ee")
    out = p.stdout
    assert "DO_SET_MODE OFFBOARD [129, 6, 0]: ACCEPTED" in out, _tail(p)
    assert "in OFFBOARD; moving the end-effector along the line" in out, _tail(p)
    m = re.search(rf"end of the line: end-effector error {NUM} mm", out)
    assert m and float(m.group(1)) <= 5.0, _tail(p)
    assert "offboard-loss failsafe: HOLD after" in out, _tail(p)
    assert "landed and disarmed" in out and OK.search(out), _tail(p)


def test_takeoff_and_land_grpc(flight):
    p = flight("takeoff_and_land_grpc")
    out = p.stdout
    for line in ("starting mavsdk_server", "connected;", "arming", "taking off", "landing",
                 "landed and disarmed: OK"):
        assert line in out, _tail(p)
