"""Flight-record CSV I/O and the paper's Figures 4-11 as PNG files.

A flight record is a ``dict[str, numpy.ndarray]`` of equal-length 1-D float arrays whose column
names carry units and frames (positions in NED, angles ZYX Euler in NED/FRD). The figures are
drawn in the paper's world frame, x north, y west, z up: positions go through
``sitl.frames.vec_ned_to_world`` and Euler angles through ``_euler_ned_to_paper``.

Drawn by ``write_paper_figures``:

- ``fig04_ee_position_error.png``  EE position error norm, linear and log y
- ``fig05_ee_attitude_error.png``  EE attitude error (geodesic angle), linear and log y
- ``fig06_quad_position.png``      quadrotor x, y, z with the CLIK references dashed
- ``fig07_quad_attitude.png``      quadrotor roll, pitch, yaw [deg] with setpoints dashed
- ``fig08_joint_torques.png``      arm joint torques tau1, tau2 [N m]
- ``fig09_joint_angles.png``       arm joint angles q1, q2 [deg] with references dashed
- ``fig10_ee_position.png``        EE x, y, z with the target dashed
- ``fig11_ee_attitude.png``        EE roll, pitch, yaw [deg] with the target dashed
- ``overview.png``                 3x3 page: Figures 4-11 small plus the rotor commands

A figure needs ``time_s`` and all of its actual (solid) series; otherwise it is skipped and its
file name is listed in ``FigureSet.skipped``. Reference (dashed) series are optional.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sitl.frames import vec_ned_to_world

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def _pyplot():
    """matplotlib.pyplot on the Agg backend, imported on first use: reading and writing records
    (and every run with --no-figures) never pays matplotlib's start-up (about 0.3 s)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt

__all__ = [
    "FIGURE_FILES",
    "OVERVIEW_FILE",
    "FigureSet",
    "load_timeseries_csv",
    "save_timeseries_csv",
    "write_paper_figures",
]

Record = Mapping[str, np.ndarray]

DPI = 110
FIGSIZE_IN = (7.0, 4.5)
FIGSIZE_3ROW_IN = (7.0, 6.0)
OVERVIEW_FIGSIZE_IN = (15.0, 11.0)
TIME_COLUMN = "time_s"

FIGURE_FILES: tuple[str, ...] = (
    "fig04_ee_position_error.png",
    "fig05_ee_attitude_error.png",
    "fig06_quad_position.png",
    "fig07_quad_attitude.png",
    "fig08_joint_torques.png",
    "fig09_joint_angles.png",
    "fig10_ee_position.png",
    "fig11_ee_attitude.png",
)
OVERVIEW_FILE = "overview.png"

_POSITION_AXES = (("x", "x north [m]"), ("y", "y west [m]"), ("z", "z up [m]"))
_ANGLE_AXES = (
    ("roll", "roll, about x north [deg]"),
    ("pitch", "pitch, about y west [deg]"),
    ("yaw", "yaw, about z up [deg]"),
)
_ROTOR_COLUMNS = tuple(f"rotor{i}_cmd" for i in range(4))


@dataclass
class FigureSet:
    """Files written by ``write_paper_figures`` and the names of figures it skipped."""

    written: list[Path] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------------------------
# CSV I/O


def save_timeseries_csv(record: Record, path: str | Path) -> Path:
    """Write ``record`` as CSV: a header of column names, then one row per sample.

    Columns keep the record's insertion order; values are written with ``%.17g`` so that
    every float (including NaN and inf) reads back bit-identical.
    """
    names = list(record)
    if not names:
        raise ValueError("record has no columns")
    for name in names:
        if "," in name or "\n" in name or name != name.strip():
            raise ValueError(f"column name {name!r} cannot be written to a CSV header")
    columns = [np.asarray(record[name], dtype=float) for name in names]
    for name, col in zip(names, columns):
        if col.ndim != 1:
            raise ValueError(f"column {name!r} is not 1-D (shape {col.shape})")
        if col.shape != columns[0].shape:
            raise ValueError(
                f"column {name!r} has {col.size} rows, {names[0]!r} has {columns[0].size}"
            )
    path = Path(path)
    np.savetxt(
        path,
        np.column_stack(columns) if columns[0].size else np.empty((0, len(names))),
        fmt="%.17g",
        delimiter=",",
        header=",".join(names),
        comments="",
    )
    return path


def load_timeseries_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a CSV with a header row into ``{column name: float array}``; empty cells -> NaN."""
    path = Path(path)
    with path.open(newline="") as f:
        header = next(csv.reader(f), None)
        has_rows = any(line.strip() for line in f)
    if not header:
        raise ValueError(f"{path}: no header row")
    names = [name.strip() for name in header]
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: duplicate column names in header")
    if not has_rows:
        return {name: np.empty(0) for name in names}
    data = np.genfromtxt(
        path,
        delimiter=",",
        skip_header=1,
        dtype=float,
        filling_values=np.nan,
        invalid_raise=True,
        ndmin=2,
    )
    if data.shape[1] != len(names):
        raise ValueError(f"{path}: {data.shape[1]} data columns but {len(names)} header names")
    return {name: np.ascontiguousarray(data[:, i]) for i, name in enumerate(names)}


# --------------------------------------------------------------------------------------------
# Frame conversion


def _ned_to_paper_xyz(
    n: np.ndarray, e: np.ndarray, d: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NED position components -> paper world (x north, y west, z up)."""
    x, y, z = vec_ned_to_world((np.asarray(n, float), np.asarray(e, float), np.asarray(d, float)))
    return x, y, z


def _euler_ned_to_paper(
    roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles NED/FRD -> paper world/FLU: roll_paper = roll_ned,
    pitch_paper = -pitch_ned, yaw_paper = -yaw_ned (conjugation by diag(1, -1, -1))."""
    return np.asarray(roll, float), -np.asarray(pitch, float), -np.asarray(yaw, float)


# --------------------------------------------------------------------------------------------
# Figure specs: what to draw, independent of how


@dataclass(frozen=True)
class _Series:
    label: str
    values: np.ndarray
    reference: bool = False


@dataclass(frozen=True)
class _Panel:
    short: str
    ylabel: str
    series: tuple[_Series, ...]
    log_y: bool = False


@dataclass(frozen=True)
class _FigureSpec:
    filename: str
    title: str
    overview_ylabel: str
    panels: tuple[_Panel, ...]
    figsize_in: tuple[float, float] = FIGSIZE_IN

    def overview_panels(self) -> tuple[_Panel, ...]:
        log_panels = tuple(p for p in self.panels if p.log_y)
        return log_panels or self.panels


def _column(record: Record, name: str, n_rows: int) -> np.ndarray | None:
    if name not in record:
        return None
    values = np.asarray(record[name], dtype=float)
    if values.ndim != 1 or values.size != n_rows:
        raise ValueError(
            f"column {name!r} has shape {values.shape}, expected ({n_rows},) like {TIME_COLUMN!r}"
        )
    return values


def _triple(
    record: Record, names: Sequence[str], n_rows: int
) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    cols = [_column(record, name, n_rows) for name in names]
    return cols[0], cols[1], cols[2]


def _filled(cols: Sequence[np.ndarray | None], n_rows: int) -> list[np.ndarray]:
    return [np.full(n_rows, np.nan) if c is None else c for c in cols]


def _paper_positions(
    record: Record, names: Sequence[str], n_rows: int
) -> list[np.ndarray | None]:
    cols = _triple(record, names, n_rows)
    converted = _ned_to_paper_xyz(*_filled(cols, n_rows))
    return [None if c is None else v for c, v in zip(cols, converted)]


def _paper_angles_deg(
    record: Record, names: Sequence[str], n_rows: int
) -> list[np.ndarray | None]:
    cols = _triple(record, names, n_rows)
    converted = _euler_ned_to_paper(*_filled(cols, n_rows))
    return [None if c is None else np.degrees(v) for c, v in zip(cols, converted)]


def _error_spec(
    filename: str, title: str, values: np.ndarray | None, label: str, ylabel: str
) -> _FigureSpec | None:
    if values is None:
        return None
    series = (_Series(label, values),)
    return _FigureSpec(
        filename=filename,
        title=title,
        overview_ylabel=ylabel,
        panels=(_Panel(label, ylabel, series), _Panel(label, f"{ylabel} (log)", series, True)),
    )


def _tracking_spec(
    filename: str,
    title: str,
    overview_ylabel: str,
    axes: Sequence[tuple[str, str]],
    actual: Sequence[np.ndarray | None],
    reference: Sequence[np.ndarray | None],
    reference_label: str,
) -> _FigureSpec | None:
    if any(a is None for a in actual):
        return None
    panels = []
    for (short, ylabel), act, ref in zip(axes, actual, reference):
        series = [_Series("actual", act)]
        if ref is not None:
            series.append(_Series(reference_label, ref, reference=True))
        panels.append(_Panel(short, ylabel, tuple(series)))
    return _FigureSpec(
        filename=filename,
        title=title,
        overview_ylabel=overview_ylabel,
        panels=tuple(panels),
        figsize_in=FIGSIZE_3ROW_IN if len(panels) >= 3 else FIGSIZE_IN,
    )


def _figure_specs(record: Record) -> dict[str, _FigureSpec | None]:
    """Figure file name -> what to draw in the paper frame, or None if a required column is absent."""
    if TIME_COLUMN not in record:
        return {name: None for name in FIGURE_FILES}
    time_s = np.asarray(record[TIME_COLUMN], dtype=float)
    if time_s.ndim != 1:
        raise ValueError(f"column {TIME_COLUMN!r} is not 1-D (shape {time_s.shape})")
    n_rows = time_s.size

    def col(name: str) -> np.ndarray | None:
        return _column(record, name, n_rows)

    def deg(name: str) -> np.ndarray | None:
        values = col(name)
        return None if values is None else np.degrees(values)

    f4, f5, f6, f7, f8, f9, f10, f11 = FIGURE_FILES
    return {
        f4: _error_spec(
            f4, "Fig. 4  EE position error", col("ee_pos_err_m"), "|e_p|", "|e_p| [m]"
        ),
        f5: _error_spec(
            f5, "Fig. 5  EE attitude error", col("ee_att_err_rad"), "|e_o|", "|e_o| [rad]"
        ),
        f6: _tracking_spec(
            f6,
            "Fig. 6  Quadrotor position",
            "position [m] (x N, y W, z up)",
            _POSITION_AXES,
            _paper_positions(record, ("quad_n_m", "quad_e_m", "quad_d_m"), n_rows),
            _paper_positions(record, ("quad_ref_n_m", "quad_ref_e_m", "quad_ref_d_m"), n_rows),
            "CLIK reference",
        ),
        f7: _tracking_spec(
            f7,
            "Fig. 7  Quadrotor attitude",
            "attitude [deg] (paper frame)",
            _ANGLE_AXES,
            _paper_angles_deg(record, ("quad_roll_rad", "quad_pitch_rad", "quad_yaw_rad"), n_rows),
            _paper_angles_deg(
                record, ("quad_roll_sp_rad", "quad_pitch_sp_rad", "quad_yaw_ref_rad"), n_rows
            ),
            "setpoint",
        ),
        f8: _tracking_spec(
            f8,
            "Fig. 8  Joint torques",
            "torque [N m]",
            (("tau1", "tau1 [N m]"), ("tau2", "tau2 [N m]")),
            (col("tau1_nm"), col("tau2_nm")),
            (None, None),
            "",
        ),
        f9: _tracking_spec(
            f9,
            "Fig. 9  Joint angles",
            "joint angle [deg]",
            (("q1", "q1 [deg]"), ("q2", "q2 [deg]")),
            (deg("q1_rad"), deg("q2_rad")),
            (deg("q1_ref_rad"), deg("q2_ref_rad")),
            "reference",
        ),
        f10: _tracking_spec(
            f10,
            "Fig. 10  End-effector position",
            "position [m] (x N, y W, z up)",
            _POSITION_AXES,
            _paper_positions(record, ("ee_n_m", "ee_e_m", "ee_d_m"), n_rows),
            _paper_positions(record, ("ee_target_n_m", "ee_target_e_m", "ee_target_d_m"), n_rows),
            "target",
        ),
        f11: _tracking_spec(
            f11,
            "Fig. 11  End-effector attitude",
            "attitude [deg] (paper frame)",
            _ANGLE_AXES,
            _paper_angles_deg(record, ("ee_roll_rad", "ee_pitch_rad", "ee_yaw_rad"), n_rows),
            _paper_angles_deg(
                record,
                ("ee_target_roll_rad", "ee_target_pitch_rad", "ee_target_yaw_rad"),
                n_rows,
            ),
            "target",
        ),
    }


# --------------------------------------------------------------------------------------------
# Rendering


def _draw_panel(ax: Axes, time_s: np.ndarray, panel: _Panel) -> None:
    for series in panel.series:
        if series.reference:
            ax.plot(time_s, series.values, "--", color="C3", lw=1.2, label=series.label)
        else:
            ax.plot(time_s, series.values, "-", color="C0", lw=1.4, label=series.label)
    if panel.log_y:
        ax.set_yscale("log")
    ax.set_ylabel(panel.ylabel)
    ax.grid(True, which="both" if panel.log_y else "major", alpha=0.4)
    ax.legend(loc="upper right", fontsize="small")


def _fixed_margins(
    fig: Figure,
    top_in: float,
    hspace_in: float,
    wspace_in: float = 0.0,
    left_in: float = 0.9,
    right_in: float = 0.2,
    bottom_in: float = 0.55,
) -> None:
    """Margins in inches; cheaper than a layout engine, and every figure size here is fixed."""
    width_in, height_in = fig.get_size_inches()
    n_rows, n_cols = fig.axes[0].get_subplotspec().get_gridspec().get_geometry()
    axes_h_in = (height_in - top_in - bottom_in - (n_rows - 1) * hspace_in) / n_rows
    axes_w_in = (width_in - left_in - right_in - (n_cols - 1) * wspace_in) / n_cols
    fig.subplots_adjust(
        left=left_in / width_in,
        right=1.0 - right_in / width_in,
        bottom=bottom_in / height_in,
        top=1.0 - top_in / height_in,
        hspace=hspace_in / axes_h_in,
        wspace=wspace_in / axes_w_in,
    )


def _save(fig: Figure, path: Path) -> Path:
    try:
        fig.savefig(path, dpi=DPI)
    finally:
        _pyplot().close(fig)
    return path


def _write_figure(
    spec: _FigureSpec, time_s: np.ndarray, out_dir: Path, title: str | None
) -> Path:
    fig, axes = _pyplot().subplots(
        len(spec.panels), 1, sharex=True, squeeze=False, figsize=spec.figsize_in
    )
    _fixed_margins(fig, top_in=0.75 if title else 0.4, hspace_in=0.15)
    try:
        for ax, panel in zip(axes[:, 0], spec.panels):
            _draw_panel(ax, time_s, panel)
        axes[-1, 0].set_xlabel("time [s]")
        axes[0, 0].set_title(spec.title)
        if title:
            fig.suptitle(title)
    except BaseException:
        _pyplot().close(fig)
        raise
    return _save(fig, out_dir / spec.filename)


def _draw_overview_cell(ax: Axes, time_s: np.ndarray, spec: _FigureSpec) -> None:
    log_y = False
    reference_labelled = False
    for i, panel in enumerate(spec.overview_panels()):
        log_y = log_y or panel.log_y
        for series in panel.series:
            if not series.reference:
                label: str | None = panel.short
            elif not reference_labelled:
                label, reference_labelled = f"{series.label} (dashed)", True
            else:
                label = None
            ax.plot(
                time_s, series.values, "--" if series.reference else "-",
                color=f"C{i}", lw=0.9 if series.reference else 1.1, label=label,
            )
    if log_y:
        ax.set_yscale("log")
    ax.set_title(spec.title, fontsize="medium")
    ax.set_ylabel(spec.overview_ylabel, fontsize="small")
    ax.grid(True, alpha=0.4)
    ax.legend(loc="upper right", fontsize="x-small", ncol=2)


def _draw_rotor_cell(ax: Axes, time_s: np.ndarray, rotors: dict[str, np.ndarray]) -> None:
    for i, (name, values) in enumerate(rotors.items()):
        ax.plot(time_s, values, "-", color=f"C{i}", lw=0.9, label=name.removesuffix("_cmd"))
    ax.set_title("Rotor commands", fontsize="medium")
    ax.set_ylabel("normalized command [0..1]", fontsize="small")
    ax.grid(True, alpha=0.4)
    ax.legend(loc="upper right", fontsize="x-small", ncol=2)


def _draw_missing_cell(ax: Axes, name: str) -> None:
    ax.text(0.5, 0.5, f"{name}\n(no data)", ha="center", va="center", transform=ax.transAxes)
    ax.set_axis_off()


def _write_overview(
    specs: dict[str, _FigureSpec | None],
    time_s: np.ndarray,
    rotors: dict[str, np.ndarray],
    out_dir: Path,
    title: str | None,
) -> Path:
    fig, axes = _pyplot().subplots(3, 3, figsize=OVERVIEW_FIGSIZE_IN)
    _fixed_margins(fig, top_in=0.8, hspace_in=0.75, wspace_in=0.95)
    try:
        cells = list(axes.flat)
        for ax, (name, spec) in zip(cells, specs.items()):
            if spec is None:
                _draw_missing_cell(ax, name.removesuffix(".png"))
            else:
                _draw_overview_cell(ax, time_s, spec)
        if rotors:
            _draw_rotor_cell(cells[8], time_s, rotors)
        else:
            _draw_missing_cell(cells[8], "rotor commands")
        for ax in cells[6:]:
            if ax.axison:
                ax.set_xlabel("time [s]")
        fig.suptitle(title or "Flight overview (paper frame: x north, y west, z up)")
    except BaseException:
        _pyplot().close(fig)
        raise
    return _save(fig, out_dir / OVERVIEW_FILE)


def write_paper_figures(
    record: Record, out_dir: str | Path, title: str | None = None
) -> FigureSet:
    """Draw the paper's Figures 4-11 and the overview page from ``record`` into ``out_dir``.

    Returns the written paths (in figure order, overview last) and the file names of figures
    skipped because ``time_s`` or one of their actual series is missing. Raises ``ValueError``
    if a used column is not 1-D or its length differs from ``time_s``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result = FigureSet()
    specs = _figure_specs(record)
    if TIME_COLUMN not in record:
        result.skipped.extend([*FIGURE_FILES, OVERVIEW_FILE])
        return result
    time_s = np.asarray(record[TIME_COLUMN], dtype=float)
    rotors = {
        name: values
        for name in _ROTOR_COLUMNS
        if (values := _column(record, name, time_s.size)) is not None
    }
    for name, spec in specs.items():
        if spec is None:
            result.skipped.append(name)
        else:
            result.written.append(_write_figure(spec, time_s, out_dir, title))
    if any(spec is not None for spec in specs.values()) or rotors:
        result.written.append(_write_overview(specs, time_s, rotors, out_dir, title))
    else:
        result.skipped.append(OVERVIEW_FILE)
    return result
