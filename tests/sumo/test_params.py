from pathlib import Path

import pytest

from envs.sumo.params import SumoParams
from scenarios.spec import ScenarioError, ScenarioSpec, load_scenario, parse_scenario

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios" / "sumo"
GOOD = {
    "network": "highway_merge",
    "ego_route": ["ramp", "merge", "main_out"],
    "ego_depart_pos_m": 100.0,
    "ego_depart_speed_mps": 15,
    "flows": [{"route": ["main_in", "merge", "main_out"], "vehicles_per_hour": 1000.0}],
}


def spec_with(params):
    return ScenarioSpec(name="t", family="sumo-merge", simulator="sumo", duration_s=10.0, params=params, source="t.toml")


def test_good_params():
    p = SumoParams.from_spec(spec_with(GOOD))
    assert p.network == "highway_merge"
    assert p.ego_route == ("ramp", "merge", "main_out")
    assert p.ego_depart_speed_mps == 15.0
    assert p.flows[0].vehicles_per_hour == 1000.0 and p.flows[0].depart_lane == "best"


@pytest.mark.parametrize(
    "change,field",
    [
        ({"bogus": 1}, "params.bogus"),
        ({"network": None}, "params.network"),
        ({"network": "atlantis"}, "params.network"),
        ({"ego_route": []}, "params.ego_route"),
        ({"ego_route": ["ramp", 3]}, "params.ego_route[1]"),
        ({"ego_depart_pos_m": "far"}, "params.ego_depart_pos_m"),
        ({"ego_depart_speed_mps": -1.0}, "params.ego_depart_speed_mps"),
        ({"max_vehicles": 10.5}, "params.max_vehicles"),
        ({"max_vehicles": True}, "params.max_vehicles"),
        ({"randomize_signal_offsets": 1}, "params.randomize_signal_offsets"),
        ({"flows": {"route": ["ramp"]}}, "params.flows"),
        ({"flows": [{"route": ["ramp"]}]}, "params.flows[0].vehicles_per_hour"),
        ({"flows": [{"route": ["ramp"], "vehicles_per_hour": 10.0, "speed": 3}]}, "params.flows[0].speed"),
        ({"flows": [{"vehicles_per_hour": 10.0}]}, "params.flows[0].route"),
        ({"flows": [{"from_edge": "ramp", "vehicles_per_hour": 10.0}]}, "params.flows[0].to_edge"),
        ({"flows": [{"route": ["ramp"], "vehicles_per_hour": 10.0, "depart_lane": "left"}]}, "params.flows[0].depart_lane"),
        ({"random_trips": {"fringe_factor": 2.0}}, "params.random_trips.period_s"),
        ({"random_trips": {"period_s": 0.0}}, "params.random_trips.period_s"),
    ],
)
def test_malformed_params_name_the_field(change, field):
    params = {**GOOD, **change}
    params = {k: v for k, v in params.items() if v is not None}
    with pytest.raises(ScenarioError) as info:
        SumoParams.from_spec(spec_with(params))
    assert info.value.field_name == field
    assert info.value.source == "t.toml"
    assert field in str(info.value)


def test_missing_required_field():
    with pytest.raises(ScenarioError) as info:
        SumoParams.from_spec(spec_with({"network": "highway_merge"}))
    assert info.value.field_name == "params.ego_route"


def test_parse_scenario_validates_sumo_params():
    data = {"scenario": {"name": "x", "family": "sumo-merge", "simulator": "sumo", "duration_s": 5.0},
            "params": {**GOOD, "ego_depart_lane": "rightmost"}}
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "x.toml")
    assert info.value.field_name == "params.ego_depart_lane"


def test_network_dependent_checks_at_construction():
    from envs.sumo.backend import SumoBackend

    for change, field in [
        ({"ego_route": ["ramp", "main_out"]}, "params.ego_route"),
        ({"ego_route": ["nowhere"]}, "params.ego_route"),
        ({"ego_depart_lane": 3}, "params.ego_depart_lane"),
        ({"ego_depart_pos_m": 5000.0}, "params.ego_depart_pos_m"),
        ({"flows": [{"from_edge": "main_out", "to_edge": "ramp", "vehicles_per_hour": 5.0}]}, "params.flows[0].to_edge"),
        ({"flows": [{"route": ["main_in", "nope"], "vehicles_per_hour": 5.0}]}, "params.flows[0].route"),
    ]:
        with pytest.raises(ScenarioError) as info:
            SumoBackend(spec_with({**GOOD, **change}))
        assert info.value.field_name == field, change


def test_shipped_specs_load():
    files = sorted(SCENARIO_DIR.glob("*.toml"))
    assert len(files) >= 6
    families = set()
    for path in files:
        spec = load_scenario(path)
        assert spec.simulator == "sumo" and spec.sim_hz == 10 and spec.plan_hz == 2
        SumoParams.from_spec(spec)
        families.add(spec.family)
    assert {"sumo-merge", "sumo-intersection", "sumo-roundabout"} <= families
