"""Gain tuning: CMA-ES over a documented cost, each candidate flown over training conditions on the
study executors (process pool or Ray), the winner compared with a preset on held-out seeds.

Why CMA-ES (the `cmaes` package): the cost of a gain vector is a noisy, non-smooth function of a
dozen continuous parameters (settling times jump when a threshold is crossed, seeds add noise),
with no gradient; CMA-ES is the standard derivative-free method for that size, invariant to the
scale of each gain, and it asks for a whole population at a time, which is exactly a batch of
independent flights for the pool or the cluster. `cmaes` is small (numpy only), kept, seeded and
deterministic; Optuna's CMA-ES sampler is built on it, with a database and trial bookkeeping
this needs none of.

A tuning file (TOML, missions/studies/tune_estimated.toml):

    name = "tune_estimated"
    scenario = "tuned_estimated"      # base scenario (vehicle, state source, gains preset)
    duration_s = 20.0
    start = "tuned"                   # the comparison preset, and the starting point...
    [start_set]                       # ...with these tuned parameters moved (optional)
    CLIK_VEL_FF = 0.0
    [parameters]                      # NAME = [low, high]: the search space (floats only)
    POS_X_P = [3.0, 12.0]
    [tie]                             # NAME = "-OTHER" | "OTHER": follows another parameter
    POS_Y_P = "-POS_X_P"
    [[task]]                          # what each candidate flies (fields as in a study)
    name = "paper"
    [[task]]
    name = "step east"
    duration_s = 8.0
    window_s = 3.0                    # the mean-error window of this task
    set = {step_m = 0.3, step_azimuth_deg = 90}
    [train]                           # each task x seed x payload: one flight per candidate
    seeds = [0, 1]
    payload_kg = [0.0, 0.05]
    [holdout]                         # the final comparison, on seeds training never saw
    seeds = [100, 101, 102, 103]
    payload_kg = [0.0, 0.05]
    [cost]                            # weights of the per-flight cost (below)
    [optimizer]
    generations = 6
    population = 8
    sigma = 0.15                      # initial step, as a fraction of each parameter's range
    seed = 0

Cost of one flight (lower is better; weights from [cost], defaults in COST_WEIGHTS):
    t_settle_1cm_s + 0.2 t_settle_1mm_s + 0.1 mm of overshoot + 0.2 deg of max tilt
    + 1 per mm of mean EE error over the last `window_s` + 100 x rotor saturation after 1 s,
a settling time that never happens counting as twice the flight's duration. A candidate's cost
is the mean over its flights plus `robustness` (0.5) times the worst one: robust gains, not
gains lucky on one seed.

Outputs in DIR: best.params (QGroundControl format: `amv-autopilot --params-file`, `amv-gcs
params load`), report.md / report.json (the candidates per generation; on the held-out
conditions, the cost, t<1cm and t<1mm of the tuned result next to the start preset), the
flights in journal.jsonl.
"""

from __future__ import annotations

import json
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from autopilot.mavlink.param_service import format_params_file, shortest_float32_decimal
from autopilot.params import DEFS_BY_NAME, PRESETS, ParamError, ParamStore
from sim.study import FIELDS, Executor, StudyError, parse_study

COST_WEIGHTS = {"t_settle_1cm_s": 1.0, "t_settle_1mm_s": 0.2, "ee_overshoot_mm": 0.1, "max_tilt_deg": 0.2,
                "ee_pos_err_mean_last_mm": 1.0, "rotor_saturation_after_1s_frac": 100.0, "robustness": 0.5}
_TOP = {"name", "description", "scenario", "duration_s", "start", "start_set", "parameters", "tie", "task", "train",
        "holdout", "cost", "optimizer", "window_s"}


class TuneError(StudyError):
    pass


@dataclass(frozen=True)
class Task:
    name: str
    fixed: dict[str, Any]
    duration_s: float | None
    window_s: float | None = None  # the mean-error window (default: the file's window_s)


@dataclass(frozen=True)
class TuneSpec:
    path: Path
    name: str
    scenario: str
    start: str
    start_set: dict[str, float]
    bounds: dict[str, tuple[float, float]]
    ties: dict[str, tuple[str, float]]  # name -> (source, sign)
    tasks: tuple[Task, ...]
    train: tuple[dict[str, Any], ...]  # seed/payload combinations
    holdout: tuple[dict[str, Any], ...]
    weights: dict[str, float]
    generations: int
    population: int
    sigma: float
    seed: int
    duration_s: float | None
    window_s: float
    text: str = ""
    doc: dict = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return list(self.bounds)


def _conditions(table: dict, where: str) -> tuple[dict[str, Any], ...]:
    bad = set(table) - {"seeds", "payload_kg"}
    if bad:
        raise TuneError(f"{where}: unknown key(s) {', '.join(sorted(bad))}")
    seeds = table.get("seeds", [0])
    payloads = table.get("payload_kg", [0.0])
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise TuneError(f"{where}: seeds must be non-negative integers")
    if not payloads or not all(isinstance(p, (int, float)) and 0.0 <= p <= 1.0 for p in payloads):
        raise TuneError(f"{where}: payload_kg must be within 0..1 kg")
    return tuple({"seed": s, "payload_kg": float(p)} for s in seeds for p in payloads)


def load_tune(path: str | Path) -> TuneSpec:
    from sim.study import resolve_study

    p = resolve_study(str(path))
    try:
        text = p.read_text()
    except OSError as e:
        raise TuneError(f"cannot read tuning file {str(p)!r}: {e.strerror or e}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise TuneError(f"{p}: not valid TOML ({e})") from None
    return parse_tune(doc, p, text)


def parse_tune(doc: dict, path: Path = Path("tune.toml"), text: str = "") -> TuneSpec:
    where = str(path)
    bad = set(doc) - _TOP
    if bad:
        raise TuneError(f"{where}: unknown key(s) {', '.join(sorted(bad))}")
    if "scenario" not in doc:
        raise TuneError(f"{where}: `scenario` is required")
    start = doc.get("start", "tuned")
    if start not in PRESETS:
        raise TuneError(f"{where}: unknown start preset {start!r} (choose from {', '.join(PRESETS)})")
    bounds = {}
    for name, b in doc.get("parameters", {}).items():
        d = DEFS_BY_NAME.get(name)
        if d is None:
            raise TuneError(f"{where}: [parameters] unknown parameter {name!r}")
        if d.type != "float":
            raise TuneError(f"{where}: [parameters] {name} is an integer parameter; only floats are tuned")
        if not (isinstance(b, list) and len(b) == 2 and all(isinstance(x, (int, float)) for x in b) and b[0] < b[1]):
            raise TuneError(f"{where}: [parameters] {name} must be [low, high] with low < high")
        if b[0] < d.min or b[1] > d.max:
            raise TuneError(f"{where}: [parameters] {name} bounds must lie within [{d.min:g}, {d.max:g}]")
        bounds[name] = (float(b[0]), float(b[1]))
    if not bounds:
        raise TuneError(f"{where}: [parameters] names no parameter to tune")
    ties = {}
    for name, src in doc.get("tie", {}).items():
        sign = -1.0 if str(src).startswith("-") else 1.0
        s = str(src).lstrip("-")
        if name not in DEFS_BY_NAME or s not in bounds:
            raise TuneError(f"{where}: [tie] {name} = {src!r} must tie a parameter to a tuned one")
        d = DEFS_BY_NAME[name]
        if not all(d.min <= sign * b <= d.max for b in bounds[s]):
            raise TuneError(f"{where}: [tie] {name} = {src!r} leaves [{d.min:g}, {d.max:g}] within {s}'s bounds")
        ties[name] = (s, sign)
    tasks = []
    for i, t in enumerate(doc.get("task", [{"name": "scenario"}])):
        fixed = dict(t.get("set", {}))
        for k in fixed:
            if not (k in FIELDS or k.startswith("param.")):
                raise TuneError(f"{where}: [[task]] #{i + 1}: unknown field {k!r}")
        bad = set(t) - {"name", "set", "duration_s", "window_s"}
        if bad:
            raise TuneError(f"{where}: [[task]] #{i + 1}: unknown key(s) {', '.join(sorted(bad))}")
        tasks.append(Task(str(t.get("name", f"task {i + 1}")), fixed, t.get("duration_s"), t.get("window_s")))
    weights = dict(COST_WEIGHTS)
    for k, v in doc.get("cost", {}).items():
        if k not in COST_WEIGHTS:
            raise TuneError(f"{where}: [cost] unknown weight {k!r} (weights: {', '.join(COST_WEIGHTS)})")
        weights[k] = float(v)
    opt = doc.get("optimizer", {})
    start_set = {}
    for name, v in doc.get("start_set", {}).items():
        if name not in bounds:
            raise TuneError(f"{where}: [start_set] {name} is not a tuned parameter")
        if not (isinstance(v, (int, float)) and bounds[name][0] <= v <= bounds[name][1]):
            raise TuneError(f"{where}: [start_set] {name} must be a number within its bounds")
        start_set[name] = float(v)
    spec = TuneSpec(path=path, name=str(doc.get("name", path.stem)), scenario=str(doc["scenario"]), start=start,
                    start_set=start_set, bounds=bounds, ties=ties, tasks=tuple(tasks),
                    train=_conditions(doc.get("train", {}), f"{where}: [train]"),
                    holdout=_conditions(doc.get("holdout", {"seeds": [100, 101, 102, 103]}), f"{where}: [holdout]"),
                    weights=weights, generations=int(opt.get("generations", 6)),
                    population=int(opt.get("population", 8)), sigma=float(opt.get("sigma", 0.15)),
                    seed=int(opt.get("seed", 0)), duration_s=doc.get("duration_s"),
                    window_s=float(doc.get("window_s", 10.0)), text=text, doc=doc)
    if spec.generations < 1 or spec.population < 4 or not 0 < spec.sigma <= 1:  # CMA-ES's weights need 4
        raise TuneError(f"{where}: [optimizer] needs generations >= 1, population >= 4, 0 < sigma <= 1")
    start_params = ParamStore(start)
    for name, (lo, hi) in bounds.items():
        if name not in start_set and not lo <= start_params[name] <= hi:
            raise TuneError(f"{where}: the {start} value of {name} ({start_params[name]:g}) is outside its bounds")
    parse_study(_study_doc(spec, spec.tasks[0], spec.train[0], {}), path)  # the base scenario and fields check
    return spec


def _study_doc(spec: TuneSpec, task: Task, cond: dict[str, Any], params: dict[str, float]) -> dict:
    fixed = {**task.fixed, **cond, **{f"param.{k}": v for k, v in params.items()}}
    doc: dict[str, Any] = {"name": f"{spec.name}: {task.name}", "scenario": spec.scenario, "set": fixed,
                           "window_s": float(task.window_s if task.window_s is not None else spec.window_s)}
    d = task.duration_s if task.duration_s is not None else spec.duration_s
    if d is not None:
        doc["duration_s"] = float(d)
    return doc


def candidate_params(spec: TuneSpec, x: dict[str, float]) -> dict[str, float]:
    """Tuned values (rounded as a .params file stores them) and the parameters tied to them."""
    out = {k: shortest_float32_decimal(v) for k, v in x.items()}
    for name, (src, sign) in spec.ties.items():
        out[name] = sign * out[src]
    try:
        ParamStore(spec.start, out)
    except ParamError as e:  # the bounds and ties are checked when the file is read: a bug if it happens
        raise TuneError(f"candidate out of range: {e}") from None
    return out


def flight_cost(m: dict[str, Any], duration_s: float, w: dict[str, float]) -> float:
    def settle(k):
        v = m.get(k)
        return 2.0 * duration_s if v is None else v

    if m.get("error"):
        return 1e6
    mean_mm = (m.get("ee_pos_err_mean_last_m") or 1.0) * 1000.0
    return (w["t_settle_1cm_s"] * settle("t_settle_1cm_s") + w["t_settle_1mm_s"] * settle("t_settle_1mm_s")
            + w["ee_overshoot_mm"] * (m.get("ee_overshoot_m") or 0.0) * 1000.0
            + w["max_tilt_deg"] * (m.get("max_tilt_deg") or 90.0)
            + w["ee_pos_err_mean_last_mm"] * mean_mm
            + w["rotor_saturation_after_1s_frac"] * (m.get("rotor_saturation_after_1s_frac") or 0.0))


def fly_candidate_run(doc: dict, values: dict) -> dict:
    """One flight of a candidate (in a worker): the study machinery's run, its row."""
    from sim.study import fly_run

    text = json.dumps(doc, sort_keys=True)
    return fly_run(doc, text, "tune", 0, values)["row"]


def evaluate(spec: TuneSpec, executor: Executor, candidates: list[dict[str, float]],
             conditions: tuple[dict[str, Any], ...]) -> list[dict[str, Any]]:
    """Every candidate over every task x condition, in one batch on the executor."""
    tasks = []
    for ci, params in enumerate(candidates):
        for ti, task in enumerate(spec.tasks):
            for ki, cond in enumerate(conditions):
                tasks.append(((ci, ti, ki), (_study_doc(spec, task, cond, params), {})))
    rows: dict[tuple, dict] = {}
    for key, row in executor.stream(fly_candidate_run, tasks):
        rows[key] = row
    out = []
    w = spec.weights
    for ci, params in enumerate(candidates):
        flights = []
        for ti, task in enumerate(spec.tasks):
            for ki, cond in enumerate(conditions):
                row = rows[(ci, ti, ki)]
                flights.append({"task": task.name, **cond, "cost": flight_cost(row, row.get("sim_time_s") or 1.0, w),
                                **{k: row.get(k) for k in ("t_settle_1cm_s", "t_settle_1mm_s", "ee_overshoot_m",
                                                           "max_tilt_deg", "ee_pos_err_mean_last_m",
                                                           "rotor_saturation_after_1s_frac", "error")}})
        costs = [f["cost"] for f in flights]
        total = float(np.mean(costs) + w["robustness"] * np.max(costs))
        out.append({"params": params, "cost": total, "flights": flights})
    return out


def tune(spec: TuneSpec, executor: Executor, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run CMA-ES from the start preset; returns the history, the best candidate and the
    held-out comparison."""
    try:
        from cmaes import CMA
    except ImportError:
        raise TuneError("amv-sim tune needs the cmaes package: pip install 'amv-flight-stack[studies]'") from None
    names = spec.names
    lo = np.array([spec.bounds[n][0] for n in names])
    hi = np.array([spec.bounds[n][1] for n in names])
    start = ParamStore(spec.start)
    first = {n: spec.start_set.get(n, start[n]) for n in names}
    x0 = np.array([(first[n] - lo[i]) / (hi[i] - lo[i]) for i, n in enumerate(names)])
    opt = CMA(mean=x0, sigma=spec.sigma, bounds=np.array([[0.0, 1.0]] * len(names)), seed=spec.seed,
              population_size=spec.population)

    def params_of(z) -> dict[str, float]:
        return candidate_params(spec, {n: float(lo[i] + z[i] * (hi[i] - lo[i])) for i, n in enumerate(names)})

    t0 = time.perf_counter()
    incumbent = evaluate(spec, executor, [params_of(x0)], spec.train)[0]
    history = [{"generation": 0, "candidates": [incumbent]}]
    best = incumbent
    log(f"start ({spec.start}{' with ' + ', '.join(f'{k} {v:g}' for k, v in spec.start_set.items()) if spec.start_set else ''}): "
        f"cost {incumbent['cost']:.3f}")
    for g in range(1, spec.generations + 1):
        zs = [opt.ask() for _ in range(opt.population_size)]
        cands = [params_of(z) for z in zs]
        results = evaluate(spec, executor, cands, spec.train)
        opt.tell([(z, r["cost"]) for z, r in zip(zs, results)])
        history.append({"generation": g, "candidates": results})
        gbest = min(results, key=lambda r: r["cost"])
        if gbest["cost"] < best["cost"]:
            best = gbest
        log(f"generation {g}/{spec.generations}: best {gbest['cost']:.3f}, so far {best['cost']:.3f} "
            f"({time.perf_counter() - t0:.0f} s)")
    preset = {n: start[n] for n in names} | {n: start[n] for n in spec.ties}  # the preset itself
    held = evaluate(spec, executor, [preset, best["params"]], spec.holdout)
    return {"history": history, "best": best, "holdout": {"start": held[0], "tuned": held[1]},
            "wall_s": time.perf_counter() - t0}


def summarise(flights: list[dict]) -> dict[str, Any]:
    def vals(k):
        return [f[k] for f in flights if f.get(k) is not None]

    t1 = vals("t_settle_1cm_s")
    t2 = vals("t_settle_1mm_s")
    return {"cost_mean": float(np.mean([f["cost"] for f in flights])),
            "t_settle_1cm_s": (min(t1), max(t1)) if t1 else None, "t1cm_never": len(flights) - len(t1),
            "t_settle_1mm_s": (min(t2), max(t2)) if t2 else None, "t1mm_never": len(flights) - len(t2),
            "ee_overshoot_mm_max": 1000.0 * max(vals("ee_overshoot_m") or [0.0]),
            "max_tilt_deg_max": max(vals("max_tilt_deg") or [math.nan]),
            "ee_pos_err_mean_last_mm_max": 1000.0 * max(vals("ee_pos_err_mean_last_m") or [math.nan])}


def write_outputs(spec: TuneSpec, result: dict[str, Any], out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    best = result["best"]["params"]
    params_path = out / "best.params"
    params_path.write_text(format_params_file(ParamStore(spec.start, best), 1, 1))
    (out / "tune.toml").write_text(spec.text)
    (out / "report.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    h = result["holdout"]
    s_start, s_tuned = summarise(h["start"]["flights"]), summarise(h["tuned"]["flights"])
    start = ParamStore(spec.start)

    def rng(x):
        return "never" if x is None else f"{x[0]:.2f}-{x[1]:.2f} s"

    moved = ", ".join(f"{k} = {v:g}" for k, v in spec.start_set.items())
    lines = [f"# {spec.name}: CMA-ES from `{spec.start}`{' with ' + moved if moved else ''}, "
             f"{spec.generations} generations of {spec.population}",
             "", f"Held-out conditions: {len(spec.holdout)} (seeds x payloads) x {len(spec.tasks)} task(s) "
             f"({', '.join(t.name for t in spec.tasks)}).", "",
             f"| | cost (mean + {spec.weights['robustness']:g} x worst) | mean flight cost | t<1cm | t<1mm | "
             "worst overshoot | worst tilt | worst mean EE error (last window) |",
             "|---|---|---|---|---|---|---|---|"]
    for label, s, r in ((f"`{spec.start}`", s_start, h["start"]), ("tuned result", s_tuned, h["tuned"])):
        lines.append(f"| {label} | {r['cost']:.3f} | {s['cost_mean']:.3f} | {rng(s['t_settle_1cm_s'])}"
                     f"{' (%d never)' % s['t1cm_never'] if s['t1cm_never'] else ''} | {rng(s['t_settle_1mm_s'])}"
                     f"{' (%d never)' % s['t1mm_never'] if s['t1mm_never'] else ''} | "
                     f"{s['ee_overshoot_mm_max']:.1f} mm | {s['max_tilt_deg_max']:.1f} deg | "
                     f"{s['ee_pos_err_mean_last_mm_max']:.2f} mm |")
    lines += ["", "| parameter | start | tuned |", "|---|---|---|"]
    for n in [*spec.names, *spec.ties]:
        lines.append(f"| {n} | {start[n]:g} | {best[n]:g} |")
    lines += ["", f"Parameter file: `{params_path.name}` (`amv-autopilot --params-file`, `amv-gcs params load`)."]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return params_path
