"""The road's pre-filtered collision and neighbour loops answer as highway-env's all-pairs ones."""

import numpy as np
import pytest
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork

from envs.highway.backend import HighwayBackend
from envs.highway.pruned_road import PrunedRegulatedRoad, PrunedRoad
from scenarios.catalog import get_scenario


def _upstream(backend: HighwayBackend) -> None:
    road = backend.highway_env.road
    road.__class__ = RegulatedRoad if isinstance(road, RegulatedRoad) else Road
    road.network.__class__ = RoadNetwork


def _state(backend: HighwayBackend) -> np.ndarray:
    road = backend.highway_env.road
    return np.array([[*v.position, v.heading, v.speed, float(v.crashed)] for v in road.vehicles + road.objects])


@pytest.mark.parametrize("scenario, seed, acceleration", [("highway-dense", 3, 6.0), ("merge", 1, 3.0),
                                                          ("roundabout", 0, 2.0), ("intersection-dense", 4, 1.0)])
def test_the_road_steps_as_upstreams(scenario, seed, acceleration):
    ours, upstream = HighwayBackend(get_scenario(scenario)), HighwayBackend(get_scenario(scenario))
    ours.reset(seed), upstream.reset(seed)
    assert type(ours.highway_env.road) in (PrunedRoad, PrunedRegulatedRoad)
    _upstream(upstream)
    for tick in range(100):  # 10 s; the ego accelerates into the traffic ahead
        for backend in (ours, upstream):
            backend.set_ego_control(acceleration, 0.0)
            backend.tick()
        a, b = _state(ours), _state(upstream)
        assert a.shape == b.shape, f"tick {tick}"
        np.testing.assert_array_equal(a, b, err_msg=f"tick {tick}")
    if scenario == "highway-dense":  # the run tested the collision handling too
        assert ours.highway_env.unwrapped.vehicle.crashed


@pytest.mark.parametrize("scenario", ["highway-dense", "merge", "roundabout", "intersection-dense"])
def test_every_vehicles_neighbours_on_every_lane_are_upstreams(scenario):
    backend = HighwayBackend(get_scenario(scenario))
    backend.reset(2)
    for _ in range(20):
        backend.tick()
    road = backend.highway_env.road
    lanes = [(a, b, i) for a, to in road.network.graph.items() for b, ls in to.items() for i in range(len(ls))]
    asked = found = 0
    for vehicle in road.vehicles:
        for lane_index in [None, *lanes]:
            ours = road.neighbour_vehicles(vehicle, lane_index)
            assert ours == Road.neighbour_vehicles(road, vehicle, lane_index), (vehicle, lane_index)
            asked += 1
            found += sum(v is not None for v in ours)
    assert asked >= 20 and found > 0


def test_the_neighbour_search_reaches_as_far_as_on_lane_admits():
    # A 4 m wide straight lane from x = 0 to 100 m: `on_lane(margin=1)` admits 3 m across and one vehicle
    # length (5 m) beyond either end; the pre-filter must keep exactly those road users.
    from highway_env.road.lane import StraightLane
    from highway_env.vehicle.kinematics import Vehicle

    network = RoadNetwork()
    network.add_lane("a", "b", StraightLane([0.0, 0.0], [100.0, 0.0], width=4.0))
    for cls in (PrunedRoad, Road):
        road = cls(network=network)
        ego = Vehicle(road, [50.0, 0.0])
        beyond_end = Vehicle(road, [104.9, 0.0])  # 4.9 m past the end: on the lane for on_lane
        too_far = Vehicle(road, [105.1, 0.0])  # 5.1 m past: not
        across = Vehicle(road, [-4.9, 2.9])  # behind the start and 2.9 m across: on it
        road.vehicles = [ego, too_far, beyond_end, across]
        assert road.neighbour_vehicles(ego, ("a", "b", 0)) == (beyond_end, across), cls


def test_the_neighbour_search_reaches_across_a_ring_lane_as_far_as_on_lane_admits():
    # A 4 m wide ring lane of radius 20 m, counter-clockwise from phase 0 to pi: on_lane admits 3 m across.
    from highway_env.road.lane import CircularLane
    from highway_env.vehicle.kinematics import Vehicle

    network = RoadNetwork()
    network.add_lane("a", "b", CircularLane([0.0, 0.0], 20.0, 0.0, np.pi, clockwise=True, width=4.0))
    for cls in (PrunedRoad, Road):
        road = cls(network=network)
        ego = Vehicle(road, [20.0, 0.0])
        outside = Vehicle(road, [0.0, 22.9])  # a quarter round, 2.9 m outside the circle: on the lane
        inside = Vehicle(road, [-17.05 * np.sqrt(0.5), 17.05 * np.sqrt(0.5)])  # farther round, 2.95 m inside
        off = Vehicle(road, [0.0, 23.1])  # 3.1 m outside: not
        road.vehicles = [ego, off, outside, inside]
        assert road.neighbour_vehicles(ego, ("a", "b", 0)) == (outside, None), cls


def test_another_highway_env_release_keeps_upstreams_road(monkeypatch):
    import highway_env

    monkeypatch.setattr(highway_env, "__version__", "1.13.0")  # code the mirrored loops may no longer match
    backend = HighwayBackend(get_scenario("intersection"))
    backend.reset(0)
    assert type(backend.highway_env.road) is RegulatedRoad
    assert type(backend.highway_env.road.network) is RoadNetwork
