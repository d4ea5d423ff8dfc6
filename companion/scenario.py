"""The companion's part of a scenario file (TOML): the flight-controller link's impairment.

    [fc_link]
    latency_ms = 20.0   # added one-way delay
    jitter_ms = 0.0     # added uniform delay 0..jitter (order kept)
    loss = 0.05         # datagram loss probability, each way
    seed = 0

The other tables belong to the plant and the autopilot (`sitl/scenario.py`, `autopilot/scenario.py`);
in the companion deployment the end-effector timeline ([[targets]], read with the autopilot's
loader) is the companion's to fly: each target is an end-effector goto at its time after the
vehicle is first seen flying.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

_KEYS = {"latency_ms", "jitter_ms", "loss", "seed"}


class ScenarioError(ValueError):
    pass


@dataclass(frozen=True)
class FcLink:
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    seed: int = 0

    @property
    def active(self) -> bool:
        return bool(self.latency_ms or self.jitter_ms or self.loss)

    def override(self, latency_ms=None, jitter_ms=None, loss=None) -> "FcLink":
        out = replace(self, **{k: v for k, v in (("latency_ms", latency_ms), ("jitter_ms", jitter_ms),
                                                 ("loss", loss)) if v is not None})
        out.check("the flight-controller link")
        return out

    def check(self, where: str) -> None:
        for name in ("latency_ms", "jitter_ms"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0 <= v <= 10_000):
                raise ScenarioError(f"{where}: {name} must be within 0..10000 ms, got {v!r}")
        if isinstance(self.loss, bool) or not isinstance(self.loss, (int, float)) or not (0 <= self.loss < 1):
            raise ScenarioError(f"{where}: loss must be a probability within [0, 1), got {self.loss!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ScenarioError(f"{where}: seed must be a non-negative integer, got {self.seed!r}")


def fc_link(doc: dict, where: str = "scenario") -> FcLink:
    t = doc.get("fc_link", {})
    if not isinstance(t, dict):
        raise ScenarioError(f"{where}: [fc_link] must be a table")
    bad = set(t) - _KEYS
    if bad:
        raise ScenarioError(f"{where}: unknown key(s) in [fc_link]: {', '.join(sorted(bad))}")
    link = FcLink(**t)
    link.check(f"{where}: [fc_link]")
    return link


def _read(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ScenarioError(f"scenario file {str(path)!r} not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario file {str(path)!r} is not valid TOML: {e}") from None


def load_fc_link(path: Path) -> FcLink:
    return fc_link(_read(path), str(path))


def load_targets(path: Path) -> tuple:
    """The scenario's end-effector timeline (autopilot.scenario.TimedTarget), validated as the autopilot does."""
    from autopilot.scenario import ScenarioError as AutopilotScenarioError
    from autopilot.scenario import autopilot_scenario

    try:
        return autopilot_scenario(_read(path), str(path)).targets
    except AutopilotScenarioError as e:
        raise ScenarioError(str(e)) from None
