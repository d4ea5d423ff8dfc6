"""`amv-gcs log`: record the link into a .tlog; the paper's figures and CSV from a log."""

from __future__ import annotations

import contextlib
import signal
import time
from pathlib import Path
from typing import Annotated

import typer

from clitools import fail
from gcs.cli.common import NAN, PROG, M, _finite, _opts, command, note, say, vehicle
from gcs.session import Session, SessionError
from gcs.state import FINAL_WINDOW_S

log_app = typer.Typer(help="Telemetry logs (.tlog) and the paper's figures.")
RECORD_STREAMS = (M.MAVLINK_MSG_ID_END_EFFECTOR_STATE, M.MAVLINK_MSG_ID_ARM_JOINT_STATE,
                  M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE)


@log_app.command("record")
def log_record(
    out: Annotated[Path, typer.Argument(metavar="OUT.tlog")],
    duration: Annotated[float | None, typer.Option(help="Stop after S seconds (default: Ctrl-C).")] = None,
    rate: Annotated[float, typer.Option(help="Ask for END_EFFECTOR_STATE, ARM_JOINT_STATE, LOCAL_POSITION_NED "
                                             "and ATTITUDE at this rate, Hz of vehicle time (0: leave the "
                                             "vehicle's rates); reset to the defaults at the end.")] = 20.0,
) -> None:
    """Record the link (both directions) into a telemetry log, until Ctrl-C or --duration.

    Every frame the dialect (common.xml + aerial_manipulation) can check is written, received and sent;
    frames with a bad CRC or an unknown message id are not.
    """
    _finite("--duration", duration)
    _finite("--rate", rate)
    if duration is not None and duration <= 0:
        fail(f"--duration must be positive, got {duration:g}")
    if rate < 0:
        fail(f"--rate must not be negative, got {rate:g}")
    if out.is_dir():
        fail(f"{out}: is a directory")
    if not out.parent.exists():
        fail(f"cannot write {out}: no such folder {out.parent}")
    stop = {"flag": False}

    def on_term(signum, frame):
        stop["flag"] = True

    old_term = signal.signal(signal.SIGTERM, on_term)
    t0 = time.monotonic()
    try:
        with vehicle(out) as s:
            if rate > 0:
                _set_rates(s, 1e6 / rate)
            note(f"{PROG}: recording vehicle {s.sysid} on {s.url} into {out}"
                 + (f" for {duration:g} s" if duration else " (Ctrl-C stops)"))
            try:
                s.listen(None if duration is None else max(0.0, duration - (time.monotonic() - t0)),
                         should_stop=lambda: stop["flag"])
            except KeyboardInterrupt:
                pass
            if rate > 0:
                with contextlib.suppress(SessionError, KeyboardInterrupt):
                    _set_rates(s, 0)
            w = s.tlog
            say(f"{out}: {w.records} frames ({w.records - w.sent} received, {w.sent} sent) in "
                f"{time.monotonic() - t0:.1f} s")
    finally:
        signal.signal(signal.SIGTERM, old_term)


def _set_rates(s: Session, interval_us: float) -> None:
    for mid in RECORD_STREAMS:
        try:
            command(s, M.MAV_CMD_SET_MESSAGE_INTERVAL, [mid, interval_us, NAN, NAN, NAN, NAN, 0],
                    f"set message interval {mid}")
        except SessionError as e:
            note(f"{PROG}: warning: {e}")


def _load(log: Path):
    from gcs.flightlog import LogError, load_record

    try:
        return load_record(log, _opts.sysid)
    except LogError as e:
        fail(str(e))


@log_app.command("plot")
def log_plot(
    log: Annotated[Path, typer.Argument(metavar="LOG", help="A .tlog, an amv-sim output folder or its "
                                                            "timeseries.csv.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for the figures (created if missing).")],
    title: Annotated[str | None, typer.Option(help="Figure title (default: the log's name).")] = None,
) -> None:
    """The paper's Figures 4-11 (and the overview page) from any flight's log."""
    from gcs.flightlog import final_error
    from gcs.plots import write_paper_figures

    rec, source = _load(log)
    if out.exists() and not out.is_dir():
        fail(f"--out {out}: exists and is not a folder")
    try:
        figs = write_paper_figures(rec, out, title=title or log.name)
    except (OSError, ValueError) as e:
        fail(f"cannot draw the figures into {out}: {e}")
    n = len(rec["time_s"])
    span = float(rec["time_s"][-1] - rec["time_s"][0]) if n else 0.0
    say(f"{source}: {n} samples over {span:.1f} s; {len(figs.written)} figures written to {out}")
    if figs.skipped:
        say(f"skipped (no data): {', '.join(figs.skipped)}")
    fe = final_error(rec)
    if fe is not None:
        say(f"final end-effector position error {fe[0] * 1000:.3f} mm (mean of the last {FINAL_WINDOW_S:g} s "
            f"of the end-effector task: {fe[1] * 1000:.3f} mm)")


@log_app.command("export")
def log_export(
    log: Annotated[Path, typer.Argument(metavar="LOG", help="A .tlog, an amv-sim output folder or its "
                                                            "timeseries.csv.")],
    csv: Annotated[Path, typer.Option("--csv", help="Output CSV file.")],
) -> None:
    """The flight record of a log as CSV (the columns the figures use)."""
    from gcs.plots import save_timeseries_csv

    rec, source = _load(log)
    if csv.is_dir():
        fail(f"--csv {csv}: is a directory")
    try:
        save_timeseries_csv(rec, csv)
    except (OSError, ValueError) as e:
        fail(f"cannot write {csv}: {getattr(e, 'strerror', None) or e}")
    say(f"{source}: {len(rec['time_s'])} rows x {len(rec)} columns written to {csv}")
