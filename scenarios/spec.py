"""Declarative scenario specs (TOML files), validated on load with errors naming file and field.

Every numeric field of a scenario file, the simulators' `[params]` included, has a finite range
with its unit in `FIELD_RANGES` below; the validation reads its bounds from there and quotes them
in the error.
"""

from __future__ import annotations

import json
import re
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


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_TAG = re.compile(r"[a-z0-9_]+")  # a scenario tag


def toml_key(key: str) -> str:
    """A key as a field name shows it: bare when TOML allows, else quoted ("", "a b", "a.b")."""
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key)


# ------------------------------------------------------------------------------------ ranges


@dataclass(frozen=True)
class FieldRange:
    """The closed interval [low, high] a numeric field must lie in, with its unit."""

    low: float
    high: float
    unit: str = ""  # "" for dimensionless fields
    integer: bool = False  # an integer field takes no float (3.0) and no bool

    def describe(self) -> str:
        if self.integer:
            kind, low, high = "an integer", str(int(self.low)), str(int(self.high))
        else:
            kind, low, high = "a number", f"{self.low:g}", f"{self.high:g}"
        return f"{kind} in [{low}, {high}]" + (f" {self.unit}" if self.unit else "")


# Section -> field path -> range. Sections: "scenario" (the [scenario] table, any simulator), "suite"
# (suite files), one per simulator (its [params] table). "[]" stands for any list index.
FIELD_RANGES: dict[str, dict[str, FieldRange]] = {
    "scenario": {
        "scenario.duration_s": FieldRange(1.0, 600.0, "s"),  # and at least one plan period
        "scenario.sim_hz": FieldRange(10.0, 100.0, "Hz"),
        "scenario.plan_hz": FieldRange(0.5, 10.0, "Hz"),  # sim_hz / plan_hz must be whole
    },
    "suite": {
        "suite.seeds[]": FieldRange(0, 2**31 - 1, integer=True),  # the range the env draws seeds from
    },
    "highway-env": {
        "params.spawn_period_s": FieldRange(0.1, 60.0, "s"),
        "params.speed_limit_mps": FieldRange(1.0, 50.0, "m/s"),
        "params.route_ahead_m": FieldRange(10.0, 10_000.0, "m"),  # highway-v0's road is 10 km long
        "params.config.lanes_count": FieldRange(1, 8, "lanes", integer=True),
        "params.config.vehicles_count": FieldRange(0, 100, "vehicles", integer=True),
        "params.config.vehicles_density": FieldRange(0.1, 5.0, "x highway-env's default density"),
        "params.config.initial_lane_id": FieldRange(0, 7, "(lane index, below lanes_count)", integer=True),
        "params.config.ego_spacing": FieldRange(0.5, 10.0, "x highway-env's default gap ahead of the ego"),
        "params.config.initial_vehicle_count": FieldRange(0, 50, "vehicles", integer=True),
        "params.config.spawn_probability": FieldRange(0.0, 1.0, "(probability per spawn period)"),
        "params.event.onset_s[]": FieldRange(0.0, 600.0, "s after the start"),
        "params.event.gap_m[]": FieldRange(0.0, 100.0, "m, bumper to bumper, at the onset"),
        "params.event.deceleration_mps2[]": FieldRange(0.5, 10.0, "m/s^2"),
        "params.event.relative_speed_mps[]": FieldRange(-10.0, 15.0, "m/s slower than the ego"),
        "params.event.low_speed_mps[]": FieldRange(0.0, 40.0, "m/s"),
        "params.event.acceleration_mps2[]": FieldRange(0.5, 5.0, "m/s^2"),
        "params.event.ego_speed_mps[]": FieldRange(1.0, 40.0, "m/s, the ego's at the start"),
    },
    "sumo": {
        "params.ego_depart_lane": FieldRange(0, 7, "(lane index, 0 = rightmost)", integer=True),
        "params.ego_depart_pos_m": FieldRange(0.0, 10_000.0, "m"),
        "params.ego_depart_speed_mps": FieldRange(0.0, 50.0, "m/s"),  # and at most ego_max_speed_mps
        "params.ego_length_m": FieldRange(1.0, 20.0, "m"),
        "params.ego_width_m": FieldRange(0.5, 4.0, "m"),
        "params.ego_wheelbase_m": FieldRange(0.5, 15.0, "m"),  # and at most ego_length_m
        "params.ego_max_speed_mps": FieldRange(1.0, 60.0, "m/s"),
        "params.warmup_s": FieldRange(0.0, 600.0, "s"),
        "params.ego_insert_timeout_s": FieldRange(1.0, 600.0, "s"),
        "params.max_vehicles": FieldRange(1, 2000, "vehicles", integer=True),
        "params.time_to_teleport_s": FieldRange(-1.0, 3600.0, "s (negative: never teleport)"),
        "params.speed_dev": FieldRange(0.0, 1.0, "(fraction of the speed limit)"),
        "params.flows[].vehicles_per_hour": FieldRange(1.0, 10_000.0, "vehicles/h"),
        "params.flows[].vehicles_per_hour[]": FieldRange(1.0, 10_000.0, "vehicles/h (a range drawn per seed)"),
        "params.flows[].depart_lane": FieldRange(0, 7, "(lane index)", integer=True),
        "params.flows[].depart_speed": FieldRange(0.0, 50.0, "m/s"),
        "params.flows[].begin_s": FieldRange(0.0, 36_000.0, "s"),
        "params.flows[].end_s": FieldRange(0.0, 36_000.0, "s"),  # and after begin_s
        "params.ego_starts[].depart_lane": FieldRange(0, 7, "(lane index, 0 = rightmost)", integer=True),
        "params.ego_starts[].depart_pos_m": FieldRange(0.0, 10_000.0, "m"),
        "params.ego_starts[].depart_speed_mps": FieldRange(0.0, 50.0, "m/s"),  # and at most ego_max_speed_mps
        "params.step_out.depart_pos_m": FieldRange(0.0, 10_000.0, "m (along from_edge)"),
        "params.step_out.arrival_pos_m": FieldRange(0.0, 10_000.0, "m (along to_edge)"),
        "params.step_out.time_to_ego_s[]": FieldRange(0.1, 30.0, "s (the ego's distance over its speed)"),
        "params.step_out.walking_speed_mps[]": FieldRange(0.1, 5.0, "m/s"),
        "params.parked_vehicles[].pos_m": FieldRange(0.0, 10_000.0, "m (front bumper along the edge)"),
        "params.parked_vehicles[].lane": FieldRange(0, 7, "(lane index, 0 = rightmost)", integer=True),
        "params.red_light_queues[].lane": FieldRange(0, 7, "(lane index, 0 = rightmost)", integer=True),
        "params.red_light_queues[].vehicles": FieldRange(1, 30, "(vehicles in the queue)", integer=True),
        "params.pedestrian_flows[].persons_per_hour": FieldRange(1.0, 10_000.0, "persons/h"),
        "params.pedestrian_flows[].depart_pos_m": FieldRange(0.0, 10_000.0, "m (along from_edge)"),
        "params.pedestrian_flows[].arrival_pos_m": FieldRange(0.0, 10_000.0, "m (along to_edge)"),
        "params.pedestrian_flows[].begin_s": FieldRange(0.0, 36_000.0, "s"),
        "params.pedestrian_flows[].end_s": FieldRange(0.0, 36_000.0, "s"),  # and after begin_s
        "params.jaywalk_probability": FieldRange(0.0, 1.0, "(probability per decision)"),
        "params.random_trips.period_s": FieldRange(0.1, 60.0, "s"),
        "params.random_trips.fringe_factor": FieldRange(1.0, 100.0),
        "params.random_trips.min_distance_m": FieldRange(0.0, 10_000.0, "m"),
        "params.random_trips.end_s": FieldRange(0.0, 36_000.0, "s (0: warmup_s + duration_s)"),
        "params.random_trips.pedestrian_period_s": FieldRange(0.0, 60.0, "s (0: no pedestrians)"),
        "params.random_trips.pedestrian_max_distance_m": FieldRange(10.0, 10_000.0, "m"),
    },
}

_LIST_INDEX = re.compile(r"\[\d+\]")


def field_range(section: str, field_name: str) -> FieldRange:
    """The range of a field, e.g. ("sumo", "params.flows[3].begin_s")."""
    return FIELD_RANGES[section][_LIST_INDEX.sub("[]", field_name)]


def checked_number(value: Any, source: str | Path, section: str, field_name: str) -> float | int:
    """`value` if it is a number inside its range in FIELD_RANGES (an int for integer fields, else a
    float); `ScenarioError` naming the file, the field and the range otherwise."""
    allowed = field_range(section, field_name)
    types = (int,) if allowed.integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, types):
        raise ScenarioError(source, field_name, f"must be {allowed.describe()}, got {value!r}")
    if not allowed.low <= value <= allowed.high:  # NaN fails too; ints compare exactly, however large
        raise ScenarioError(source, field_name, f"must be {allowed.describe()}, got {value!r}")
    return int(value) if allowed.integer else float(value)


def checked_string(value: Any, source: str | Path, field_name: str, choices: tuple[str, ...] | None = None) -> str:
    if not isinstance(value, str) or not value:
        raise ScenarioError(source, field_name, f"must be a non-empty string, got {value!r}")
    if choices is not None and value not in choices:
        raise ScenarioError(source, field_name, f"must be one of {list(choices)}, got {value!r}")
    return value


# -------------------------------------------------------------------------------------- spec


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
    # What kind of situation it is, as nuPlan's scenario types ("cut_in", "lead_brake", ...): the
    # summary aggregates per tag as well as per family.
    tags: tuple[str, ...] = ()
    params: dict[str, Any] = field(default_factory=dict)  # simulator-specific, checked by the backend
    source: str = "<memory>"

    def __post_init__(self) -> None:
        src = self.source
        checked_string(self.name, src, "scenario.name")
        checked_string(self.family, src, "scenario.family")
        checked_string(self.simulator, src, "scenario.simulator", SIMULATORS)
        if not isinstance(self.description, str):
            raise ScenarioError(src, "scenario.description", f"must be a string, got {self.description!r}")
        if not isinstance(self.tags, tuple) or not all(isinstance(t, str) and _TAG.fullmatch(t) for t in self.tags):
            raise ScenarioError(src, "scenario.tags", f"must be a list of lower-case words (a-z, 0-9, _), "
                                f"got {list(self.tags) if isinstance(self.tags, tuple) else self.tags!r}")
        for name in ("duration_s", "sim_hz", "plan_hz"):
            checked_number(getattr(self, name), src, "scenario", f"scenario.{name}")
        ratio = self.sim_hz / self.plan_hz  # both finite and positive by now
        if abs(ratio - round(ratio)) > 1e-9:
            raise ScenarioError(src, "scenario.plan_hz",
                                f"sim_hz / plan_hz must be a whole number, got {self.sim_hz} / {self.plan_hz}")
        plan_period_s = 1.0 / self.plan_hz
        if self.duration_s < plan_period_s:  # an episode without a single plan would score a clean 1.0
            raise ScenarioError(src, "scenario.duration_s", f"must be at least one plan period "
                                f"(1 / plan_hz = {plan_period_s:g} s), got {self.duration_s}")

    @property
    def ticks_per_plan(self) -> int:
        return int(round(self.sim_hz / self.plan_hz))


_SCENARIO_KEYS = {"name", "family", "simulator", "duration_s", "sim_hz", "plan_hz", "description", "tags"}


def parse_scenario(data: dict[str, Any], source: str | Path) -> ScenarioSpec:
    if not isinstance(data.get("scenario"), dict):
        raise ScenarioError(source, "scenario", "missing [scenario] table")
    table = data["scenario"]
    unknown = set(table) - _SCENARIO_KEYS
    if unknown:
        raise ScenarioError(source, f"scenario.{toml_key(sorted(unknown)[0])}",
                            f"unknown field (known: {sorted(_SCENARIO_KEYS)})")
    for required in ("name", "family", "simulator", "duration_s"):
        if required not in table:
            raise ScenarioError(source, f"scenario.{required}", "is required")
    extra = set(data) - {"scenario", "params"}
    if extra:
        raise ScenarioError(source, toml_key(sorted(extra)[0]), "unknown table (known: scenario, params)")
    params = data.get("params", {})
    if not isinstance(params, dict):
        raise ScenarioError(source, "params", "must be a table")
    if isinstance(table.get("tags"), list):
        table = {**table, "tags": tuple(table["tags"])}
    spec = ScenarioSpec(**table, params=dict(params), source=str(source))
    validate_params(spec)
    return spec


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file's tables; `ScenarioError` naming the file when it cannot be read or parsed."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(path, "<syntax>", str(err)) from None
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(path, "<file>", str(err)) from None


def load_scenario(path: str | Path) -> ScenarioSpec:
    path = Path(path)
    return parse_scenario(read_toml(path), path)


def validate_params(spec: ScenarioSpec) -> None:
    """Check the simulator-specific `params` table against that simulator's schema
    (`scenarios.highway_params`, `scenarios.sumo_params`); raises `ScenarioError` naming the field."""
    # The schemas build on this module's checked_* helpers: imported here, not at the top, to keep
    # the import order one-way within the package.
    if spec.simulator == "highway-env":
        from scenarios.highway_params import HighwayParams

        HighwayParams.from_spec(spec)
    elif spec.simulator == "sumo":
        from scenarios.sumo_params import SumoParams

        SumoParams.from_spec(spec)
