"""Tests for gcs.plots: CSV round-trip, the paper-frame conversions and the figure set."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

from gcs.plots import (
    FIGURE_FILES,
    OVERVIEW_FILE,
    FigureSet,
    _euler_ned_to_paper,
    _figure_specs,
    _ned_to_paper_xyz,
    load_timeseries_csv,
    save_timeseries_csv,
    write_paper_figures,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ALL_FILES = (*FIGURE_FILES, OVERVIEW_FILE)
QUAD_REF_COLUMNS = ("quad_ref_n_m", "quad_ref_e_m", "quad_ref_d_m")


def synthetic_record(n_rows: int = 2000, duration_s: float = 20.0) -> dict[str, np.ndarray]:
    """A flight converging exponentially to a hover at 2 m altitude (NED d = -2)."""
    t = np.linspace(0.0, duration_s, n_rows)
    decay = np.exp(-t / 2.0)
    rng = np.random.default_rng(0)
    noise = 1e-4 * rng.standard_normal(n_rows)
    rec: dict[str, np.ndarray] = {"time_s": t}
    for axis, target in zip("ned", (1.0, 0.5, -1.5)):
        rec[f"ee_target_{axis}_m"] = np.full(n_rows, target)
        rec[f"ee_{axis}_m"] = target + 0.3 * decay + noise
    for axis, target in zip(("roll", "pitch", "yaw"), (0.0, 0.05, 0.3)):
        rec[f"ee_target_{axis}_rad"] = np.full(n_rows, target)
        rec[f"ee_{axis}_rad"] = target + 0.2 * decay
    rec["ee_pos_err_m"] = np.sqrt(3.0) * 0.3 * decay + np.abs(noise)
    rec["ee_att_err_rad"] = 0.2 * np.sqrt(3.0) * decay
    for axis, target in zip("ned", (0.8, 0.5, -2.0)):
        rec[f"quad_ref_{axis}_m"] = np.full(n_rows, target)
        rec[f"quad_{axis}_m"] = target + 0.4 * decay
    rec["quad_roll_rad"] = 0.05 * decay * np.sin(3 * t)
    rec["quad_pitch_rad"] = 0.1 * decay
    rec["quad_yaw_rad"] = 0.3 * (1 - decay)
    rec["quad_roll_sp_rad"] = 0.05 * decay * np.sin(3 * t + 0.2)
    rec["quad_pitch_sp_rad"] = 0.1 * decay
    rec["quad_yaw_ref_rad"] = np.full(n_rows, 0.3)
    rec["q1_ref_rad"] = np.full(n_rows, 0.4)
    rec["q2_ref_rad"] = np.full(n_rows, -0.6)
    rec["q1_rad"] = 0.4 * (1 - decay)
    rec["q2_rad"] = -0.6 * (1 - decay)
    rec["tau1_nm"] = 0.2 + 0.1 * decay
    rec["tau2_nm"] = -0.05 * decay
    for i in range(4):
        rec[f"rotor{i}_cmd"] = np.clip(0.55 + 0.1 * decay * (-1) ** i, 0.0, 1.0)
    return rec


def assert_valid_png(path: Path) -> None:
    assert path.is_file(), path
    assert path.stat().st_size > 0, path
    with path.open("rb") as f:
        assert f.read(8) == PNG_MAGIC, path


@pytest.fixture(scope="module")
def record() -> dict[str, np.ndarray]:
    return synthetic_record()


def test_full_record_writes_all_nine_pngs(record: dict[str, np.ndarray], tmp_path: Path) -> None:
    figures_before = plt.get_fignums()
    result = write_paper_figures(record, tmp_path / "figs", title="synthetic hover")
    assert isinstance(result, FigureSet)
    assert result.skipped == []
    assert [p.name for p in result.written] == list(ALL_FILES)
    for name in ALL_FILES:
        assert_valid_png(tmp_path / "figs" / name)
    assert plt.get_fignums() == figures_before


def test_csv_round_trip_is_exact(record: dict[str, np.ndarray], tmp_path: Path) -> None:
    rec = {name: values.copy() for name, values in record.items()}
    rec["ee_pos_err_m"][7] = np.nan
    rec["time_s"][3] = 1.0 / 3.0
    path = tmp_path / "flight.csv"
    save_timeseries_csv(rec, path)
    loaded = load_timeseries_csv(path)
    assert list(loaded) == list(rec)
    for name in rec:
        assert np.array_equal(loaded[name], rec[name], equal_nan=True), name
    assert np.isnan(loaded["ee_pos_err_m"][7])
    assert loaded["time_s"][3] == 1.0 / 3.0


def test_csv_empty_cell_reads_as_nan(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    path.write_text("time_s,quad_n_m,quad_e_m\n0.0,1.5,\n0.1,,2.25\n")
    loaded = load_timeseries_csv(path)
    assert list(loaded) == ["time_s", "quad_n_m", "quad_e_m"]
    assert np.array_equal(loaded["time_s"], [0.0, 0.1])
    assert np.array_equal(loaded["quad_n_m"], [1.5, np.nan], equal_nan=True)
    assert np.array_equal(loaded["quad_e_m"], [np.nan, 2.25], equal_nan=True)


def test_record_without_references_still_writes_fig06(
    record: dict[str, np.ndarray], tmp_path: Path
) -> None:
    rec = {name: v for name, v in record.items() if name not in QUAD_REF_COLUMNS}
    specs = _figure_specs(rec)
    fig06 = specs["fig06_quad_position.png"]
    assert fig06 is not None
    assert all(not s.reference for panel in fig06.panels for s in panel.series)

    result = write_paper_figures(rec, tmp_path)
    assert "fig06_quad_position.png" not in result.skipped
    assert_valid_png(tmp_path / "fig06_quad_position.png")


def test_record_without_quad_north_skips_fig06(
    record: dict[str, np.ndarray], tmp_path: Path
) -> None:
    rec = {name: v for name, v in record.items() if name != "quad_n_m"}
    result = write_paper_figures(rec, tmp_path)
    assert result.skipped == ["fig06_quad_position.png"]
    assert not (tmp_path / "fig06_quad_position.png").exists()
    assert {p.name for p in result.written} == set(ALL_FILES) - {"fig06_quad_position.png"}


def test_telemetry_only_record_skips_what_it_cannot_draw(tmp_path: Path) -> None:
    t = np.linspace(0.0, 1.0, 50)
    rec = {"time_s": t, "quad_n_m": t, "quad_e_m": -t, "quad_d_m": -2.0 + 0 * t}
    result = write_paper_figures(rec, tmp_path)
    assert [p.name for p in result.written] == ["fig06_quad_position.png", OVERVIEW_FILE]
    assert set(result.skipped) == set(FIGURE_FILES) - {"fig06_quad_position.png"}


def test_record_without_time_skips_everything(tmp_path: Path) -> None:
    result = write_paper_figures({"quad_n_m": np.zeros(3)}, tmp_path)
    assert result.written == []
    assert set(result.skipped) == set(ALL_FILES)


def test_mismatched_column_length_raises(record: dict[str, np.ndarray], tmp_path: Path) -> None:
    rec = dict(record, tau1_nm=np.zeros(5))
    with pytest.raises(ValueError, match="tau1_nm"):
        write_paper_figures(rec, tmp_path)


def test_position_conversion_ned_to_paper() -> None:
    x, y, z = _ned_to_paper_xyz(np.array([1.0]), np.array([0.5]), np.array([-2.0]))
    assert x[0] == 1.0
    assert y[0] == -0.5
    assert z[0] == 2.0


def test_angle_conversion_ned_to_paper() -> None:
    roll, pitch, yaw = _euler_ned_to_paper(np.array([0.2]), np.array([0.1]), np.array([0.3]))
    assert roll[0] == 0.2
    assert pitch[0] == -0.1
    assert yaw[0] == -0.3


def test_fig06_data_is_in_paper_frame(record: dict[str, np.ndarray]) -> None:
    fig06 = _figure_specs(record)["fig06_quad_position.png"]
    assert fig06 is not None
    x_panel, y_panel, z_panel = fig06.panels
    assert (x_panel.ylabel, y_panel.ylabel, z_panel.ylabel) == (
        "x north [m]",
        "y west [m]",
        "z up [m]",
    )
    z_ref = next(s for s in z_panel.series if s.reference).values
    z_act = next(s for s in z_panel.series if not s.reference).values
    assert np.all(z_ref == 2.0)
    assert np.array_equal(z_act, -record["quad_d_m"])
    y_act = next(s for s in y_panel.series if not s.reference).values
    assert np.array_equal(y_act, -record["quad_e_m"])


def test_fig07_angles_are_paper_frame_degrees(record: dict[str, np.ndarray]) -> None:
    fig07 = _figure_specs(record)["fig07_quad_attitude.png"]
    assert fig07 is not None
    roll_panel, pitch_panel, yaw_panel = fig07.panels
    pitch = next(s for s in pitch_panel.series if not s.reference).values
    assert np.allclose(pitch, -np.degrees(record["quad_pitch_rad"]))
    roll = next(s for s in roll_panel.series if not s.reference).values
    assert np.allclose(roll, np.degrees(record["quad_roll_rad"]))
