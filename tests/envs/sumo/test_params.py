from pathlib import Path

import pytest

from scenarios.sumo_params import SumoParams
from scenarios.spec import ScenarioError, ScenarioSpec, load_scenario, parse_scenario

SCENARIO_DIR = Path(__file__).resolve().parents[3] / "scenarios" / "sumo"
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
        ({"pedestrian_flows": {"from_edge": "ramp"}}, "params.pedestrian_flows"),
        ({"pedestrian_flows": [{"from_edge": "ramp", "to_edge": "main_out"}]}, "params.pedestrian_flows[0].persons_per_hour"),
        ({"pedestrian_flows": [{"from_edge": "ramp", "persons_per_hour": 10.0}]}, "params.pedestrian_flows[0].to_edge"),
        ({"pedestrian_flows": [{"from_edge": "ramp", "to_edge": "main_out", "persons_per_hour": 10.0, "speed": 1}]},
         "params.pedestrian_flows[0].speed"),
        ({"pedestrian_flows": [{"from_edge": "ramp", "to_edge": "main_out", "persons_per_hour": 10.0,
                                "begin_s": 5.0, "end_s": 5.0}]}, "params.pedestrian_flows[0].end_s"),
        ({"jaywalk_probability": "often"}, "params.jaywalk_probability"),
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


FLOW = {"route": ["main_in", "merge", "main_out"], "vehicles_per_hour": 1000.0}


@pytest.mark.parametrize(
    "change,field,allowed",
    [
        ({"ego_depart_speed_mps": float("inf")}, "params.ego_depart_speed_mps", "[0, 50] m/s"),
        ({"ego_depart_pos_m": float("nan")}, "params.ego_depart_pos_m", "[0, 10000] m"),
        ({"warmup_s": 1e9}, "params.warmup_s", "[0, 600] s"),
        ({"max_vehicles": 10**9}, "params.max_vehicles", "an integer in [1, 2000] vehicles"),
        ({"max_vehicles": 150.0}, "params.max_vehicles", "an integer in"),
        ({"ego_depart_lane": True}, "params.ego_depart_lane", "an integer in"),
        ({"time_to_teleport_s": -1e300}, "params.time_to_teleport_s", "[-1, 3600] s"),
        ({"speed_dev": 3.0}, "params.speed_dev", "[0, 1]"),
        ({"ego_length_m": 0.0}, "params.ego_length_m", "[1, 20] m"),
        ({"ego_depart_speed_mps": 45.0, "ego_max_speed_mps": 30.0}, "params.ego_depart_speed_mps", "ego_max_speed_mps"),
        ({"flows": [{**FLOW, "vehicles_per_hour": float("inf")}]}, "params.flows[0].vehicles_per_hour", "vehicles/h"),
        ({"flows": [{**FLOW, "vehicles_per_hour": 1e7}]}, "params.flows[0].vehicles_per_hour", "[1, 10000] vehicles/h"),
        ({"flows": [FLOW, {**FLOW, "depart_speed": 1e6}]}, "params.flows[1].depart_speed", "[0, 50] m/s"),
        ({"flows": [{**FLOW, "depart_lane": 2**70}]}, "params.flows[0].depart_lane", "an integer in [0, 7]"),
        ({"flows": [{**FLOW, "begin_s": -1.0}]}, "params.flows[0].begin_s", "[0, 36000] s"),
        ({"flows": [{**FLOW, "end_s": float("inf")}]}, "params.flows[0].end_s", "[0, 36000] s"),
        ({"random_trips": {"period_s": 1e-9}}, "params.random_trips.period_s", "[0.1, 60] s"),
        ({"random_trips": {"period_s": 1.0, "fringe_factor": float("nan")}}, "params.random_trips.fringe_factor", "[1, 100]"),
        ({"jaywalk_probability": 1.5}, "params.jaywalk_probability", "[0, 1]"),
        ({"pedestrian_flows": [{"from_edge": "ramp", "to_edge": "main_out", "persons_per_hour": 0.0}]},
         "params.pedestrian_flows[0].persons_per_hour", "[1, 10000] persons/h"),
        ({"pedestrian_flows": [{"from_edge": "ramp", "to_edge": "main_out", "persons_per_hour": 9.0,
                                "depart_pos_m": -2.0}]}, "params.pedestrian_flows[0].depart_pos_m", "[0, 10000] m"),
    ],
)
def test_numbers_outside_their_stated_range_name_field_and_range(change, field, allowed):
    with pytest.raises(ScenarioError) as info:
        SumoParams.from_spec(spec_with({**GOOD, **change}))
    assert info.value.field_name == field and info.value.source == "t.toml"
    assert allowed in str(info.value) and "\n" not in str(info.value)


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


@pytest.mark.parametrize(
    "change,field",
    [
        ({"ego_route": ["ramp", "main_out"]}, "params.ego_route[1]"),  # ramp ends at the merge, main_out starts later
        ({"ego_route": ["nowhere"]}, "params.ego_route[0]"),
        ({"ego_depart_lane": 3}, "params.ego_depart_lane"),  # the ramp has one lane
        ({"flows": [{"from_edge": "main_out", "to_edge": "ramp", "vehicles_per_hour": 5.0}]}, "params.flows[0].to_edge"),
        ({"flows": [{"from_edge": "nope", "to_edge": "ramp", "vehicles_per_hour": 5.0}]}, "params.flows[0].from_edge"),
        ({"flows": [{"route": ["main_in", "nope"], "vehicles_per_hour": 5.0}]}, "params.flows[0].route[1]"),
        ({"flows": [{"route": ["main_in"], "vehicles_per_hour": 5.0, "depart_lane": 3}]}, "params.flows[0].depart_lane"),
        ({"network": "urban_grid", "ego_route": ["left1A1", "A1B1", "C1right1"]}, "params.ego_route[2]"),
        ({"network": "urban_grid", "ego_route": ["left1A1", "A1B1"], "ego_depart_lane": 2}, "params.ego_depart_lane"),
        ({"network": "roundabout", "ego_route": ["S_in", "ring_E_N"]}, "params.ego_route[1]"),  # S_in ends at R_S
        ({"network": "roundabout", "ego_route": ["S_in", "S_out"]}, "params.ego_route[1]"),  # a U-turn: none are built
        ({"network": "intersection4", "ego_route": ["W_in", "W_out"]}, "params.ego_route[1]"),  # not in cross.con.xml
        ({"network": "roundabout", "ego_route": ["S_in", "ring_S_E"],
          "flows": [{"from_edge": "N_in", "to_edge": "W_in", "vehicles_per_hour": 5.0}]},
         "params.flows[0].to_edge"),  # only by turning round at W's dead end
        # the urban street: lane 0 is the sidewalk and 1 the bike lane, so its one car lane is 2
        ({"network": "urban_crossing", "ego_route": ["W_Z", "Z_J"], "ego_depart_lane": 3}, "params.ego_depart_lane"),
        ({"network": "urban_crossing", "ego_route": ["W_Z", "Z_J"],
          "pedestrian_flows": [{"from_edge": "W_Z", "to_edge": "nowhere", "persons_per_hour": 5.0}]},
         "params.pedestrian_flows[0].to_edge"),
    ],
)
def test_route_edges_are_checked_at_load_against_the_network_source(change, field, tmp_path, monkeypatch):
    monkeypatch.setenv("SPARSEAD_CACHE_DIR", str(tmp_path / "cache"))
    params = {**GOOD, "flows": [], **change}
    with pytest.raises(ScenarioError) as info:
        SumoParams.from_spec(spec_with(params))
    assert info.value.field_name == field and info.value.source == "t.toml"
    assert not (tmp_path / "cache").exists()  # read from the sources: nothing was built


def test_source_networks_match_the_built_networks():
    """The edges and connections read from each source (netgenerate's grid naming, connection files and
    the build's removal of turnarounds included) are those netconvert builds."""
    import sumolib

    from envs.sumo.netbuild import build_network
    from scenarios.sumo_params import available_networks, source_network

    unread = {"berlin_adlershof", "a10_motorway", "spreewaldring_osm"}  # imports: checked once built
    assert {n for n in available_networks() if source_network(n) is None} == unread
    for network in sorted(set(available_networks()) - unread):
        net = sumolib.net.readNet(str(build_network(network).net_file))
        declared = source_network(network)
        assert set(declared.edges) == {e.getID() for e in net.getEdges()}, network
        for edge in net.getEdges():
            source = declared.edges[edge.getID()]
            assert (source.from_node, source.to_node) == (edge.getFromNode().getID(), edge.getToNode().getID())
            assert source.lanes in (None, edge.getLaneNumber()), edge.getID()
            assert declared.successors[edge.getID()] == {e.getID() for e in edge.getOutgoing()}, edge.getID()


def test_a_sidewalk_is_no_lane_for_the_ego():
    """SUMO's lane 0 of a street with a sidewalk exists (the sources count it), but the ego may not depart
    on it: the backend names the lanes cars may use."""
    from envs.sumo.backend import SumoBackend

    params = {**GOOD, "network": "urban_crossing", "ego_route": ["W_Z", "Z_J"], "flows": [], "ego_depart_lane": 0}
    SumoParams.from_spec(spec_with(params))  # lane 0 exists
    with pytest.raises(ScenarioError) as info:
        SumoBackend(spec_with(params))
    assert info.value.field_name == "params.ego_depart_lane" and "[2]" in str(info.value)


def test_lane_level_problems_are_checked_once_the_network_is_built():
    """What the sources do not tell (the lanes' lengths after the junctions are cut) is the backend's."""
    from envs.sumo.backend import SumoBackend

    params = {**GOOD, "flows": [], "ego_depart_pos_m": 5000.0}
    SumoParams.from_spec(spec_with(params))  # fine at load
    with pytest.raises(ScenarioError) as info:
        SumoBackend(spec_with(params))
    assert info.value.field_name == "params.ego_depart_pos_m"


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
