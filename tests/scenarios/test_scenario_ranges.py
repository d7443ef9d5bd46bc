"""The table of ranges (scenarios.spec.FIELD_RANGES) covers every numeric field of a scenario file,
holds finite bounds, and every default lies inside it."""

import dataclasses
import math

import pytest

from scenarios.highway_params import ALLOWED_CONFIG, EVENT_RANGES, HIGHWAY_ENV_DEFAULT_LANES_COUNT, HighwayParams
from scenarios.sumo_params import (
    EgoStartParams,
    FlowParams,
    STEP_OUT_RANGES,
    ParkedVehicleParams,
    RedLightQueueParams,
    PedestrianFlowParams,
    RandomTripsParams,
    StepOutParams,
    SumoParams,
)
from scenarios.spec import FIELD_RANGES, ScenarioSpec

NUMERIC_TYPES = {"int", "float"}


def _numeric_fields(cls) -> list[dataclasses.Field]:
    """Fields annotated with int or float (alone or in a union, e.g. `str | float`); bool is not numeric."""
    return [f for f in dataclasses.fields(cls) if NUMERIC_TYPES & {t.strip() for t in str(f.type).split("|")}]


DATACLASS_SECTIONS = [  # (dataclass, its section of FIELD_RANGES, the field path prefix)
    (ScenarioSpec, "scenario", "scenario."),
    (HighwayParams, "highway-env", "params."),
    (SumoParams, "sumo", "params."),
    (FlowParams, "sumo", "params.flows[]."),
    (PedestrianFlowParams, "sumo", "params.pedestrian_flows[]."),
    (EgoStartParams, "sumo", "params.ego_starts[]."),
    (ParkedVehicleParams, "sumo", "params.parked_vehicles[]."),
    (RedLightQueueParams, "sumo", "params.red_light_queues[]."),
    (StepOutParams, "sumo", "params.step_out."),
    (RandomTripsParams, "sumo", "params.random_trips."),
]


def _expected_keys() -> dict[str, set[str]]:
    keys: dict[str, set[str]] = {section: set() for section in FIELD_RANGES}
    for cls, section, prefix in DATACLASS_SECTIONS:
        keys[section] |= {prefix + f.name for f in _numeric_fields(cls)}
    for layout_keys in ALLOWED_CONFIG.values():
        keys["highway-env"] |= {f"params.config.{k}" for k, choices in layout_keys.items() if choices is None}
    keys["highway-env"] |= {f"params.event.{name}[]" for names in EVENT_RANGES.values() for name in names}
    keys["sumo"] |= {f"params.step_out.{name}[]" for name in STEP_OUT_RANGES}
    keys["sumo"] |= {"params.flows[].vehicles_per_hour[]"}  # a rate drawn per seed
    keys["suite"] = {"suite.seeds[]"}
    return keys


def test_every_numeric_field_has_a_range_and_no_range_is_stale():
    expected = _expected_keys()
    for section, ranges in FIELD_RANGES.items():
        assert set(ranges) == expected[section], section


@pytest.mark.parametrize("section", sorted(FIELD_RANGES))
def test_ranges_are_finite_and_ordered(section):
    for name, allowed in FIELD_RANGES[section].items():
        assert math.isfinite(allowed.low) and math.isfinite(allowed.high) and allowed.low <= allowed.high, name
        if allowed.integer:
            assert allowed.low == int(allowed.low) and allowed.high == int(allowed.high), name


@pytest.mark.parametrize("cls, section, prefix", DATACLASS_SECTIONS, ids=lambda v: getattr(v, "__name__", v))
def test_numeric_defaults_lie_inside_their_ranges(cls, section, prefix):
    for f in _numeric_fields(cls):
        default = f.default
        if default is dataclasses.MISSING or default is None or isinstance(default, str):
            continue
        allowed = FIELD_RANGES[section][prefix + f.name]
        assert allowed.low <= default <= allowed.high, f.name


def test_default_lanes_count_is_highway_envs():
    from highway_env.envs.highway_env import HighwayEnv

    assert HighwayEnv.default_config()["lanes_count"] == HIGHWAY_ENV_DEFAULT_LANES_COUNT
