"""The lane locator's corner test looks only at segments near the ego: the same answer as testing them all."""

import numpy as np

from envs.geometry import box_corners, wrap_angle
from envs.highway.backend import HighwayBackend
from envs.lanes import LANE_HEADING_TOLERANCE_RAD, LaneLocator
from scenarios.catalog import get_scenario


def _multiple_lanes_over_every_segment(locator: LaneLocator, box: np.ndarray) -> bool:
    """The definition: lanes (aligned with the ego) holding a corner, two of them on one road."""
    inside, _, _ = locator._inside(box_corners(box))
    aligned = np.abs(wrap_angle(locator._heading - box[2])) <= LANE_HEADING_TOLERANCE_RAD
    roads = [locator._roads[k] for k in np.unique(locator._lane[inside.any(axis=0) & aligned])]
    return len(roads) != len(set(roads))


def _locator_and_boxes(backend, count: int, spread_m: float, seed: int, first_length_m: float | None = None):
    """The lane locator of `backend`'s map after a reset, and `count` seeded ego boxes scattered `spread_m`
    around points of its centerlines (the first `first_length_m` long, when given)."""
    backend.reset(0)
    locator = LaneLocator(backend.static_map())
    points = np.concatenate([c.points_xy_m for c in backend.static_map().centerlines()])
    rng = np.random.default_rng(seed)
    boxes = []
    for k in range(count):
        p = points[rng.integers(len(points))] + rng.normal(0.0, spread_m, 2)
        length = first_length_m if k == 0 and first_length_m is not None else rng.uniform(3.0, 6.0)
        boxes.append(np.array([p[0], p[1], rng.uniform(-np.pi, np.pi), length, rng.uniform(1.6, 2.6)]))
    return locator, boxes


def test_the_preselected_segments_give_the_answer_of_all_segments():
    # curved lanes, junctions, many roads
    locator, boxes = _locator_and_boxes(HighwayBackend(get_scenario("roundabout")), 1500, 2.0, seed=0)
    seen = 0
    for box in boxes:
        expected = _multiple_lanes_over_every_segment(locator, box)
        assert locator.query(box).in_multiple_lanes == expected
        seen += expected
    assert 0 < seen < 1500  # both answers occur


def _same(a, b) -> bool:
    return (a.in_multiple_lanes == b.in_multiple_lanes
            and np.array_equal([a.heading_rad, a.speed_limit_mps], [b.heading_rad, b.speed_limit_mps], equal_nan=True))


def test_the_grid_gives_the_answer_of_every_segment_on_both_simulators():
    from envs.sumo.backend import SumoBackend

    for backend in (HighwayBackend(get_scenario("intersection")), SumoBackend(get_scenario("sumo-grid-light"))):
        try:
            # boxes on lanes and between them, near cell borders, and one too long for the grid
            locator, boxes = _locator_and_boxes(backend, 800, 3.0, seed=1, first_length_m=9.0)
            found = 0
            for k, box in enumerate(boxes):
                got, every = locator.query(box), locator.query_every_segment(box)
                assert _same(got, every), (k, box, got, every)
                found += np.isfinite(got.heading_rad)
            assert 0 < found < 800  # on a lane and off every lane both occur
        finally:
            backend.close()
