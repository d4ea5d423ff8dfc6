"""Onboard ULogs: pyulog's ulog_info reads them, and `amv-gcs log plot` draws the paper's
figures from one, with the same final error as the in-process run's own record."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from gcs.flightlog import final_error, record_from_ulog
from sim.cli import main as sim_main


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ulog_run")
    assert sim_main(["paper", "--gains", "tuned", "--inertia", "realistic", "--duration", "8", "--no-figures",
                     "--ulog", "--out", str(out)]) == 0
    return out


def test_ulog_info_reads_the_onboard_log(sim_run):
    exe = shutil.which("ulog_info") or str((sys.prefix + "/bin/ulog_info"))
    r = subprocess.run([exe, str(sim_run / "ulog" / "flight_001.ulg")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "vehicle_local_position" in r.stdout and "end_effector_state" in r.stdout
    assert "sys_name: AMV" in r.stdout


def test_log_plot_of_a_ulog_matches_the_run_record(sim_run, tmp_path):
    from gcs.cli import main as gcs_main
    from gcs.plots import load_timeseries_csv

    rec = record_from_ulog(sim_run / "ulog" / "flight_001.ulg")
    ref = load_timeseries_csv(sim_run / "timeseries.csv")
    # the ULog logs the estimate at 50 Hz, the run record the truth at 100 Hz: same final error within noise
    assert final_error(rec)[1] == pytest.approx(final_error(ref)[1], abs=1e-3)
    assert gcs_main(["log", "plot", str(sim_run / "ulog" / "flight_001.ulg"), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "fig04_ee_position_error.png").stat().st_size > 5000
    assert (tmp_path / "fig06_quad_position.png").exists()


def test_a_damaged_ulog_is_one_line_and_exit_code(tmp_path, capsys):
    from gcs.cli import main as gcs_main

    bad = tmp_path / "bad.ulg"
    bad.write_bytes(b"ULog\x01\x12\x35\x01" + b"\x00" * 3)
    rc = gcs_main(["log", "plot", str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and len(err.splitlines()) == 1
