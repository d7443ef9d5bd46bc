"""A scenario's `ego_starts`: each seed draws its own route and start (the real maps' families), against
real libsumo on the four-way intersection."""

import pytest

from envs.sumo.backend import SumoBackend
from scenarios.spec import ScenarioError, ScenarioSpec
from scenarios.sumo_params import SumoParams

STARTS = [
    {"route": ["W_in", "N_out"], "depart_lane": 2, "depart_pos_m": 100.0, "depart_speed_mps": 8.0},
    {"route": ["S_in", "E_out"], "depart_lane": 0, "depart_pos_m": 120.0},
    {"route": ["E_in", "W_out"], "depart_lane": 1, "depart_pos_m": 90.0, "depart_speed_mps": 5.0},
]


def spec(**params) -> ScenarioSpec:
    base = {"network": "intersection4", "warmup_s": 5.0, "ego_starts": STARTS}
    return ScenarioSpec(name="starts", family="sumo-intersection", simulator="sumo", duration_s=10.0,
                        params={**base, **params}, source="t.toml")


def test_each_seed_draws_its_start_and_the_backend_drives_it():
    params = SumoParams.from_spec(spec())
    drawn = [params.start_index(seed) for seed in range(30)]
    assert drawn == [params.start_index(seed) for seed in range(30)]  # the seed decides
    assert set(drawn) == {0, 1, 2}
    b = SumoBackend(spec())
    try:
        for seed in range(6):
            b.reset(seed)
            k = params.start_index(seed)
            start = params.starts()[k]
            assert b.scenario_parameters() == {"ego_start": k, "ego_route": list(start.route)}
            assert b.ego_lane_id == f"{start.route[0]}_{start.depart_lane}"
            assert b.ego_state().speed_mps == pytest.approx(start.depart_speed_mps, abs=0.5)
            # the route the env follows is this start's: it leaves on the start's last edge
            last = b._index.lanes[b.route_lanes()[-1]].edge_id
            assert last == start.route[-1]
    finally:
        b.close()


def test_one_start_records_nothing_and_matches_ego_route():
    single = {"network": "intersection4", "ego_route": ["W_in", "N_out"], "ego_depart_lane": 2,
              "ego_depart_pos_m": 100.0}
    params = SumoParams.from_spec(ScenarioSpec(name="one", family="f", simulator="sumo", duration_s=5.0,
                                               params=single, source="t.toml"))
    assert len(params.starts()) == 1 and params.start_index(12345) == 0
    assert params.starts()[0].route == ("W_in", "N_out") and params.starts()[0].depart_lane == 2


@pytest.mark.parametrize(
    "change,field",
    [
        ({"ego_route": ["W_in", "N_out"]}, "params.ego_route"),  # both ways of giving the start
        ({"ego_starts": []}, "params.ego_starts"),
        ({"ego_starts": [{"depart_lane": 0}]}, "params.ego_starts[0].route"),
        ({"ego_starts": [STARTS[0], {"route": ["W_in", "S_out"], "depart_lane": 9}]}, "params.ego_starts[1].depart_lane"),
        ({"ego_starts": [{"route": ["W_in", "W_out"]}]}, "params.ego_starts[0].route[1]"),  # no U-turn
        ({"ego_starts": [{"route": ["W_in", "N_out"], "speed": 3.0}]}, "params.ego_starts[0].speed"),
        ({"ego_starts": [{"route": ["W_in", "N_out"], "depart_speed_mps": 45.0}], "ego_max_speed_mps": 30.0},
         "params.ego_starts[0].depart_speed_mps"),
    ],
)
def test_malformed_starts_name_the_field(change, field):
    with pytest.raises(ScenarioError) as info:
        SumoParams.from_spec(spec(**change))
    assert info.value.field_name == field


def test_a_start_the_built_network_refuses_names_its_field():
    bad = [STARTS[0], {"route": ["S_in", "E_out"], "depart_pos_m": 5000.0}]
    with pytest.raises(ScenarioError) as info:
        SumoBackend(spec(ego_starts=bad))
    assert info.value.field_name == "params.ego_starts[1].depart_pos_m"


def test_no_start_at_all():
    with pytest.raises(ScenarioError) as info:
        SumoParams.from_spec(ScenarioSpec(name="x", family="f", simulator="sumo", duration_s=5.0,
                                          params={"network": "intersection4"}, source="t.toml"))
    assert info.value.field_name == "params.ego_route" and "ego_starts" in str(info.value)
