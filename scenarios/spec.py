"""Declarative scenario specs (TOML files), validated on load with errors naming file and field."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SCENARIO_DIR = Path(__file__).parent
SIMULATORS = ("highway-env", "sumo")


class ScenarioError(ValueError):
    """A scenario or suite file is malformed; the message names the file and the field."""

    def __init__(self, source: str | Path, field_name: str, problem: str):
        self.source, self.field_name, self.problem = str(source), field_name, problem
        super().__init__(f"{source}: field '{field_name}': {problem}")


@dataclass(frozen=True)
class ScenarioSpec:
    """One scenario: a simulator family plus its parameters; the seed is chosen at run time."""

    name: str
    family: str  # e.g. highway, merge, roundabout, intersection, sumo-merge
    simulator: str  # one of SIMULATORS
    duration_s: float
    sim_hz: float = 10.0
    plan_hz: float = 2.0
    description: str = ""
    params: dict[str, Any] = field(default_factory=dict)  # simulator-specific, checked by the backend
    source: str = "<memory>"

    def __post_init__(self) -> None:
        check = lambda ok, f, msg: None if ok else (_ for _ in ()).throw(ScenarioError(self.source, f, msg))
        check(isinstance(self.name, str) and self.name, "scenario.name", "must be a non-empty string")
        check(isinstance(self.family, str) and self.family, "scenario.family", "must be a non-empty string")
        check(self.simulator in SIMULATORS, "scenario.simulator", f"must be one of {SIMULATORS}, got {self.simulator!r}")
        for name in ("duration_s", "sim_hz", "plan_hz"):
            value = getattr(self, name)
            check(isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0,
                  f"scenario.{name}", f"must be a positive number, got {value!r}")
        check(self.sim_hz >= 10.0, "scenario.sim_hz", f"must be >= 10 Hz, got {self.sim_hz}")
        ratio = self.sim_hz / self.plan_hz
        check(abs(ratio - round(ratio)) < 1e-9 and ratio >= 1, "scenario.plan_hz",
              f"sim_hz / plan_hz must be a whole number >= 1, got {self.sim_hz} / {self.plan_hz}")

    @property
    def ticks_per_plan(self) -> int:
        return int(round(self.sim_hz / self.plan_hz))


_SCENARIO_KEYS = {"name", "family", "simulator", "duration_s", "sim_hz", "plan_hz", "description"}


def parse_scenario(data: dict[str, Any], source: str | Path) -> ScenarioSpec:
    if not isinstance(data.get("scenario"), dict):
        raise ScenarioError(source, "scenario", "missing [scenario] table")
    table = data["scenario"]
    unknown = set(table) - _SCENARIO_KEYS
    if unknown:
        raise ScenarioError(source, f"scenario.{sorted(unknown)[0]}", f"unknown field (known: {sorted(_SCENARIO_KEYS)})")
    for required in ("name", "family", "simulator", "duration_s"):
        if required not in table:
            raise ScenarioError(source, f"scenario.{required}", "is required")
    extra = set(data) - {"scenario", "params"}
    if extra:
        raise ScenarioError(source, sorted(extra)[0], "unknown table (known: scenario, params)")
    params = data.get("params", {})
    if not isinstance(params, dict):
        raise ScenarioError(source, "params", "must be a table")
    spec = ScenarioSpec(**table, params=dict(params), source=str(source))
    from envs.factory import validate_params  # late import: envs depends on scenarios, not the reverse

    validate_params(spec)
    return spec


def load_scenario(path: str | Path) -> ScenarioSpec:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(path, "<syntax>", str(err)) from None
    except OSError as err:
        raise ScenarioError(path, "<file>", str(err)) from None
    return parse_scenario(data, path)
