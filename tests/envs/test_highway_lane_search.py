"""The bounded closest-lane search answers as highway-env's full search, on every layout's lanes."""

import numpy as np
import pytest
from highway_env.road.lane import CircularLane, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from envs.highway.backend import HighwayBackend
from envs.highway.lane_search import BoundedLaneSearch
from scenarios.catalog import get_scenario


@pytest.mark.parametrize("scenario", ["highway-dense", "merge", "roundabout", "intersection-dense"])
def test_the_closest_lane_is_upstreams_everywhere_on_the_map(scenario):
    backend = HighwayBackend(get_scenario(scenario))
    backend.reset(0)
    network = backend.highway_env.road.network
    assert type(network) is BoundedLaneSearch
    lanes = [lane for to_dict in network.graph.values() for lane_list in to_dict.values() for lane in lane_list]
    # points on and beside every lane (where vehicles are, and the ties between lanes that meet), and
    # points anywhere around the map
    rng = np.random.default_rng(1)
    points = []
    for lane in lanes:
        for s in np.linspace(-5.0, lane.length + 5.0, 9):
            for lateral in (0.0, 1.0, -2.5, 6.0):
                points.append(lane.position(s, lateral))
    boxes = np.array([p for p in points])
    lo, hi = boxes.min(0) - 30.0, boxes.max(0) + 30.0
    points += list(rng.uniform(lo, hi, size=(300, 2)))
    headings = [None, *rng.uniform(-np.pi, np.pi, size=3)]
    kinds = {type(lane) for lane in lanes}
    asked = 0
    for point in points:
        for heading in headings:
            ours = network.get_closest_lane_index(point, heading)
            assert ours == RoadNetwork.get_closest_lane_index(network, point, heading), (point, heading)
            asked += 1
    assert asked > 1000 and kinds & {StraightLane, CircularLane, SineLane}


def test_a_lane_added_later_is_searched():
    network = BoundedLaneSearch()
    network.add_lane("a", "b", StraightLane([0.0, 0.0], [100.0, 0.0]))
    assert network.get_closest_lane_index(np.array([50.0, 30.0])) == ("a", "b", 0)
    network.add_lane("c", "d", StraightLane([0.0, 40.0], [100.0, 40.0]))  # the table is rebuilt
    assert network.get_closest_lane_index(np.array([50.0, 30.0])) == ("c", "d", 0)


def test_the_merge_steps_as_with_upstreams_lane_search():
    ours, upstream = HighwayBackend(get_scenario("merge")), HighwayBackend(get_scenario("merge"))
    ours.reset(2), upstream.reset(2)
    upstream.highway_env.road.network.__class__ = RoadNetwork  # the search as highway-env ships it
    for tick in range(150):  # 15 s: the ramp's traffic merges in beside the ego
        for backend in (ours, upstream):
            backend.set_ego_control(0.3, 0.02 if tick < 20 else 0.0)
            backend.tick()
        a, b = ours.agents(), upstream.agents()
        np.testing.assert_array_equal(a.boxes, b.boxes, err_msg=f"tick {tick}")
        np.testing.assert_array_equal(ours.ego_state().box, upstream.ego_state().box, err_msg=f"tick {tick}")
