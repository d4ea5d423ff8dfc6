"""The autopilot's part of a scenario file (TOML): gains, state source, parameter overrides and
the timeline of end-effector targets (seconds after the first sensor sample, NED metres).

Starting from a scenario is a simulation-only start (armed, in the air, at the scenario's
state): the process refuses it unless its sensor link is a simulator (`--sim`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.core import STATE_SOURCES
from autopilot.params import PRESETS, ParamError, ParamStore
from autopilot.topics import EeTarget

TOP_LEVEL = {"name", "description", "run", "vehicle", "sensors", "disturbance", "autopilot", "targets",
             "fc_link", "faults"}  # [fc_link]: the companion's (companion/scenario.py); [[faults]]: the plant's
_AUTOPILOT_KEYS = {"gains", "state", "params"}
_TARGET_KEYS = {"time_s", "ee_ned_m", "yaw_deg", "pitch_deg"}
_RUN_KEYS = {"duration_s"}


class ScenarioError(ValueError):
    pass


@dataclass(frozen=True)
class TimedTarget:
    time_s: float
    target: EeTarget


@dataclass(frozen=True)
class AutopilotScenario:
    gains: str = "paper"
    state: str = "estimated"
    params: dict[str, float] = field(default_factory=dict)
    targets: tuple[TimedTarget, ...] = ()
    duration_s: float | None = None


def _num(x, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise ScenarioError(f"{where} must be a finite number")
    return float(x)


def autopilot_scenario(doc: dict, where: str = "scenario") -> AutopilotScenario:
    unknown = set(doc) - TOP_LEVEL
    if unknown:
        raise ScenarioError(f"{where}: unknown table(s) {', '.join(sorted(unknown))}")
    ap = doc.get("autopilot", {})
    bad = set(ap) - _AUTOPILOT_KEYS
    if bad:
        raise ScenarioError(f"{where}: unknown key(s) in [autopilot]: {', '.join(sorted(bad))}")
    run = doc.get("run", {})
    bad = set(run) - _RUN_KEYS
    if bad:
        raise ScenarioError(f"{where}: unknown key(s) in [run]: {', '.join(sorted(bad))}")
    gains = ap.get("gains", "paper")
    if gains not in PRESETS:
        raise ScenarioError(f"{where}: unknown gain preset {gains!r} (choose from {', '.join(PRESETS)})")
    state = ap.get("state", "estimated")
    if state not in STATE_SOURCES:
        raise ScenarioError(f"{where}: unknown state source {state!r} (choose from {', '.join(STATE_SOURCES)})")
    params = {str(k).upper(): _num(v, f"{where}: [autopilot.params] {k}") for k, v in ap.get("params", {}).items()}
    try:
        ParamStore(gains, params)
    except ParamError as e:
        raise ScenarioError(f"{where}: {e}") from None
    targets = []
    for i, t in enumerate(doc.get("targets", [])):
        w = f"{where}: [[targets]] #{i + 1}"
        bad = set(t) - _TARGET_KEYS
        if bad:
            raise ScenarioError(f"{w}: unknown key(s) {', '.join(sorted(bad))}")
        if "ee_ned_m" not in t:
            raise ScenarioError(f"{w}: ee_ned_m is required")
        p = t["ee_ned_m"]
        if not isinstance(p, list) or len(p) != 3:
            raise ScenarioError(f"{w}: ee_ned_m must be [north, east, down] in metres")
        pos = tuple(_num(x, f"{w}: ee_ned_m") for x in p)
        ts = _num(t.get("time_s", 0.0), f"{w}: time_s")
        if ts < 0:
            raise ScenarioError(f"{w}: time_s must be >= 0")
        yaw = math.radians(_num(t.get("yaw_deg", 0.0), f"{w}: yaw_deg"))
        pitch = math.radians(_num(t.get("pitch_deg", 0.0), f"{w}: pitch_deg"))
        targets.append(TimedTarget(ts, EeTarget(pos, yaw, pitch)))
    duration = run.get("duration_s")
    if duration is not None:
        duration = _num(duration, f"{where}: [run] duration_s")
        if duration <= 0:
            raise ScenarioError(f"{where}: [run] duration_s must be positive")
    return AutopilotScenario(gains, state, params, tuple(sorted(targets, key=lambda x: x.time_s)), duration)


def load_autopilot_scenario(path: Path) -> AutopilotScenario:
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise ScenarioError(f"scenario file {str(path)!r} not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario file {str(path)!r} is not valid TOML: {e}") from None
    return autopilot_scenario(doc, str(path))
