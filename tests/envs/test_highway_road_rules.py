"""The intersection's road rules, each vehicle predicted once per enforcement, decide as upstream's."""

import numpy as np
from highway_env.road.regulation import RegulatedRoad

from envs.highway import road_rules
from envs.highway.backend import HighwayBackend
from envs.highway.road_rules import RoadRulesPredictingOnce, _kinematic_prediction_sharing_the_road
from scenarios.catalog import get_scenario


def _state(backend: HighwayBackend) -> np.ndarray:
    road = backend.highway_env.road
    return np.array([[*v.position, v.heading, v.speed, getattr(v, "target_speed", np.nan),
                      float(getattr(v, "is_yielding", False))] for v in road.vehicles])


def test_the_intersection_steps_as_with_upstreams_road_rules():
    ours, upstream = HighwayBackend(get_scenario("intersection-dense")), HighwayBackend(get_scenario("intersection-dense"))
    ours.reset(4), upstream.reset(4)
    assert isinstance(ours.highway_env.road, RoadRulesPredictingOnce)
    upstream.highway_env.road.__class__ = RegulatedRoad  # the rules as highway-env ships them
    yielded = 0
    for tick in range(120):  # 12 s: the ego drives into the junction while traffic crosses and spawns
        for backend in (ours, upstream):
            backend.set_ego_control(0.5 if tick < 40 else 0.0, 0.0)
            backend.tick()
        a, b = _state(ours), _state(upstream)
        assert a.shape == b.shape, f"tick {tick}: {len(a)} vehicles against upstream's {len(b)}"
        np.testing.assert_array_equal(a, b, err_msg=f"tick {tick}")
        yielded += int(a[:, 5].sum())
    assert yielded > 0  # the rules did make vehicles yield, so the comparison tested their decisions


def test_each_vehicle_is_predicted_once_per_enforcement(monkeypatch):
    backend = HighwayBackend(get_scenario("intersection-dense"))
    backend.reset(4)
    road = backend.highway_env.road
    for _ in range(30):
        backend.tick()
    calls: list[int] = []
    for v in road.vehicles:  # count each vehicle's predictions through one enforcement
        def counted(times, v=v, predict=v.predict_trajectory_constant_speed):
            calls.append(id(v))
            return predict(times)
        v.predict_trajectory_constant_speed = counted

    def ego_counted(vehicle, times):
        calls.append(id(vehicle))
        return _kinematic_prediction_sharing_the_road(vehicle, times)
    monkeypatch.setattr(road_rules, "_kinematic_prediction_sharing_the_road", ego_counted)
    road.enforce_road_rules()
    assert len(road.vehicles) >= 3
    assert backend.highway_env.unwrapped.vehicle in road.vehicles
    assert sorted(calls) == sorted(id(v) for v in road.vehicles)  # N predictions, not N(N-1)
    # Outside an enforcement the test is upstream's, predicting afresh.
    a, b = road.vehicles[:2]
    assert road.is_conflict_possible(a, b) == RegulatedRoad.is_conflict_possible(a, b)


def test_the_egos_prediction_sharing_the_road_is_upstreams():
    backend = HighwayBackend(get_scenario("intersection-dense"))
    backend.reset(4)
    backend.set_ego_control(0.3, 0.05)  # a steering ego: the constant-steering prediction turns
    for _ in range(15):
        backend.tick()
    ego, road = backend.highway_env.unwrapped.vehicle, backend.highway_env.road
    times = np.arange(0.25, 3, 0.25)
    vehicles_before = list(road.vehicles)
    positions, headings = _kinematic_prediction_sharing_the_road(ego, times)
    upstream_positions, upstream_headings = ego.predict_trajectory_constant_speed(times)
    np.testing.assert_array_equal(np.array(positions), np.array(upstream_positions))
    assert headings == upstream_headings and headings[-1] != headings[0]
    assert road.vehicles == vehicles_before and ego.action == {"acceleration": 0.3, "steering": -0.05}
