"""The scenarios and suites shipped under `scenarios/`, found by name."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from scenarios.spec import (SCENARIO_DIR, ScenarioError, ScenarioSpec, checked_number, checked_string, load_scenario,
                            read_toml, toml_key)

SUITE_DIR = SCENARIO_DIR / "suites"


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]  # default seeds; `--seeds` overrides


def scenario_files() -> list[Path]:
    return sorted(p for p in SCENARIO_DIR.rglob("*.toml") if SUITE_DIR not in p.parents and "networks" not in p.parts)


@lru_cache(maxsize=None)
def all_scenarios() -> dict[str, ScenarioSpec]:
    specs: dict[str, ScenarioSpec] = {}
    for path in scenario_files():
        spec = load_scenario(path)
        if spec.name in specs:
            raise ScenarioError(path, "scenario.name", f"{spec.name!r} already defined in {specs[spec.name].source}")
        specs[spec.name] = spec
    return specs


def get_scenario(name_or_path: str | Path) -> ScenarioSpec:
    """A shipped scenario by name, or any scenario file by path."""
    if str(name_or_path).endswith(".toml"):
        return load_scenario(name_or_path)
    specs = all_scenarios()
    if name_or_path not in specs:
        raise KeyError(f"unknown scenario {name_or_path!r}; known: {', '.join(sorted(specs))}")
    return specs[name_or_path]


def load_suite(name_or_path: str | Path) -> Suite:
    path = Path(name_or_path) if str(name_or_path).endswith(".toml") else SUITE_DIR / f"{name_or_path}.toml"
    if not path.exists():
        known = ", ".join(sorted(p.stem for p in SUITE_DIR.glob("*.toml")))
        raise KeyError(f"unknown suite {name_or_path!r}; known: {known}")
    data = read_toml(path)
    table = data.get("suite")
    if not isinstance(table, dict):
        raise ScenarioError(path, "suite", "missing [suite] table")
    for key in table:
        if key not in {"name", "description", "scenarios", "seeds"}:
            raise ScenarioError(path, f"suite.{toml_key(key)}", "unknown field (known: description, name, scenarios, seeds)")
    names = table.get("scenarios")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ScenarioError(path, "suite.scenarios", "must be a non-empty list of scenario names")
    known = all_scenarios()
    resolved = []
    for i, n in enumerate(names):
        if n.endswith(".toml"):  # a scenario file, relative to the suite file
            file = (path.parent / n).resolve()
            load_scenario(file)
            resolved.append(str(file))
        elif n not in known:
            raise ScenarioError(path, f"suite.scenarios[{i}]", f"unknown scenario {n!r}")
        else:
            resolved.append(n)
    names = resolved
    seeds = table.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds:
        raise ScenarioError(path, "suite.seeds", f"must be a non-empty list of seeds, got {seeds!r}")
    seeds = [checked_number(s, path, "suite", f"suite.seeds[{i}]") for i, s in enumerate(seeds)]
    name = checked_string(table.get("name", path.stem), path, "suite.name")
    description = table.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(path, "suite.description", f"must be a string, got {description!r}")
    return Suite(name=name, description=description, scenarios=tuple(names), seeds=tuple(seeds))


def suite_names() -> list[str]:
    return sorted(p.stem for p in SUITE_DIR.glob("*.toml"))
