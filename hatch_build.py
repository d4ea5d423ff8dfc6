"""Hatch build hook: generate mavlink_dialect/aerial_manipulation.py with pymavlink's mavgen.

Runs for wheel and editable builds (``pip install -e .``, ``pip wheel .``); pymavlink comes from
``[build-system].requires``. The generated file is gitignored; the wheel target lists it in ``artifacts`` so it
is packaged anyway. The generation itself lives in ``mavlink_dialect/generate.py``, loaded here by path because
the package is not installed (and its ``__init__`` needs the very module being generated).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

GENERATED = "mavlink_dialect/aerial_manipulation.py"


def _load_generator(root: Path) -> Any:
    path = root / "mavlink_dialect" / "generate.py"
    spec = importlib.util.spec_from_file_location("_amv_mavlink_dialect_generate", path)
    if spec is None or spec.loader is None:
        raise RuntimeError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class CustomBuildHook(BuildHookInterface):
    PLUGIN_NAME = "custom"

    def initialize(self, version: str, build_data: dict[str, Any]) -> None:
        if self.target_name == "sdist":  # the sdist ships the XML and generate.py; its wheel build generates
            return
        root = Path(self.root)
        generator = _load_generator(root)
        target = generator.generate(root / "mavlink_dialect")
        self.app.display_info(f"generated {target.relative_to(root)} with mavgen")

    def clean(self, versions: list[str]) -> None:
        (Path(self.root) / GENERATED).unlink(missing_ok=True)
