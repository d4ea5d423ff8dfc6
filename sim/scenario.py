"""A scenario file for either path: the plant's and the autopilot's halves, read by each side's
own loader, and the in-process run configuration they make together."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from autopilot.scenario import AutopilotScenario, autopilot_scenario
from autopilot.scenario import ScenarioError as AutopilotScenarioError
from sim.runner import RunConfig, TargetEvent
from sitl.scenario import PlantScenario, plant_scenario, read_toml
from sitl.scenario import ScenarioError as PlantScenarioError

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "missions" / "scenarios"


class ScenarioError(ValueError):
    pass


@dataclass(frozen=True)
class Scenario:
    path: Path
    name: str
    plant: PlantScenario
    autopilot: AutopilotScenario

    def run_config(self, duration_s: float | None = None) -> RunConfig:
        p, a = self.plant, self.autopilot
        return RunConfig(
            gains=a.gains, inertia=p.preset, state=a.state,
            duration_s=duration_s or a.duration_s or 60.0, seed=p.seed, noise=p.noise,
            targets=[TargetEvent(t.time_s, t.target) for t in a.targets], param_overrides=dict(a.params),
            payload_kg=p.payload_kg, wind_force_ned_n=p.wind_force_ned_n, keyframe=p.keyframe,
            gps=p.gps, mocap=p.mocap, faults=p.faults)


def resolve(path_or_name: str) -> Path:
    """A path, or the name of a bundled scenario (`paper` -> missions/scenarios/paper.toml)."""
    p = Path(path_or_name)
    if p.exists() or p.suffix:
        return p
    return SCENARIO_DIR / f"{path_or_name}.toml"


def load_scenario(path_or_name: str) -> Scenario:
    path = resolve(path_or_name)
    try:
        doc = read_toml(path)
        return Scenario(path, str(doc.get("name", path.stem)), plant_scenario(doc, str(path)),
                        autopilot_scenario(doc, str(path)))
    except (PlantScenarioError, AutopilotScenarioError) as e:
        raise ScenarioError(str(e)) from None
