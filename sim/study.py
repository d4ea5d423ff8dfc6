"""Studies: many in-process flights of one scenario over axes, on a process pool or a Ray cluster,
streamed into one resumable table.

A study file (TOML, examples in missions/studies/) names a base scenario and the axes:

    name = "payload_wind"
    scenario = "tuned_estimated"       # a bundled scenario name or a path
    duration_s = 20.0                  # optional: override the scenario's
    kind = "grid"                      # grid: every combination; random: `samples` draws
    samples = 16                       # random only
    seed = 0                           # random only: the draws' seed
    [set]                              # fields fixed for every run
    "param.CLIK_SPEED_MAX" = 0.5
    [[axis]]
    field = "payload_kg"
    values = [0.0, 0.05, 0.1]          # or linspace = [lo, hi, n]; random: low/high (log = true) or values
    [report]
    metric = "ee_pos_err_mean_last_m"  # ranks the worst cases and colours the heat map
    heatmap = ["payload_kg", "wind_e"] # two axes (default: the first two)
    worst = 5

Fields (`FIELDS`): scenario fields (seed, payload_kg, noise, noise_scale, wind_n/e/d,
gains, inertia, state, keyframe, duration_s), the first end-effector target (target_n/e/d in
NED metres, target_yaw_deg, target_pitch_deg), an end-effector step from the hover pose (step_m
along step_azimuth_deg / step_elevation_deg: azimuth from north towards east, elevation up),
when the target is sent (target_time_s, seconds after the first sample; default the base
scenario's first target time), and every autopilot parameter as `param.NAME`.

A run starts in the air at the scenario's keyframe with its estimator just started, so a target
sent at 0 s meets the estimator's start-up as well: the attitude starts from one motion-capture
sample (up to about 16 mrad off), the gyro-bias estimate needs 2-3 s to converge (swinging by
several mrad/s meanwhile), and each mrad of attitude-estimate error is about 1.6 mm of position
error (g / POS_X_P) while a moving reference freezes the position integrators; those integrators
also take up the start-up error during a hover and shed it over a few seconds after. A 0.3 m EE
step north or east at 0 s overshot by up to 15.5 mm over eight seeds (3.8 mm with ground-truth
state). Settling times count from the first sample, so they include that hover. A study of the step response itself therefore sends its step after a hover
(`target_time_s`; missions/studies/ee_steps.toml: 6 s, after which the overshoot's spread over
seeds no longer depends on the hover time); until then the vehicle holds the end-effector where
it starts.

The table (results.csv, or .parquet) has a row per run in run order: `run`, the axes, then every
metric of metrics.json (`sim.metrics.run_metrics`) and `error`; it is deterministic, so a study
stopped and resumed gives the same table as one run straight through. Wall-clock figures go to
timing.csv. Runs stream into journal.jsonl as they finish; starting the same study on the same
folder again skips the runs it holds.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import time
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from autopilot.params import DEFS_BY_NAME, PRESETS, ParamError, ParamStore
from autopilot.topics import EeTarget

STUDY_DIR = Path(__file__).resolve().parent.parent / "missions" / "studies"
SCENARIO_FIELDS = ("seed", "payload_kg", "noise", "noise_scale", "wind_n", "wind_e", "wind_d", "gains", "inertia",
                   "state", "keyframe", "duration_s")
TARGET_FIELDS = ("target_n", "target_e", "target_d", "target_yaw_deg", "target_pitch_deg", "step_m",
                 "step_azimuth_deg", "step_elevation_deg", "target_time_s")
FIELDS = SCENARIO_FIELDS + TARGET_FIELDS
TEXT_FIELDS = ("gains", "inertia", "state", "keyframe")
METRICS = ("ee_pos_err_m", "ee_att_err_rad", "t_settle_1cm_s", "t_settle_1mm_s", "ee_pos_err_mean_last_m",
           "max_tilt_deg", "max_ee_pos_err_m", "ee_overshoot_m", "rotor_saturation_frac",
           "rotor_saturation_after_1s_frac", "sim_time_s")
JOURNAL = "journal.jsonl"
_TOP_KEYS = {"name", "description", "scenario", "duration_s", "kind", "samples", "seed", "set", "axis", "report",
             "window_s"}


class StudyError(ValueError):
    pass


@dataclass(frozen=True)
class Axis:
    field: str
    values: tuple | None = None  # grid values, or the choices of a random axis
    low: float | None = None
    high: float | None = None
    log: bool = False


@dataclass(frozen=True)
class Study:
    path: Path
    name: str
    scenario: str
    axes: tuple[Axis, ...]
    fixed: dict[str, Any] = field(default_factory=dict)
    kind: str = "grid"
    samples: int = 0
    seed: int = 0
    duration_s: float | None = None
    window_s: float = 10.0
    report: dict[str, Any] = field(default_factory=dict)
    text: str = ""  # the file as read: copied to the output folder, hashed for resuming
    doc: dict[str, Any] = field(default_factory=dict)  # the parsed file, what a worker gets

    @property
    def axis_names(self) -> list[str]:
        return [a.field for a in self.axes]

    def digest(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]

    def runs(self) -> list[dict[str, Any]]:
        """Every run's axis values, in run order."""
        if self.kind == "grid":
            return [dict(zip(self.axis_names, combo)) for combo in itertools.product(*(a.values for a in self.axes))]
        rng = np.random.default_rng(self.seed)
        out = []
        for _ in range(self.samples):
            row = {}
            for a in self.axes:
                if a.values is not None:
                    row[a.field] = a.values[int(rng.integers(len(a.values)))]
                elif a.log:
                    row[a.field] = float(math.exp(rng.uniform(math.log(a.low), math.log(a.high))))
                else:
                    row[a.field] = float(rng.uniform(a.low, a.high))
            out.append(row)
        return out


def _check_field(name: str, where: str) -> None:
    if name.startswith("param."):
        if name[6:] not in DEFS_BY_NAME:
            raise StudyError(f"{where}: unknown parameter {name[6:]!r}")
    elif name not in FIELDS:
        raise StudyError(f"{where}: unknown field {name!r} (fields: {', '.join(FIELDS)}, param.NAME)")


def _number(x, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise StudyError(f"{where} must be a finite number, got {x!r}")
    return float(x)


def resolve_study(path_or_name: str) -> Path:
    p = Path(path_or_name)
    if p.exists() or p.suffix:
        return p
    return STUDY_DIR / f"{path_or_name}.toml"


def load_study(path_or_name: str | Path) -> Study:
    path = resolve_study(str(path_or_name))
    try:
        text = path.read_text()
    except OSError as e:
        raise StudyError(f"cannot read study {str(path)!r}: {e.strerror or e}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise StudyError(f"{path}: not valid TOML ({e})") from None
    return parse_study(doc, path, text)


def parse_study(doc: dict, path: Path = Path("study.toml"), text: str | None = None, check_runs: bool = True) -> Study:
    where = str(path)
    bad = set(doc) - _TOP_KEYS
    if bad:
        raise StudyError(f"{where}: unknown key(s) {', '.join(sorted(bad))}")
    if "scenario" not in doc:
        raise StudyError(f"{where}: `scenario` (the base scenario) is required")
    kind = doc.get("kind", "grid")
    if kind not in ("grid", "random"):
        raise StudyError(f"{where}: kind must be grid or random, got {kind!r}")
    axes = []
    for i, a in enumerate(doc.get("axis", [])):
        w = f"{where}: [[axis]] #{i + 1}"
        bad = set(a) - {"field", "values", "linspace", "low", "high", "log"}
        if bad:
            raise StudyError(f"{w}: unknown key(s) {', '.join(sorted(bad))}")
        if "field" not in a:
            raise StudyError(f"{w}: `field` is required")
        _check_field(a["field"], w)
        values = None
        if "values" in a:
            values = tuple(a["values"])
            if not values:
                raise StudyError(f"{w}: values is empty")
        elif "linspace" in a:
            ls = a["linspace"]
            if not (isinstance(ls, list) and len(ls) == 3 and isinstance(ls[2], int) and ls[2] >= 1):
                raise StudyError(f"{w}: linspace must be [low, high, count]")
            values = tuple(float(v) for v in np.linspace(_number(ls[0], w), _number(ls[1], w), ls[2]))
        if kind == "grid" and values is None:
            raise StudyError(f"{w}: a grid axis needs values or linspace")
        low = high = None
        if values is None:
            if "low" not in a or "high" not in a:
                raise StudyError(f"{w}: a random axis needs values, or low and high")
            low, high = _number(a["low"], f"{w} low"), _number(a["high"], f"{w} high")
            if not low < high or (a.get("log") and low <= 0):
                raise StudyError(f"{w}: needs low < high (and low > 0 with log)")
        axes.append(Axis(a["field"], values, low, high, bool(a.get("log", False))))
    names = [a.field for a in axes]
    if len(set(names)) != len(names):
        raise StudyError(f"{where}: an axis field appears twice")
    fixed = dict(doc.get("set", {}))
    for k in fixed:
        _check_field(k, f"{where}: [set]")
    samples = doc.get("samples", 0)
    if kind == "random" and not (isinstance(samples, int) and samples >= 1):
        raise StudyError(f"{where}: a random study needs samples >= 1")
    report = dict(doc.get("report", {}))
    metric = report.get("metric", "ee_pos_err_mean_last_m")
    if metric not in METRICS:
        raise StudyError(f"{where}: [report] metric {metric!r} is not one of {', '.join(METRICS)}")
    for h in report.get("heatmap", []):
        if h not in names:
            raise StudyError(f"{where}: [report] heatmap axis {h!r} is not an axis")
    duration = doc.get("duration_s")
    if duration is not None and not _number(duration, f"{where}: duration_s") > 0:
        raise StudyError(f"{where}: duration_s must be positive")
    study = Study(path=path, name=str(doc.get("name", path.stem)), scenario=str(doc["scenario"]), axes=tuple(axes),
                  fixed=fixed, kind=kind, samples=samples if kind == "random" else 0, seed=int(doc.get("seed", 0)),
                  duration_s=float(duration) if duration is not None else None,
                  window_s=float(doc.get("window_s", 10.0)), report=report,
                  text=text if text is not None else json.dumps(doc, sort_keys=True), doc=doc)
    for i, values in enumerate(study.runs()[:1000] if check_runs else ()):  # a bad value is a study error now, not a failed run later
        try:
            run_config(study, values)
        except (StudyError, ValueError) as e:
            raise StudyError(f"{where}: run {i} ({values}): {e}") from None
    return study


# -- one run --------------------------------------------------------------------------------------------

_HOVER_EE: dict[tuple[str, str], tuple[float, float, float]] = {}


def hover_ee_ned_m(inertia: str, keyframe: str) -> tuple[float, float, float]:
    """The end-effector position at the scenario's initial keyframe (the start of a step)."""
    key = (inertia, keyframe)
    if key not in _HOVER_EE:
        from sitl.plant import Plant

        p = Plant(inertia)
        p.reset(keyframe)
        _HOVER_EE[key] = p.truth().ee_pos_ned_m
    return _HOVER_EE[key]


def run_config(study: Study, values: dict[str, Any]):
    """The RunConfig of one run: the base scenario with the fixed fields, then the axis values."""
    from sim.runner import TargetEvent
    from sim.scenario import ScenarioError, load_scenario
    from sitl.sensors import NoiseConfig, SensorConfig

    try:
        cfg = load_scenario(study.scenario).run_config(study.duration_s)
    except ScenarioError as e:
        raise StudyError(str(e)) from None
    v = {**study.fixed, **values}
    params = dict(cfg.param_overrides)
    wind = list(cfg.wind_force_ned_n)
    changes: dict[str, Any] = {}
    for k, x in v.items():
        if k.startswith("param."):
            params[k[6:]] = _number(x, k)
        elif k in TEXT_FIELDS:
            changes[k] = str(x)
        elif k == "seed":
            if isinstance(x, bool) or not isinstance(x, int) or x < 0:
                raise StudyError(f"seed must be a non-negative integer, got {x!r}")
            changes["seed"] = x
        elif k == "noise":
            changes["noise"] = bool(x)
        elif k in ("wind_n", "wind_e", "wind_d"):
            wind["ned".index(k[-1])] = _number(x, k)
        elif k == "payload_kg":
            if not 0.0 <= _number(x, k) <= 1.0:
                raise StudyError(f"payload_kg must be within 0..1 kg, got {x!r}")
            changes[k] = float(x)
        elif k == "duration_s":
            if not _number(x, k) > 0:
                raise StudyError(f"duration_s must be positive, got {x!r}")
            changes[k] = float(x)
    if "noise_scale" in v:
        scale = _number(v["noise_scale"], "noise_scale")
        if scale < 0:
            raise StudyError(f"noise_scale must be >= 0, got {scale}")
        base = NoiseConfig()
        sig = {f: getattr(base, f) * scale for f in base.__dataclass_fields__
               if f.endswith(("_noise_m_s2", "_bias_m_s2", "_noise_rad_s", "_bias_rad_s", "_noise_gauss", "_noise_hpa",
                              "_noise_m", "_noise_m_s", "_noise_rad"))}
        changes["sensors"] = SensorConfig(noise=replace(base, **sig))
    changes["wind_force_ned_n"] = tuple(wind)
    changes["param_overrides"] = params
    cfg = replace(cfg, **changes)
    if cfg.gains not in PRESETS:
        raise StudyError(f"unknown gain preset {cfg.gains!r}")
    try:
        ParamStore(cfg.gains, params)
    except ParamError as e:
        raise StudyError(str(e)) from None
    target = _target(cfg, v)
    if target is not None:
        t_s = _number(v["target_time_s"], "target_time_s") if "target_time_s" in v else \
            (cfg.targets[0].time_s if cfg.targets else 0.0)
        if not 0.0 <= t_s < cfg.duration_s:
            raise StudyError(f"target_time_s must be within 0..duration_s ({cfg.duration_s:g} s), got {t_s:g}")
        cfg = replace(cfg, targets=[TargetEvent(t_s, target)])
    return cfg


def _target(cfg, v: dict[str, Any]) -> EeTarget | None:
    if not any(k in v for k in TARGET_FIELDS):
        return None
    first = cfg.targets[0].target if cfg.targets else EeTarget(hover_ee_ned_m(cfg.inertia, cfg.keyframe))
    n, e, d = first.pos_ned_m
    yaw, pitch = first.yaw_rad, first.pitch_rad
    if "step_m" in v:
        step = _number(v["step_m"], "step_m")
        az = math.radians(_number(v.get("step_azimuth_deg", 0.0), "step_azimuth_deg"))
        el = math.radians(_number(v.get("step_elevation_deg", 0.0), "step_elevation_deg"))
        h = hover_ee_ned_m(cfg.inertia, cfg.keyframe)
        n, e, d = h[0] + step * math.cos(el) * math.cos(az), h[1] + step * math.cos(el) * math.sin(az), \
            h[2] - step * math.sin(el)
    n = _number(v.get("target_n", n), "target_n")
    e = _number(v.get("target_e", e), "target_e")
    d = _number(v.get("target_d", d), "target_d")
    if "target_yaw_deg" in v:
        yaw = math.radians(_number(v["target_yaw_deg"], "target_yaw_deg"))
    if "target_pitch_deg" in v:
        pitch = math.radians(_number(v["target_pitch_deg"], "target_pitch_deg"))
    return EeTarget((n, e, d), yaw, pitch)


def fly_run(doc: dict, text: str, path: str, index: int, values: dict[str, Any]) -> dict[str, Any]:
    """One run of a study, in whatever process runs it: a row (run, axes, metrics, error) and its
    wall-clock figures. The study travels as its parsed document and text (picklable, small)."""
    from sim.metrics import run_metrics
    from sim.runner import run

    t0 = time.perf_counter()
    study = parse_study_quick(doc, text, path)
    row: dict[str, Any] = {"run": index, **values}
    timing = {"run": index, "pid": os.getpid(), "host": os.uname().nodename}
    try:
        result = run(run_config(study, values))
        m = run_metrics(result, study.window_s)
        row.update({k: m[k] for k in METRICS})
        row["error"] = ""
        timing["flight_wall_s"] = result.wall_time_s
    except Exception as e:  # a failed run is a row with its reason, never a lost study
        row.update({k: None for k in METRICS})
        row["error"] = f"{type(e).__name__}: {e}"
        timing["flight_wall_s"] = None
    timing["run_wall_s"] = time.perf_counter() - t0
    return {"row": row, "timing": timing}


def parse_study_quick(doc: dict, text: str, path: str) -> Study:
    """The study in a worker process, parsed once per process (its runs were checked by the caller)."""
    st = _PARSED.get(text)
    if st is None:
        st = _PARSED[text] = parse_study(doc, Path(path), text, check_runs=False)
    return st


_PARSED: dict[str, Study] = {}


# -- executors -------------------------------------------------------------------------------------------


class Executor:
    """Runs `fn(*args)` tasks and yields (key, result) as they finish."""

    name = "executor"
    workers = 1

    def stream(self, fn: Callable, tasks: list[tuple[Any, tuple]]) -> Iterator[tuple[Any, Any]]:
        raise NotImplementedError

    def close(self) -> None:
        pass


class PoolExecutor(Executor):
    """A local process pool (fork where the platform has it: workers start with the imports done)."""

    def __init__(self, workers: int):
        import concurrent.futures as cf
        import multiprocessing as mp

        self.workers = workers
        self.name = f"local pool, {workers} worker{'s' if workers != 1 else ''}"
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context("spawn")
        self._cf = cf
        self._pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) if workers > 1 else None

    def stream(self, fn, tasks):
        if self._pool is None:  # one worker: in this process, no pickling, no start-up
            for key, args in tasks:
                yield key, fn(*args)
            return
        futures = {self._pool.submit(fn, *args): key for key, args in tasks}
        try:
            for f in self._cf.as_completed(futures):
                yield futures[f], f.result()
        finally:
            for f in futures:
                f.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)


class RayExecutor(Executor):
    """Tasks on a Ray cluster: `address` None starts a local one with `workers` CPUs; "auto" or
    "ray://host:port" joins a running cluster (its nodes need this package installed)."""

    def __init__(self, address: str | None, workers: int):
        try:
            import ray
        except ImportError:
            raise StudyError("--ray needs Ray: pip install 'amv-flight-stack[studies]'") from None
        self.ray = ray
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "ignore_reinit_error": True,
                                  "configure_logging": False}
        if address is None:
            kwargs["num_cpus"] = workers
        else:
            kwargs["address"] = address
        import warnings

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Ray's own warnings: the error below says what failed
                ray.init(**kwargs)
        except Exception as e:  # an unreachable address, a refused connection: say so
            raise StudyError(f"cannot start or join the Ray cluster ({type(e).__name__}: {e})") from None
        self.workers = int(ray.cluster_resources().get("CPU", workers))
        self.name = f"Ray cluster {'(local)' if address is None else address}, {self.workers} CPUs"
        self._remote: dict[Callable, Any] = {}

    def stream(self, fn, tasks):
        ray = self.ray
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = ray.remote(num_cpus=1)(fn)
        refs = {remote.remote(*args): key for key, args in tasks}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield refs[done[0]], ray.get(done[0])
        finally:
            for r in pending:
                ray.cancel(r)

    def close(self) -> None:
        self.ray.shutdown()


def open_executor(workers: int | None, ray_address: str | None, use_ray: bool) -> Executor:
    n = workers or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    if use_ray:
        return RayExecutor(None if ray_address in (None, "", "local") else ray_address, n)
    return PoolExecutor(n)


# -- the study --------------------------------------------------------------------------------------------


def read_journal(out: Path, study: Study) -> dict[int, dict]:
    """Finished runs of this study in `out` (a torn last line, from a kill, is dropped)."""
    path = out / JOURNAL
    done: dict[int, dict] = {}
    if not path.exists():
        return done
    lines = path.read_text().splitlines()
    if not lines:
        return done
    try:
        head = json.loads(lines[0])
    except json.JSONDecodeError:
        head = {}
    if head.get("study") != study.digest():
        raise StudyError(f"{out} holds another study's results ({head.get('name', '?')}); "
                         "use another --out or --fresh to start over")
    for line in lines[1:]:
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # the line being written when the study was stopped
        done[int(rec["row"]["run"])] = rec
    return done


def run_study(study: Study, out: Path, executor: Executor, fresh: bool = False,
              progress: Callable[[int, int], None] | None = None, limit: int | None = None) -> dict[int, dict]:
    """Fly every run not yet in `out`'s journal; returns all finished runs (journal records).
    `limit` stops after that many new runs (tests use it to interrupt a study)."""
    out.mkdir(parents=True, exist_ok=True)
    journal = out / JOURNAL
    if fresh and journal.exists():
        journal.unlink()
    done = read_journal(out, study)
    if not journal.exists() or not journal.read_text().strip():
        journal.write_text(json.dumps({"study": study.digest(), "name": study.name}) + "\n")
        (out / "study.toml").write_text(study.text)
    runs = study.runs()
    todo = [(i, v) for i, v in enumerate(runs) if i not in done]
    if limit is not None:
        todo = todo[:limit]
    if progress is not None:
        progress(len(done), len(runs))
    with open(journal, "a") as f:
        for _, rec in executor.stream(fly_run, [(i, (study.doc, study.text, str(study.path), i, v))
                                                  for i, v in todo]):
            f.write(json.dumps(rec, allow_nan=True) + "\n")
            f.flush()
            done[int(rec["row"]["run"])] = rec
            if progress is not None:
                progress(len(done), len(runs))
    return done


def columns(study: Study) -> list[str]:
    return ["run", *study.axis_names, *METRICS, "error"]


def write_table(study: Study, done: dict[int, dict], out: Path, fmt: str = "csv") -> Path:
    """results.csv (or .parquet) in run order, timing.csv beside it."""
    cols = columns(study)
    rows = [done[i]["row"] for i in sorted(done)]
    if fmt == "parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise StudyError("--format parquet needs pyarrow: pip install 'amv-flight-stack[studies]'") from None
        table = pa.table({c: [r.get(c) for r in rows] for c in cols})
        path = out / "results.parquet"
        pq.write_table(table, path)
    else:
        path = out / "results.csv"
        with open(path, "w") as f:
            f.write(",".join(cols) + "\n")
            for r in rows:
                f.write(",".join(_cell(r.get(c)) for c in cols) + "\n")
    tcols = ["run", "flight_wall_s", "run_wall_s", "pid", "host"]
    with open(out / "timing.csv", "w") as f:
        f.write(",".join(tcols) + "\n")
        for i in sorted(done):
            t = done[i]["timing"]
            f.write(",".join(_cell(t.get(c)) for c in tcols) + "\n")
    return path


def _cell(x) -> str:
    if x is None:
        return ""
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, float):
        return repr(x)
    s = str(x)
    return '"' + s.replace('"', '""') + '"' if ("," in s or '"' in s or "\n" in s) else s


def read_table(path: Path) -> list[dict[str, str]]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def worst_runs(study: Study, done: dict[int, dict], n: int | None = None) -> list[dict]:
    """The runs with the largest report metric (a run that never settled, None, ranks first)."""
    metric = study.report.get("metric", "ee_pos_err_mean_last_m")
    n = n if n is not None else int(study.report.get("worst", 5))
    rows = [done[i]["row"] for i in sorted(done)]

    def key(r):
        v = r.get(metric)
        return (1, math.inf) if v is None else (0, v)

    return sorted(rows, key=key, reverse=True)[:n]


def replay_command(out: Path, run: int) -> str:
    return f"amv-sim replay {out} --run {run} --out {out / 'replay' / str(run)}"


def write_report(study: Study, done: dict[int, dict], out: Path, figures: bool = True) -> dict:
    """summary.json (and summary.md): per-metric statistics, the worst runs with their replay
    commands; figures/ with the metric distributions and a heat map over two axes."""
    metric = study.report.get("metric", "ee_pos_err_mean_last_m")
    rows = [done[i]["row"] for i in sorted(done)]
    stats = {}
    for m in METRICS:
        vals = np.array([r[m] for r in rows if r.get(m) is not None], dtype=float)
        stats[m] = {"count": int(vals.size), "none": len(rows) - int(vals.size)} | (
            {"min": float(vals.min()), "median": float(np.median(vals)), "mean": float(vals.mean()),
             "max": float(vals.max())} if vals.size else {})
    worst = worst_runs(study, done)
    summary = {"study": study.name, "scenario": study.scenario, "runs": len(rows),
               "failed": sum(1 for r in rows if r.get("error")), "metric": metric, "stats": stats,
               "worst": [{"run": r["run"], **{a: r[a] for a in study.axis_names}, metric: r.get(metric),
                          "replay": replay_command(out, r["run"])} for r in worst]}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = [f"# {study.name}: {len(rows)} runs of {study.scenario}", "",
             f"Worst by `{metric}`:", ""]
    for w in summary["worst"]:
        axes = ", ".join(f"{a}={w[a]}" for a in study.axis_names)
        lines.append(f"- run {w['run']} ({axes}): {metric} = {w[metric]}; replay: `{w['replay']}`")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    if figures and rows:
        summary["figures"] = [p.name for p in _figures(study, rows, out / "figures", metric)]
    return summary


def _figures(study: Study, rows: list[dict], folder: Path, metric: str) -> list[Path]:
    from gcs.plots import _pyplot

    plt = _pyplot()
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    shown = [m for m in METRICS if m != "sim_time_s"]
    fig, axes = plt.subplots(2, 5, figsize=(16, 6))
    for ax, m in zip(axes.flat, shown):
        vals = np.array([r[m] for r in rows if r.get(m) is not None], dtype=float)
        if vals.size:
            ax.hist(vals, bins=min(30, max(5, vals.size // 2)))
        ax.set_title(f"{m}" + (f" ({len(rows) - vals.size} none)" if vals.size < len(rows) else ""), fontsize=9)
    fig.suptitle(f"{study.name}: metric distributions over {len(rows)} runs")
    fig.tight_layout()
    written.append(folder / "distributions.png")
    fig.savefig(written[-1], dpi=100)
    plt.close(fig)
    pair = list(study.report.get("heatmap", study.axis_names[:2]))
    if len(pair) == 2:
        xs = sorted({r[pair[0]] for r in rows}, key=_sort_key)
        ys = sorted({r[pair[1]] for r in rows}, key=_sort_key)
        if len(xs) * len(ys) <= 10_000:
            grid = np.full((len(ys), len(xs)), np.nan)
            cells: dict[tuple[int, int], list[float]] = {}
            for r in rows:
                if r.get(metric) is not None:
                    cells.setdefault((ys.index(r[pair[1]]), xs.index(r[pair[0]])), []).append(r[metric])
            for (j, i), v in cells.items():
                grid[j, i] = float(np.mean(v))
            fig, ax = plt.subplots(figsize=(7, 5))
            im = ax.imshow(grid, origin="lower", aspect="auto")
            ax.set_xticks(range(len(xs)), [str(x) for x in xs], rotation=45, fontsize=8)
            ax.set_yticks(range(len(ys)), [str(y) for y in ys], fontsize=8)
            ax.set_xlabel(pair[0])
            ax.set_ylabel(pair[1])
            fig.colorbar(im, label=f"{metric} (mean per cell)")
            ax.set_title(f"{study.name}: {metric}")
            fig.tight_layout()
            written.append(folder / "heatmap.png")
            fig.savefig(written[-1], dpi=100)
            plt.close(fig)
    return written


def _sort_key(x):
    return (0, x, "") if isinstance(x, (int, float)) else (1, 0, str(x))


def replay(out: Path, index: int):
    """The RunConfig of run `index` of the study saved in `out` (and its recorded row, if any)."""
    path = out / "study.toml"
    if not path.exists():
        raise StudyError(f"{out} holds no study (no study.toml)")
    study = load_study(path)
    runs = study.runs()
    if not 0 <= index < len(runs):
        raise StudyError(f"run {index} is not in the study (runs 0..{len(runs) - 1})")
    recorded = read_journal(out, study).get(index)
    return study, run_config(study, runs[index]), (recorded or {}).get("row")
