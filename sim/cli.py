"""`amv-sim`: fly the paper's task in-process and write metrics, time series and figures; studies.

    amv-sim paper [--gains paper|tuned] [--inertia paper|realistic] [--state truth|estimated]
                  [--duration S] [--seed N] [--no-noise] [--set NAME=VALUE ...] --out DIR
    amv-sim run --scenario FILE --out DIR
    amv-sim sweep STUDY.toml --out DIR [--workers N] [--ray [ADDRESS]] [--format csv|parquet]
    amv-sim replay DIR --run K --out OUT
    amv-sim tune TUNE.toml --out DIR [--workers N] [--ray [ADDRESS]]
"""

from __future__ import annotations

import json
import math
import os
import sys
import time

# MuJoCo picks its GL backend when it is imported, so a headless --video needs EGL chosen first.
if "--video" in sys.argv[1:] and "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"
from pathlib import Path
from typing import Annotated

import typer

from autopilot.core import STATE_SOURCES
from autopilot.params import PRESETS as GAIN_PRESETS
from autopilot.params import ParamError, ParamStore
from clitools import UserError, fail, parse_param_sets, run_app
from sim.metrics import run_metrics
from sim.runner import PAPER_EE_TARGET_NED_M, RunConfig, RunResult, run
from sitl.model.presets import PRESETS as VEHICLE_PRESETS

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False, no_args_is_help=True,
                  help="In-process simulation (plant and autopilot in one process, no sockets).")


@app.callback()
def _group() -> None:
    """In-process simulation (plant and autopilot in one process, no sockets)."""


def _choice(name: str, value: str, choices) -> str:
    if value not in choices:
        fail(f"unknown {name} {value!r} (choose from {', '.join(choices)})")
    return value


def _video_path(video: Path | None) -> Path | None:
    if video is None:
        return None
    if video.suffix.lower() != ".mp4":
        fail(f"--video must name an .mp4 file, got {str(video)!r}")
    if not video.parent.exists() or not os.access(video.parent, os.W_OK):
        fail(f"cannot write video to {str(video)!r}: its folder does not exist or is not writable")
    return video


def prepare_out_dir(out: Path) -> Path:
    """Create DIR (and parents) and check it is writable, or fail with one line."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        fail(f"cannot create output directory {str(out)!r}: {e.strerror or e}")
    if not out.is_dir() or not os.access(out, os.W_OK | os.X_OK):
        fail(f"output directory {str(out)!r} is not writable")
    return out


def write_outputs(result: RunResult, out: Path, config: dict, title: str, figures: bool = True) -> dict:
    """metrics.json, timeseries.csv and the figures: the same files for every way of flying."""
    from gcs.plots import save_timeseries_csv, write_paper_figures

    metrics = run_metrics(result)
    metrics["config"] = config
    save_timeseries_csv(result.record, out / "timeseries.csv")
    if figures:
        figs = write_paper_figures(result.record, out, title=title)
        metrics["figures"] = [p.name for p in figs.written]
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return metrics


def _progress_runner(cfg: RunConfig, video: Path | None = None) -> RunResult:
    from rich.console import Console

    hook = None
    holder: dict = {}
    if video is not None:
        from sim.video import VideoRecorder

        def record_frame(plant, t_us, target):
            rec = holder.get("rec")
            if rec is None:
                try:
                    rec = holder["rec"] = VideoRecorder(video, plant)
                except Exception as e:  # no GL backend: say which, fail cleanly
                    raise UserError(f"cannot render video ({type(e).__name__}: {e}); "
                                    "set MUJOCO_GL=egl or osmesa") from None
            rec(t_us, target)

        hook = record_frame
    console = Console(stderr=True)
    try:
        if not console.is_terminal:
            return run(cfg, on_sample=hook)
        return _run_with_bar(cfg, console, hook)
    finally:
        if holder.get("rec") is not None:
            holder["rec"].close()


def _run_with_bar(cfg: RunConfig, console, hook) -> RunResult:
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("[bold]flying"), BarColumn(), TextColumn("{task.fields[t]:6.1f} s sim"),
                  TimeRemainingColumn(), console=console, transient=True) as bar:
        task = bar.add_task("fly", total=cfg.duration_s, t=0.0)
        return run(cfg, progress=lambda t: bar.update(task, completed=t, t=t), on_sample=hook)


@app.command()
def paper(
    out: Annotated[Path, typer.Option("--out", help="Output directory (created if missing).")],
    gains: Annotated[str, typer.Option(help="Gain preset: paper | tuned.")] = "paper",
    inertia: Annotated[str, typer.Option(help="Vehicle preset: paper | realistic.")] = "paper",
    state: Annotated[str, typer.Option(help="State source: truth | estimated.")] = "truth",
    duration: Annotated[float, typer.Option(help="Simulated seconds.")] = 120.0,
    seed: Annotated[int, typer.Option(help="Sensor-noise seed.")] = 0,
    noise: Annotated[bool, typer.Option("--noise/--no-noise", help="Sensor noise and bias.")] = True,
    figures: Annotated[bool, typer.Option("--figures/--no-figures", help="Write the PNG figures.")] = True,
    set_: Annotated[list[str], typer.Option("--set", help="Override a parameter: NAME=VALUE.")] = [],  # noqa: B006
    video: Annotated[Path | None, typer.Option(help="Render the flight offscreen to this MP4.")] = None,
    ulog: Annotated[bool, typer.Option("--ulog/--no-ulog", help="Also write the onboard ULog (DIR/ulog).")] = False,
) -> None:
    """Fly the paper's task: EE from hover to (0.77587, 0.5, 1.3816) m in the paper's frame."""
    _choice("gain preset", gains, GAIN_PRESETS)
    _choice("vehicle preset", inertia, VEHICLE_PRESETS)
    _choice("state source", state, STATE_SOURCES)
    if not (math.isfinite(duration) and duration > 0):
        fail(f"--duration must be a positive number of seconds, got {duration}")
    if seed < 0:
        fail(f"--seed must be >= 0, got {seed}")
    overrides = parse_param_sets(set_)
    try:
        ParamStore(gains, overrides)
    except ParamError as e:
        fail(str(e))
    out = prepare_out_dir(out)
    video = _video_path(video)
    cfg = RunConfig(gains=gains, inertia=inertia, state=state, duration_s=duration, seed=seed, noise=noise,
                    param_overrides=overrides, ulog_dir=out / "ulog" if ulog else None)
    result = _progress_runner(cfg, video)
    config = {"task": "paper", "gains": gains, "inertia": inertia, "state": state, "duration_s": duration,
              "seed": seed, "noise": noise, "overrides": overrides,
              "ee_target_ned_m": list(PAPER_EE_TARGET_NED_M)}
    m = write_outputs(result, out, config, f"paper task: gains {gains}, inertia {inertia}, state {state}", figures)
    _print_summary(m, out)


@app.command("run")
def run_scenario(
    scenario: Annotated[str, typer.Option("--scenario", help="Scenario TOML file, or a bundled name (paper).")],
    out: Annotated[Path, typer.Option("--out", help="Output directory (created if missing).")],
    duration: Annotated[float | None, typer.Option(help="Simulated seconds (default: the scenario's).")] = None,
    figures: Annotated[bool, typer.Option("--figures/--no-figures", help="Write the PNG figures.")] = True,
    video: Annotated[Path | None, typer.Option(help="Render the flight offscreen to this MP4.")] = None,
) -> None:
    """Fly a scenario file in-process (the same file `amv-sitl --scenario` flies across processes)."""
    from sim.scenario import ScenarioError, load_scenario

    if duration is not None and not (math.isfinite(duration) and duration > 0):
        fail(f"--duration must be a positive number of seconds, got {duration}")
    try:
        sc = load_scenario(scenario)
    except ScenarioError as e:
        fail(str(e))
    out = prepare_out_dir(out)
    video = _video_path(video)
    cfg = sc.run_config(duration)
    result = _progress_runner(cfg, video)
    config = {"task": "scenario", "scenario": sc.name, "path": str(sc.path), "gains": cfg.gains,
              "inertia": cfg.inertia, "state": cfg.state, "duration_s": cfg.duration_s, "seed": cfg.seed,
              "noise": cfg.noise, "overrides": cfg.param_overrides, "path_kind": "in-process"}
    m = write_outputs(result, out, config, f"scenario {sc.name} (in-process)", figures)
    _print_summary(m, out)


def _print_summary(m: dict, out: Path) -> None:
    cm = lambda v: "never" if v is None else f"{v:.2f} s"  # noqa: E731
    err = m["ee_pos_err_m"]
    att = m["ee_att_err_rad"]
    print(f"EE error {err * 1000:.3f} mm, attitude {att:.2e} rad, " if err is not None and att is not None
          else "EE error n/a, ", end="")
    print(f"settled <1 cm {cm(m['t_settle_1cm_s'])}, <1 mm {cm(m['t_settle_1mm_s'])}, "
          f"max tilt {m['max_tilt_deg']:.1f} deg, {m['real_time_factor']:.0f}x real time -> {out}")


def _progress_bar(total_label: str):
    """A rich progress bar on a terminal (stderr), else a line per tenth; returns (update, close)."""
    from rich.console import Console

    console = Console(stderr=True)
    if not console.is_terminal:
        state = {"last": -1}

        def update(done: int, total: int) -> None:
            tenth = done * 10 // max(total, 1)
            if tenth != state["last"]:
                state["last"] = tenth
                print(f"{total_label}: {done}/{total} runs", file=sys.stderr, flush=True)

        return update, lambda: None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn(f"[bold]{total_label}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                   console=console, transient=True)
    bar.start()
    task = bar.add_task("runs", total=None)

    def update(done: int, total: int) -> None:
        bar.update(task, completed=done, total=total)

    return update, bar.stop


def _executor(workers: int | None, ray: str | None):
    from sim.study import StudyError, open_executor

    if workers is not None and workers < 1:
        fail(f"--workers must be >= 1, got {workers}")
    try:
        return open_executor(workers, ray, ray is not None)
    except StudyError as e:
        fail(str(e))


@app.command()
def sweep(
    study: Annotated[str, typer.Argument(help="Study TOML file, or a bundled name (missions/studies).")],
    out: Annotated[Path, typer.Option("--out", help="Output folder (created; an unfinished study resumes).")],
    workers: Annotated[int | None, typer.Option(help="Worker processes (default: every core).")] = None,
    ray: Annotated[str | None, typer.Option("--ray", help="Run on Ray: a bare --ray starts a local cluster, "
                                            "--ray ADDRESS joins one (auto, ray://host:10001).")] = None,
    fmt: Annotated[str, typer.Option("--format", help="Table format: csv | parquet.")] = "csv",
    fresh: Annotated[bool, typer.Option("--fresh", help="Discard the results already in DIR and start over.")] = False,
    figures: Annotated[bool, typer.Option("--figures/--no-figures", help="Write the summary figures.")] = True,
) -> None:
    """Fly a study: every run of its axes, on every core or a Ray cluster, into one resumable table."""
    from sim.study import StudyError, load_study, replay_command, run_study, worst_runs, write_report, write_table

    if fmt not in ("csv", "parquet"):
        fail(f"--format must be csv or parquet, got {fmt!r}")
    try:
        st = load_study(study)
    except StudyError as e:
        fail(str(e))
    out = prepare_out_dir(out)
    ex = _executor(workers, ray)
    update, close = _progress_bar(st.name)
    t0 = time.perf_counter()
    interrupted = False
    try:
        done = run_study(st, out, ex, fresh=fresh, progress=update)
    except StudyError as e:
        close()
        ex.close()
        fail(str(e))
    except KeyboardInterrupt:
        interrupted = True
        from sim.study import read_journal

        done = read_journal(out, st)
    finally:
        close()
        ex.close()
    wall = time.perf_counter() - t0
    total = len(st.runs())
    if interrupted:
        print(f"interrupted: {len(done)}/{total} runs in {out}; run the same command again to resume",
              file=sys.stderr)
        raise typer.Exit(130)
    try:
        table = write_table(st, done, out, fmt)
    except StudyError as e:
        fail(str(e))
    summary = write_report(st, done, out, figures)
    metric = summary["metric"]
    print(f"{st.name}: {total} runs ({summary['failed']} failed) on {ex.name} in {wall:.1f} s -> {table}")
    print(f"worst by {metric}:")
    for r in worst_runs(st, done):
        axes = ", ".join(f"{a}={r[a]}" for a in st.axis_names)
        print(f"  run {r['run']} ({axes}): {r.get(metric)}   replay: {replay_command(out, r['run'])}")


@app.command()
def replay(
    study_dir: Annotated[Path, typer.Argument(help="A sweep's output folder.")],
    run_index: Annotated[int, typer.Option("--run", help="The run to fly again (the table's `run`).")],
    out: Annotated[Path, typer.Option("--out", help="Output directory (created if missing).")],
    figures: Annotated[bool, typer.Option("--figures/--no-figures", help="Write the PNG figures.")] = True,
) -> None:
    """Fly one run of a study again, with its time series and figures."""
    from sim.study import METRICS, StudyError
    from sim.study import replay as study_replay

    try:
        st, cfg, recorded = study_replay(study_dir, run_index)
    except StudyError as e:
        fail(str(e))
    out = prepare_out_dir(out)
    result = _progress_runner(cfg)
    config = {"task": "study run", "study": st.name, "run": run_index, "scenario": st.scenario,
              "values": st.runs()[run_index], "fixed": st.fixed}
    m = write_outputs(result, out, config, f"{st.name}, run {run_index}", figures)
    _print_summary(m, out)
    if recorded is not None:
        same = all(recorded.get(k) == m.get(k) for k in METRICS)
        print(f"same metrics as the study's table: {'yes' if same else 'NO'}")


@app.command()
def tune(
    spec: Annotated[str, typer.Argument(help="Tuning TOML file, or a bundled name (missions/studies).")],
    out: Annotated[Path, typer.Option("--out", help="Output folder (created if missing).")],
    workers: Annotated[int | None, typer.Option(help="Worker processes (default: every core).")] = None,
    ray: Annotated[str | None, typer.Option("--ray", help="Run on Ray: a bare --ray starts a local cluster, "
                                            "--ray ADDRESS joins one.")] = None,
    generations: Annotated[int | None, typer.Option(help="Override the file's number of generations.")] = None,
) -> None:
    """Tune gains with CMA-ES over the file's cost; write best.params and a report against the start preset."""
    from dataclasses import replace as dc_replace

    from sim.tune import TuneError, load_tune, summarise
    from sim.tune import tune as run_tune
    from sim.tune import write_outputs as write_tune

    try:
        sp = load_tune(spec)
    except TuneError as e:
        fail(str(e))
    if generations is not None:
        if generations < 1:
            fail(f"--generations must be >= 1, got {generations}")
        sp = dc_replace(sp, generations=generations)
    out = prepare_out_dir(out)
    ex = _executor(workers, ray)
    print(f"{sp.name}: {len(sp.names)} parameters, {sp.population} candidates x {len(sp.tasks) * len(sp.train)} "
          f"flights per generation, on {ex.name}", flush=True)
    try:
        result = run_tune(sp, ex, log=lambda m: print(m, flush=True))
    except TuneError as e:
        fail(str(e))
    finally:
        ex.close()
    path = write_tune(sp, result, out)
    h = result["holdout"]
    for label, r in ((sp.start, h["start"]), ("tuned result", h["tuned"])):
        s = summarise(r["flights"])
        t1 = s["t_settle_1cm_s"]
        t2 = s["t_settle_1mm_s"]
        print(f"held out, {label:12s}: cost {r['cost']:.3f}; t<1cm {t1[0]:.2f}-{t1[1]:.2f} s" if t1 else
              f"held out, {label:12s}: cost {r['cost']:.3f}; t<1cm never", end="")
        print(f"; t<1mm {t2[0]:.2f}-{t2[1]:.2f} s" if t2 else "; t<1mm never", end="")
        print(f" ({s['t1mm_never']} never)" if s["t1mm_never"] else "", end="")
        print(f"; worst overshoot {s['ee_overshoot_mm_max']:.1f} mm")
    print(f"-> {path}, {out / 'report.md'} ({result['wall_s']:.0f} s)")


def _bare_ray(argv: list[str]) -> list[str]:
    """`--ray` with no address (last, or followed by another option) means a local cluster."""
    out = []
    for i, a in enumerate(argv):
        if a == "--ray" and (i + 1 == len(argv) or argv[i + 1].startswith("-")):
            out.append("--ray=local")
        else:
            out.append(a)
    return out


def main(argv: list[str] | None = None) -> int:
    return run_app(app, "amv-sim", _bare_ray(list(sys.argv[1:] if argv is None else argv)))


if __name__ == "__main__":
    sys.exit(main())
