"""The plant's part of a scenario file (TOML): vehicle, sensors, disturbances.

A scenario file has the tables [run], [vehicle], [sensors], [disturbance], [autopilot] and
[[targets]]; this module reads the plant's tables and checks their keys, and leaves the
autopilot's to `autopilot/scenario.py` (the two packages share no code; tests/contract checks
they agree on the file layout).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from sitl.faults import Fault, FaultError, FaultTimeline
from sitl.model.presets import PRESETS
from sitl.plant import KEYFRAMES

TOP_LEVEL = {"name", "description", "run", "vehicle", "sensors", "disturbance", "autopilot", "targets",
             "fc_link", "faults"}  # [fc_link]: the companion's (companion/scenario.py); [[faults]]: sitl/faults.py
_TABLES = {
    "vehicle": {"preset", "keyframe", "payload_kg"},
    "sensors": {"noise", "seed", "gps", "mocap"},
    "disturbance": {"wind_force_ned_n"},
}


class ScenarioError(ValueError):
    pass


@dataclass(frozen=True)
class PlantScenario:
    preset: str = "paper"
    keyframe: str = "hover"
    payload_kg: float = 0.0
    noise: bool = True
    seed: int = 0
    gps: bool = True
    mocap: bool = True
    wind_force_ned_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    faults: tuple[Fault, ...] = ()  # the [[faults]] timeline (sitl/faults.py)


def read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ScenarioError(f"scenario file {str(path)!r} not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario file {str(path)!r} is not valid TOML: {e}") from None
    except OSError as e:
        raise ScenarioError(f"cannot read scenario file {str(path)!r}: {e.strerror or e}") from None


def plant_scenario(doc: dict, where: str = "scenario") -> PlantScenario:
    unknown = set(doc) - TOP_LEVEL
    if unknown:
        raise ScenarioError(f"{where}: unknown table(s) {', '.join(sorted(unknown))}")
    vals = {}
    for table, keys in _TABLES.items():
        t = doc.get(table, {})
        if not isinstance(t, dict):
            raise ScenarioError(f"{where}: [{table}] must be a table")
        bad = set(t) - keys
        if bad:
            raise ScenarioError(f"{where}: unknown key(s) in [{table}]: {', '.join(sorted(bad))}")
        vals.update(t)
    try:
        faults = FaultTimeline.from_tables(doc.get("faults", []), where).faults
    except FaultError as e:
        raise ScenarioError(str(e)) from None
    s = PlantScenario(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in vals.items()}, faults=faults)
    if s.preset not in PRESETS:
        raise ScenarioError(f"{where}: unknown vehicle preset {s.preset!r} (choose from {', '.join(PRESETS)})")
    if s.keyframe not in KEYFRAMES:
        raise ScenarioError(f"{where}: unknown keyframe {s.keyframe!r} (choose from {', '.join(KEYFRAMES)})")
    if not (isinstance(s.payload_kg, (int, float)) and 0.0 <= s.payload_kg <= 1.0):
        raise ScenarioError(f"{where}: payload_kg must be between 0 and 1 kg")
    w = s.wind_force_ned_n
    if len(w) != 3 or not all(isinstance(x, (int, float)) and math.isfinite(x) and abs(x) <= 20 for x in w):
        raise ScenarioError(f"{where}: wind_force_ned_n must be 3 numbers within +-20 N")
    if not isinstance(s.seed, int) or s.seed < 0:
        raise ScenarioError(f"{where}: seed must be a non-negative integer")
    return s


def load_plant_scenario(path: Path) -> PlantScenario:
    return plant_scenario(read_toml(path), str(path))
