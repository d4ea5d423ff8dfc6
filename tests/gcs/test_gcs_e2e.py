"""End to end against the real stack: the launcher runs tests/gcs/gcs_e2e_driver.py, which flies
arm / takeoff / ee goto --wait / land with `amv-gcs` while `amv-gcs log record` records the flight;
then the recorded tlog is plotted and its final end-effector error compared with what `ee goto --wait`
printed."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli import main
from gcs.plots import FIGURE_FILES, OVERVIEW_FILE
from gcs.tlog import read_tlog

REPO = Path(__file__).resolve().parents[2]
INSTANCE = 8
SYSID = INSTANCE + 1
MEAN = re.compile(r"mean of the last 5 s(?: of the end-effector task)?: ([0-9.]+) mm")

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def _free(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:  # as the launcher checks (TIME_WAIT of a previous run is fine)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
            return True
        except OSError:
            return False


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    busy = [p for k, p in ((socket.SOCK_STREAM, 4560 + INSTANCE), (socket.SOCK_DGRAM, 14550),
                           (socket.SOCK_DGRAM, 14540 + INSTANCE), (socket.SOCK_DGRAM, 14580 + INSTANCE),
                           (socket.SOCK_DGRAM, 18570 + INSTANCE)) if not _free(k, p)]
    if busy:
        pytest.skip(f"ports of instance {INSTANCE} or the GCS port busy: {busy}")
    out = tmp_path_factory.mktemp("e2e")
    env = dict(os.environ, XDG_STATE_HOME=str(out / "state"))  # the launcher keeps parameters there
    driver = f"{sys.executable} {REPO / 'tests' / 'gcs' / 'gcs_e2e_driver.py'} {out / 'run'} --sysid {SYSID}"
    p = subprocess.run([sys.executable, "-m", "sim.launcher", "--instance", str(INSTANCE), "--lockstep-max",
                        "--run", driver], cwd=REPO, env=env, capture_output=True, text=True, timeout=200)
    steps_file = out / "run" / "steps.json"
    steps = json.loads(steps_file.read_text()) if steps_file.exists() else []
    return p, steps, out / "run"


def test_flight_steps_all_succeed(flight):
    p, steps, _ = flight
    names = [s["name"] for s in steps]
    assert names == ["arm", "takeoff", "ee goto", "land", "log record"], (p.stdout[-3000:], p.stderr[-3000:])
    for s in steps:
        assert s["rc"] == 0, s
    assert p.returncode == 0, p.stderr[-3000:]
    by = {s["name"]: s for s in steps}
    assert by["arm"]["stdout"] == f"vehicle {SYSID}: armed\n"
    assert by["takeoff"]["stdout"].startswith(f"vehicle {SYSID}: takeoff complete")
    assert by["land"]["stdout"] == f"vehicle {SYSID}: landed\n"
    assert "frames (" in by["log record"]["stdout"]


def test_recorded_flight_plots_with_the_error_ee_goto_printed(flight, tmp_path, capsys):
    _, steps, run_dir = flight
    goto = next(s for s in steps if s["name"] == "ee goto")
    assert goto["rc"] == 0, goto
    printed = float(MEAN.search(goto["stdout"]).group(1))
    assert printed < 5.0, goto["stdout"]  # the goto waited for 2 mm before its 15 s hold
    tlog = run_dir / "flight.tlog"
    recs = list(read_tlog(tlog))
    assert any(r.sent for r in recs) and sum(not r.sent for r in recs) > 1000
    rc = main(["log", "plot", str(tlog), "--out", str(tmp_path / "figs")])
    out = capsys.readouterr().out
    assert rc == 0, out
    for name in (*FIGURE_FILES, OVERVIEW_FILE):
        assert (tmp_path / "figs" / name).is_file(), name
    assert "skipped" not in out
    plotted = float(MEAN.search(out).group(1))
    assert abs(plotted - printed) <= 0.5, (goto["stdout"], out)
