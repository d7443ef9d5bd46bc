"""Queues standing at red lights (`params.red_light_queues`), against real libsumo on `intersection4`: their
cars are STATIC agents that stand bumper to bumper from the stop line of a signalised lane and never move;
malformed queues name their field."""

import numpy as np
import pytest
import shapely

from envs.observation import AGENT_FEATURES
from envs.scene import AgentClass
from scenarios.catalog import get_scenario
from scenarios.spec import ScenarioError, ScenarioSpec
from scenarios.sumo_params import SumoParams

pytest.importorskip("gymnasium")


def _lane_line(backend, edge: str, index: int) -> shapely.LineString:
    lane = backend._index.car_lane(edge, index)
    return shapely.LineString(backend._index.lanes[lane].shape_xy_m)


def test_queued_cars_are_static_agents_standing_at_the_stop_line():
    from envs.env import ClosedLoopEnv
    from envs.sumo.demand import QUEUE_MIN_GAP_M, QUEUE_STOP_LINE_GAP_M

    spec = get_scenario("sumo-turn-queue")
    queues = SumoParams.from_spec(spec).red_light_queues
    env = ClosedLoopEnv(spec)
    try:
        obs, _ = env.reset(seed=0)
        backend = env.unwrapped.backend
        first = backend.agents()
        static = first.classes == AgentClass.STATIC
        assert static.sum() == sum(q.vehicles for q in queues)
        boxes = {int(i): box.copy() for i, box in zip(first.ids[static], first.boxes[static])}
        for queue in queues:
            line = _lane_line(backend, queue.edge, queue.lane)
            on_lane = [b for b in boxes.values() if line.distance(shapely.Point(b[0], b[1])) < 1e-6]
            assert len(on_lane) == queue.vehicles
            # front bumpers along the lane: the first 1 m before its end (the stop line), then car length + gap apart
            fronts = sorted((line.project(shapely.Point(b[0], b[1])) + b[3] / 2 for b in on_lane), reverse=True)
            expected = [line.length - QUEUE_STOP_LINE_GAP_M - k * (5.0 + QUEUE_MIN_GAP_M) for k in range(queue.vehicles)]
            np.testing.assert_allclose(fronts, expected, atol=1e-6)
            lane_id = backend._index.car_lane(queue.edge, queue.lane)
            assert lane_id in {link.from_lane for link in backend._index.signalised_links()}
        for _ in range(10):
            obs, *_ = env.step(obs["ego_status"][0] * np.arange(1, 7)[:, None] * np.array([0.5, 0.0], np.float32))
        later = backend.agents()
        for agent_id, cls, box in zip(later.ids, later.classes, later.boxes):
            if int(agent_id) in boxes:
                assert cls == AgentClass.STATIC and np.array_equal(box, boxes[int(agent_id)])  # never moved
        valid = obs["agents_mask"].astype(bool)
        assert (obs["agents"][valid, AGENT_FEATURES.index("class_id")] == int(AgentClass.STATIC)).any()
    finally:
        env.close()


def _spec(**change) -> ScenarioSpec:
    params = {"network": "intersection4", "ego_route": ["W_in", "E_out"], "ego_depart_lane": 1, **change}
    return ScenarioSpec(name="q", family="f", simulator="sumo", duration_s=5.0, params=params, source="t.toml")


@pytest.mark.parametrize(
    "queues,field",
    [
        ({"edge": "W_in", "lane": 2}, "params.red_light_queues"),
        ([{"edge": "W_in", "lane": 2}], "params.red_light_queues[0].vehicles"),
        ([{"edge": "W_in", "lane": 2, "vehicles": 0}], "params.red_light_queues[0].vehicles"),
        ([{"edge": "W_in", "lane": 7, "vehicles": 2}], "params.red_light_queues[0].lane"),
        ([{"edge": "nowhere", "lane": 0, "vehicles": 2}], "params.red_light_queues[0].edge"),
        ([{"edge": "W_in", "lane": 2, "vehicles": 2, "vehicle_class": "tank"}], "params.red_light_queues[0].vehicle_class"),
    ],
)
def test_malformed_red_light_queues_name_the_field(queues, field):
    with pytest.raises(ScenarioError) as info:
        SumoParams.from_spec(_spec(red_light_queues=queues))
    assert info.value.field_name == field


@pytest.mark.parametrize(
    "queues,field,problem",
    [
        ([{"edge": "W_out", "lane": 0, "vehicles": 2}], "params.red_light_queues[0].lane", "traffic light"),
        ([{"edge": "W_in", "lane": 2, "vehicles": 30}], "params.red_light_queues[0].vehicles", "do not fit"),
        ([{"edge": "W_in", "lane": 2, "vehicles": 2}, {"edge": "W_in", "lane": 2, "vehicles": 1}],
         "params.red_light_queues[1].lane", "one per lane"),
    ],
)
def test_queues_are_checked_against_the_network(queues, field, problem):
    from envs.sumo.backend import SumoBackend

    with pytest.raises(ScenarioError) as info:
        SumoBackend(_spec(red_light_queues=queues))
    assert info.value.field_name == field and problem in str(info.value)


def test_traffic_without_tactical_lane_changes_keeps_its_lane():
    from envs.sumo.demand import routes_xml

    default = routes_xml(SumoParams.from_spec(_spec()))
    assert "lcSpeedGain" not in default and "lcKeepRight" not in default
    strategic = routes_xml(SumoParams.from_spec(_spec(traffic_tactical_lane_changes=False)))
    assert strategic.count('lcSpeedGain="0" lcKeepRight="0"') == strategic.count('<vType id="traffic_')
