"""Experiment files: name, duration, task (q0, initial error, trajectory), controller, plant.

``load(name_or_path)`` accepts a built-in name (exp1, exp2a, exp2b, exp3) or a path to a JSON file.
Every section is validated at load time; a bad value raises ``ConfigError`` naming the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from daemon.control.config import ControllerConfig
from daemon.control.task import Task
from daemon.errors import ConfigError
from sim_server.scenarios import PlantConfig

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
BUILTIN = tuple(sorted(p.stem for p in CONFIG_DIR.glob("*.json")))
_TOP = {"name", "description", "duration_s", "task", "controller", "plant"}


@dataclass(frozen=True)
class Experiment:
    """A validated experiment file."""

    name: str
    description: str
    duration_s: float
    task: Task
    controller: dict[str, Any]
    plant: PlantConfig
    source: Path | None = None

    def controller_config(self, kind: str, a: float | None = None) -> ControllerConfig:
        """The controller section validated for ``kind`` (a: override of the tuned a_i)."""
        return ControllerConfig.from_dict(self.controller, kind, a_override=a)

    @staticmethod
    def from_dict(d: Any, source: Path | None = None) -> Experiment:
        if not isinstance(d, dict):
            raise ConfigError("<root>", "expected a JSON object")
        unknown = sorted(set(d) - _TOP)
        if unknown:
            raise ConfigError(unknown[0], f"unknown key (known: {sorted(_TOP)})")
        name = d.get("name")
        if not isinstance(name, str) or not name:
            raise ConfigError("name", "must be a non-empty string")
        dur = d.get("duration_s")
        if isinstance(dur, bool) or not isinstance(dur, int | float) or not dur > 0:
            raise ConfigError("duration_s", f"must be a number > 0, got {dur!r}")
        plant = PlantConfig.from_dict(d.get("plant", {}))
        ctrl = d.get("controller", {})
        try:
            ControllerConfig.from_dict(ctrl, "ca-eava")  # validate now, at load time
        except ConfigError:
            raise
        except (ValueError, ArithmeticError) as e:  # e.g. a gain whose square overflows
            raise ConfigError("controller", f"{type(e).__name__}: {e}") from e
        return Experiment(
            name=name,
            description=str(d.get("description", "")),
            duration_s=float(dur),
            task=Task.from_dict(d.get("task")),
            controller=dict(ctrl),
            plant=plant,
            source=source,
        )


def load(name_or_path: str | Path) -> Experiment:
    """A built-in experiment by name, or a JSON file by path."""
    p = Path(name_or_path)
    if not p.suffix and str(name_or_path) in BUILTIN:
        p = CONFIG_DIR / f"{name_or_path}.json"
    if not p.is_file():
        raise ConfigError(
            "experiment",
            f"{name_or_path!r} is neither a built-in ({', '.join(BUILTIN)}) nor a file",
        )
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ConfigError("experiment", f"{p}: not valid JSON ({e})") from e
    return Experiment.from_dict(d, source=p)
