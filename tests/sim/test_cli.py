"""amv-sim: outputs of a run, and one-line errors with exit code 2 for every bad argument."""

from __future__ import annotations

import json
import os

import pytest

from sim.cli import main

REQUIRED_METRICS = ("ee_pos_err_m", "ee_att_err_rad", "t_settle_1cm_s", "t_settle_1mm_s", "max_tilt_deg",
                    "rotor_saturation_frac", "sim_time_s", "wall_time_s", "real_time_factor")


def test_a_short_run_writes_metrics_timeseries_and_all_figures(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["paper", "--gains", "tuned", "--inertia", "realistic", "--duration", "2", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for k in REQUIRED_METRICS:
        assert k in m
    assert m["sim_time_s"] == pytest.approx(2.0)
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time_s" and "ee_pos_err_m" in header and "tau1_nm" in header and "rotor3_cmd" in header
    for n in range(4, 12):
        assert len(list(out.glob(f"fig{n:02d}_*.png"))) == 1
    assert (out / "overview.png").stat().st_size > 10_000
    assert "EE error" in capsys.readouterr().out


@pytest.mark.parametrize("argv, words", [
    (["paper", "--gains", "fast"], "unknown gain preset 'fast'"),
    (["paper", "--inertia", "heavy"], "unknown vehicle preset 'heavy'"),
    (["paper", "--state", "guess"], "unknown state source 'guess'"),
    (["paper", "--duration", "-5"], "--duration must be a positive number"),
    (["paper", "--duration", "nan"], "--duration must be a positive number"),
    (["paper", "--duration", "abc"], "--duration"),
    (["paper", "--seed", "-1"], "--seed must be >= 0"),
    (["paper", "--set", "NOPE=1"], "unknown parameter 'NOPE'"),
    (["paper", "--set", "ATT_RP_P=1e9"], "ATT_RP_P"),
    (["paper", "--set", "ATT_RP_P"], "NAME=VALUE"),
    (["paper", "--bogus"], "No such option"),
    (["fly"], "No such command"),
])
def test_bad_arguments_give_one_line_and_exit_code_2(tmp_path, capsys, argv, words):
    rc = main(argv + (["--out", str(tmp_path / "o")] if argv[0] == "paper" else []))
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("amv-sim: error:")
    assert words in err
    assert "Traceback" not in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_unwritable_out_dir_is_a_one_line_error(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    assert main(["paper", "--duration", "1", "--out", str(ro / "x")]) == 2
    assert "cannot create output directory" in capsys.readouterr().err


def test_out_path_that_is_a_file_is_a_one_line_error(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["paper", "--duration", "1", "--out", str(f / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot create output directory" in err


def test_video_renders_offscreen_to_an_mp4(tmp_path):
    """--video: MuJoCo's renderer with no display (EGL), one frame per 1/30 s of flight."""
    import subprocess
    import sys

    imageio = pytest.importorskip("imageio.v2")
    out = tmp_path / "v"
    out.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    env["MUJOCO_GL"] = "egl"
    r = subprocess.run([sys.executable, "-m", "sim.cli", "paper", "--duration", "1", "--no-figures",
                        "--out", str(out), "--video", str(out / "f.mp4")], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    reader = imageio.get_reader(str(out / "f.mp4"))
    frames = reader.count_frames()
    assert 25 <= frames <= 35
    frame = reader.get_data(frames // 2)
    assert frame.shape == (480, 640, 3) and frame.std() > 5  # a rendered scene, not a blank frame


def test_video_path_must_be_an_mp4(tmp_path, capsys):
    assert main(["paper", "--duration", "1", "--out", str(tmp_path / "o"), "--video", str(tmp_path / "f.avi")]) == 2
    assert "--video must name an .mp4 file" in capsys.readouterr().err


def test_ulog_of_an_in_process_run_reads_in_pyulog(tmp_path):
    """amv-sim --ulog writes the same onboard ULog as the autopilot process."""
    pyulog = pytest.importorskip("pyulog")
    out = tmp_path / "u"
    assert main(["paper", "--duration", "2", "--no-figures", "--ulog", "--out", str(out)]) == 0
    log = pyulog.ULog(str(out / "ulog" / "flight_001.ulg"))
    pos = log.get_dataset("vehicle_local_position").data
    assert len(pos["timestamp"]) >= 20  # PX4's 100 ms interval for 2 s
    assert pos["z"][0] == pytest.approx(-2.0, abs=1e-3)  # the hover keyframe, NED
    ee = log.get_dataset("end_effector_state").data
    assert ee["target[1]"][0] == pytest.approx(-0.5)
