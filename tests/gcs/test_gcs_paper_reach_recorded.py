"""The issue's acceptance: a recorded flight of missions/paper_reach.py plots to figures whose
final end-effector error matches what the script printed (both the mean of the last 5 s of the
end-effector task: single samples jitter by about a millimetre with the sensor noise)."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
INSTANCE = 6


def _ports_free(i: int) -> bool:
    for kind, port in ((socket.SOCK_STREAM, 4560 + i), (socket.SOCK_DGRAM, 14580 + i),
                       (socket.SOCK_DGRAM, 18570 + i), (socket.SOCK_DGRAM, 14540 + i), (socket.SOCK_DGRAM, 14550)):
        s = socket.socket(socket.AF_INET, kind)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
        finally:
            s.close()
    return True


@pytest.mark.timeout(600)
def test_recorded_paper_reach_plots_to_the_error_the_script_printed(tmp_path):
    if not _ports_free(INSTANCE):
        pytest.skip(f"ports of instance {INSTANCE} or UDP 14550 are busy")
    driver = f"{sys.executable} {ROOT / 'tests' / 'gcs' / 'paper_reach_recorded.py'} {INSTANCE} {tmp_path}"
    r = subprocess.run([sys.executable, "-m", "sim.launcher", "--instance", str(INSTANCE), "--lockstep-max",
                        "--params-file", str(tmp_path / "p.params"), "--run", driver],
                       cwd=ROOT, capture_output=True, text=True, timeout=560)
    out = (tmp_path / "paper_reach.out").read_text() if (tmp_path / "paper_reach.out").exists() else r.stdout
    assert r.returncode == 0, out + r.stderr[-2000:]
    m = re.search(r"final end-effector error ([0-9.]+) mm \(mean of the last 5 s; last sample ([0-9.]+) mm\)", out)
    assert m, out
    printed_mean = float(m.group(1))
    assert printed_mean <= 2.0
    from gcs.cli import main as gcs_main

    figs = tmp_path / "figs"
    assert gcs_main(["--sysid", str(INSTANCE + 1), "log", "plot", str(tmp_path / "flight.tlog"),
                     "--out", str(figs)]) == 0
    assert (figs / "fig04_ee_position_error.png").exists() and (figs / "fig10_ee_position.png").exists()
    from gcs.flightlog import final_error, load_record

    rec, _ = load_record(tmp_path / "flight.tlog", INSTANCE + 1)
    plotted_mean_mm = final_error(rec)[1] * 1000.0
    assert plotted_mean_mm == pytest.approx(printed_mean, abs=0.5)
