"""The lane locator's corner test looks only at segments near the ego: the same answer as testing them all."""

import numpy as np
import pytest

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


def _progress_over_every_segment(points: np.ndarray, progress_m: float, xy: np.ndarray) -> float:
    """The definition: the closest point on any route segment whose projection lies within the window
    [progress - 5 m, progress + 40 m]; the progress unchanged when none does."""
    from envs.geometry import polyline_arclength

    s_knots = polyline_arclength(points)
    best, best_d2 = progress_m, np.inf
    for a, b, s0 in zip(points[:-1], points[1:], s_knots[:-1]):
        ab = b - a
        length = max(float(np.hypot(*ab)), 1e-12)
        t = float(np.clip(((xy - a) * ab).sum() / length**2, 0.0, 1.0))
        s = s0 + t * length
        d2 = float(((a + t * ab - xy) ** 2).sum())
        if progress_m - 5.0 <= s <= progress_m + 40.0 and d2 < best_d2:
            best, best_d2 = s, d2
    return best


def test_the_route_tracker_searches_only_its_window_with_the_answer_of_every_segment():
    from envs.lanes import RouteTracker

    backend = HighwayBackend(get_scenario("roundabout"))  # a route that loops round the ring
    backend.reset(0)
    route = backend.route().points_xy_m
    rng = np.random.default_rng(0)
    tracker = RouteTracker(route, route[0])
    for k in range(400):
        xy = route[min(k // 4, len(route) - 1)] + rng.normal(0.0, 3.0, 2) + (rng.normal(0.0, 30.0, 2) if k % 37 == 0 else 0.0)
        expected = _progress_over_every_segment(route, tracker.progress_m, xy)
        assert tracker.update(xy) == pytest.approx(expected, abs=1e-9)
