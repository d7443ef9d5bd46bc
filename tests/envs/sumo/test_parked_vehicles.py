"""Cars parked at the kerb (`params.parked_vehicles`), against real libsumo on `kerb_street`: they are
STATIC agents that never move, beside the ego's lane and off its drivable area."""

import numpy as np
import pytest
import shapely

from envs.observation import AGENT_FEATURES
from envs.scene import AgentClass
from scenarios.catalog import get_scenario
from scenarios.spec import ScenarioError, ScenarioSpec
from scenarios.sumo_params import SumoParams

pytest.importorskip("gymnasium")


def test_parked_cars_are_static_agents_that_never_move():
    from envs.env import ClosedLoopEnv

    spec = get_scenario("sumo-parked-zebra")
    wanted = SumoParams.from_spec(spec).parked_vehicles
    env = ClosedLoopEnv(spec)
    try:
        obs, _ = env.reset(seed=0)
        backend = env.unwrapped.backend
        first = backend.agents()
        static = first.classes == AgentClass.STATIC
        assert static.sum() == len(wanted)
        ids = {int(i): box.copy() for i, box in zip(first.ids[static], first.boxes[static])}
        sizes = sorted((round(b[3], 2), round(b[4], 2)) for b in ids.values())
        assert sizes.count((6.5, 2.16)) == 1 and sizes.count((5.0, 1.8)) == len(wanted) - 1  # the van, the cars
        drivable = backend.static_map().drivable_area
        for box in ids.values():  # at the kerb: their centres off the drivable area, on the parking lane
            assert not drivable.contains(shapely.Point(box[0], box[1]))
            assert abs(abs(box[1]) - 4.3) < 1e-6  # 2 m sidewalk + half the 2.2 m parking lane from the edge
        for _ in range(10):
            obs, *_ = env.step(np.zeros((6, 2), np.float32) + obs["ego_status"][0] * np.arange(1, 7)[:, None] * [0.5, 0.0])
        later = backend.agents()
        for agent_id, cls, box in zip(later.ids, later.classes, later.boxes):
            if int(agent_id) in ids:
                assert cls == AgentClass.STATIC and np.array_equal(box, ids[int(agent_id)])  # never moved
        # the observation carries them as STATIC (class_id 3)
        valid = obs["agents_mask"].astype(bool)
        assert (obs["agents"][valid, AGENT_FEATURES.index("class_id")] == int(AgentClass.STATIC)).any()
    finally:
        env.close()


@pytest.mark.parametrize(
    "change,field",
    [
        ({"parked_vehicles": {"edge": "W_Z"}}, "params.parked_vehicles"),
        ({"parked_vehicles": [{"edge": "W_Z"}]}, "params.parked_vehicles[0].pos_m"),
        ({"parked_vehicles": [{"edge": "nowhere", "pos_m": 10.0}]}, "params.parked_vehicles[0].edge"),
        ({"parked_vehicles": [{"edge": "W_Z", "pos_m": 10.0, "vehicle_class": "tank"}]},
         "params.parked_vehicles[0].vehicle_class"),
        ({"parked_vehicles": [{"edge": "W_Z", "pos_m": 10.0, "lane": 5}]}, "params.parked_vehicles[0].lane"),
    ],
)
def test_malformed_parked_vehicles_name_the_field(change, field):
    params = {"network": "kerb_street", "ego_route": ["W_Z", "Z_E"], "ego_depart_lane": 2, **change}
    with pytest.raises(ScenarioError) as info:
        SumoParams.from_spec(ScenarioSpec(name="p", family="f", simulator="sumo", duration_s=5.0, params=params,
                                          source="t.toml"))
    assert info.value.field_name == field
