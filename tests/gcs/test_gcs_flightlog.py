"""The paper's figures from any flight: a record from a synthetic tlog and from a synthetic amv-sim folder,
through `amv-gcs log plot` and `log export`."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gcs.cli import main
from gcs.flightlog import LogError, final_error, load_record, record_from_tlog
from gcs.plots import FIGURE_FILES, OVERVIEW_FILE, load_timeseries_csv, save_timeseries_csv
from gcs.tlog import TlogWriter
from mavlink_dialect import Codec, mavlink as M

N = 300
DT_US = 50_000
T0_US = 7_000_000  # the vehicle's time_usec of the first sample
BOOT_US = 2_500_000  # time_boot_ms counts from here: a different clock from time_usec
WALL0_US = 1_797_000_000_000_000
NAN = math.nan


def truth(k: int) -> dict:
    t = k * DT_US * 1e-6
    decay = math.exp(-t / 3)
    err = 0.05 * decay + 0.001 if k < N - 40 else NAN  # the last 2 s: no target (landing)
    return {"t": t, "ee_n": 0.77 - 0.05 * decay, "quad_d": -1.5 + 0.3 * decay, "roll": 0.02 * math.sin(t),
            "q1": 0.4 * (1 - decay), "tau1": 0.1 + 0.05 * decay, "err": err, "yaw": 0.3 * (1 - decay)}


def write_synthetic_tlog(path: Path, n: int = N) -> Path:
    """What the vehicle sends each cycle, in its order (LOCAL_POSITION_NED and ATTITUDE first, on the boot
    clock; the dialect messages on time_usec), plus our own frames and a second vehicle's, at a wall
    clock 4x slower than the vehicle's (lockstep)."""
    v, other, gcs = Codec(9, 1), Codec(3, 1), Codec(255, 190)
    with TlogWriter(path) as w:
        for k in range(n):
            g = truth(k)
            vt = T0_US + k * DT_US
            boot_ms = (vt - BOOT_US) // 1000
            wall = WALL0_US + k * DT_US // 4
            has = math.isfinite(g["err"])
            cy, sy = math.cos(g["yaw"] / 2), math.sin(g["yaw"] / 2)
            msgs = [
                M.MAVLink_heartbeat_message(2, 12, 129, 3 << 24 | 4 << 16, 4, 3) if k % 20 == 0 else None,
                M.MAVLink_local_position_ned_message(boot_ms, 0.5, -0.5, g["quad_d"], 0, 0, 0),
                M.MAVLink_attitude_message(boot_ms, g["roll"], 0.01, g["yaw"], 0, 0, 0),
                M.MAVLink_end_effector_state_message(
                    vt, [g["ee_n"], -0.5, -1.38], [cy, 0, 0, sy], [0.77, -0.5, -1.38] if has else [NAN] * 3,
                    0.0 if has else NAN, 0.0 if has else NAN, g["err"], 0.001 if has else NAN, 2 if has else 0),
                M.MAVLink_arm_joint_state_message(vt, 2, [g["q1"], -g["q1"], NAN, NAN], [0, 0, NAN, NAN],
                                                  [g["tau1"], -0.02, NAN, NAN]),
            ]
            for i, m in enumerate(x for x in msgs if x is not None):
                w.write(v.pack(m), time_us=wall + 3 * i)
            if k % 20 == 5:
                w.write(gcs.pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)), sent=True, time_us=wall + 100)
                w.write(other.pack(M.MAVLink_local_position_ned_message(1, 99, 99, 99, 0, 0, 0)), time_us=wall + 200)
    return path


@pytest.fixture(scope="module")
def tlog(tmp_path_factory) -> Path:
    return write_synthetic_tlog(tmp_path_factory.mktemp("log") / "synthetic.tlog")


def test_record_from_tlog_aligns_every_message_on_the_vehicle_clock(tlog):
    rec = record_from_tlog(tlog)  # vehicle 9 picked: the one with autopilot HEARTBEATs
    assert rec["time_s"] == pytest.approx(np.arange(N) * DT_US * 1e-6)
    g = [truth(k) for k in range(N)]
    # LOCAL_POSITION_NED / ATTITUDE carry time_boot_ms: mapped onto time_usec, each row gets its own cycle's
    assert np.allclose(rec["quad_d_m"], [x["quad_d"] for x in g], atol=1e-6)
    assert np.allclose(rec["quad_roll_rad"], [x["roll"] for x in g], atol=1e-6)
    assert np.allclose(rec["q1_rad"], [x["q1"] for x in g], atol=1e-6)
    assert np.allclose(rec["tau1_nm"], [x["tau1"] for x in g], atol=1e-6)
    assert np.allclose(rec["ee_n_m"], [x["ee_n"] for x in g], atol=1e-6)
    assert np.allclose(rec["ee_yaw_rad"], [x["yaw"] for x in g], atol=1e-5)
    assert np.allclose(rec["ee_pos_err_m"], [x["err"] for x in g], atol=1e-7, equal_nan=True)
    assert np.all(np.isnan(rec["ee_target_n_m"][-40:])) and np.all(rec["ee_target_n_m"][:-40] == pytest.approx(0.77))
    assert np.all(rec["quad_n_m"] == pytest.approx(0.5))  # never the other vehicle's 99
    last, mean = final_error(rec)
    assert last == pytest.approx(g[N - 41]["err"], rel=1e-5)
    assert mean == pytest.approx(np.mean([x["err"] for x in g[N - 41 - 100: N - 40]]), rel=1e-5)


def test_log_plot_from_a_tlog(tlog, tmp_path, capsys):
    rc = main(["log", "plot", str(tlog), "--out", str(tmp_path / "figs")])
    out = capsys.readouterr().out
    assert rc == 0, out
    for name in (*FIGURE_FILES, OVERVIEW_FILE):
        assert (tmp_path / "figs" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert f"{N} samples over 14.9 s; 9 figures written" in out
    assert "skipped" not in out
    assert "final end-effector position error" in out and "mean of the last 5 s" in out


def test_log_export_writes_the_record(tlog, tmp_path, capsys):
    rc = main(["log", "export", str(tlog), "--csv", str(tmp_path / "r.csv")])
    assert rc == 0
    back = load_timeseries_csv(tmp_path / "r.csv")
    rec = record_from_tlog(tlog)
    assert list(back) == list(rec)
    for k in rec:
        assert np.array_equal(back[k], rec[k], equal_nan=True), k
    assert f"{N} rows x {len(rec)} columns" in capsys.readouterr().out


def amv_sim_folder(path: Path) -> Path:
    """What amv-sim / amv-sitl --out write, minimally: timeseries.csv (+ metrics.json)."""
    path.mkdir()
    t = np.linspace(0, 20, 400)
    decay = np.exp(-t / 2)
    rec = {"time_s": t, "ee_pos_err_m": 0.3 * decay + 1e-4, "ee_att_err_rad": 0.2 * decay}
    for axis, target in zip("ned", (0.77, -0.5, -1.38)):
        rec[f"ee_{axis}_m"] = target + 0.2 * decay
        rec[f"ee_target_{axis}_m"] = np.full_like(t, target)
        rec[f"quad_{axis}_m"] = target + 0.1 + 0 * t
        rec[f"quad_ref_{axis}_m"] = np.full_like(t, target + 0.1)
    for a in ("roll", "pitch", "yaw"):
        rec[f"ee_{a}_rad"] = 0.1 * decay
        rec[f"quad_{a}_rad"] = 0.05 * decay
    rec.update(q1_rad=0.4 * (1 - decay), q2_rad=-0.4 * (1 - decay), tau1_nm=0.1 + 0 * t, tau2_nm=-0.1 + 0 * t)
    for i in range(4):
        rec[f"rotor{i}_cmd"] = 0.5 + 0.1 * decay
    save_timeseries_csv(rec, path / "timeseries.csv")
    (path / "metrics.json").write_text("{}\n")
    return path


def test_log_plot_from_an_amv_sim_folder(tmp_path, capsys):
    folder = amv_sim_folder(tmp_path / "run")
    rc = main(["log", "plot", str(folder), "--out", str(tmp_path / "figs"), "--title", "synthetic run"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert f"amv-sim folder {folder}: 400 samples over 20.0 s; 9 figures written" in out
    assert "skipped: fig05" not in out and (tmp_path / "figs" / "fig06_quad_position.png").is_file()
    rec, source = load_record(folder / "timeseries.csv")
    assert source.startswith("time series") and rec["time_s"].size == 400
    assert main(["log", "export", str(folder), "--csv", str(tmp_path / "copy.csv")]) == 0
    assert list(load_timeseries_csv(tmp_path / "copy.csv")) == list(rec)


@pytest.mark.parametrize("make,message", [
    (lambda p: p, "no such file or folder"),
    (lambda p: (p.mkdir(), p)[1], "a folder without timeseries.csv"),
    (lambda p: (p.write_text("just text\n"), p)[1], "not a MAVLink telemetry log"),
    (lambda p: (p.with_suffix(".csv").write_text("a,b\n1,2\n"), p.with_suffix(".csv"))[1], "no time_s column"),
])
def test_log_plot_bad_inputs_are_one_line_exit_2(tmp_path, capsys, make, message):
    path = make(tmp_path / "thing")
    rc = main(["log", "plot", str(path), "--out", str(tmp_path / "figs")])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and err.count("\n") == 1, err


def test_log_with_only_heartbeats_has_nothing_to_plot(tmp_path):
    c = Codec(1, 1)
    with TlogWriter(tmp_path / "hb.tlog") as w:
        for i in range(5):
            w.write(c.pack(M.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)), time_us=WALL0_US + i * 1000)
    with pytest.raises(LogError, match="nothing to plot"):
        record_from_tlog(tmp_path / "hb.tlog")
