"""The expert's lane-graph queries pre-filter segments by boxes: they answer as the all-segment sums."""

import numpy as np
import pytest

from envs.env import ClosedLoopEnv
from envs.geometry import wrap_angle
from eval.policies.agent_prediction import RoadMap
from scenarios.catalog import get_scenario


def _road(scenario: str) -> RoadMap:
    env = ClosedLoopEnv(get_scenario(scenario))
    env.reset(seed=0)
    return RoadMap(env.backend.static_map(), 8.0, np.pi / 4)


def _all_segment_distances(road: RoadMap, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, M) distance of every point to every segment and the projection 0..1 (the unfiltered sums)."""
    ab = road._b - road._a
    rel = xy[:, None, :] - road._a[None]
    t = np.clip((rel * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * ab, axis=-1), t


@pytest.mark.parametrize("scenario", ["highway-dense", "roundabout", "intersection-dense", "sumo-grid-dense"])
def test_nearest_segments_are_the_all_segment_argmin(scenario):
    road = _road(scenario)
    rng = np.random.default_rng(0)
    # points on the lanes (a little off them) and anywhere around the map
    on = road._a[rng.integers(0, len(road._a), 300)] + rng.normal(0.0, 1.5, (300, 2))
    lo, hi = road._a.min(0) - 20.0, road._a.max(0) + 20.0
    xy = np.concatenate([on, rng.uniform(lo, hi, (200, 2))])
    yaw = np.concatenate([road.heading[rng.integers(0, len(road._a), 300)] + rng.normal(0, 0.3, 300),
                          rng.uniform(-np.pi, np.pi, 200)])
    nearest, found, t = road.nearest_segments(xy, yaw, 2.0, np.deg2rad(30.0))
    distance, t_all = _all_segment_distances(road, xy)
    aligned = np.abs(wrap_angle(yaw[:, None] - road.heading[None])) < np.deg2rad(30.0)
    distance = np.where(aligned & (distance <= 2.0), distance, np.inf)
    expected = np.argmin(distance, axis=1)
    expected_found = np.isfinite(distance[np.arange(len(xy)), expected])
    np.testing.assert_array_equal(found, expected_found)
    np.testing.assert_array_equal(nearest[found], expected[found])
    np.testing.assert_array_equal(t[found], t_all[np.flatnonzero(found), expected[found]])
    assert 50 < found.sum() < len(xy)  # both kinds of answer were tested


@pytest.mark.parametrize("scenario", ["highway-dense", "intersection-dense", "sumo-grid-dense"])
def test_segments_near_holds_every_segment_within_reach(scenario):
    road = _road(scenario)
    rng = np.random.default_rng(1)
    for _ in range(20):
        start = road._a[rng.integers(0, len(road._a))]
        path = start + np.cumsum(rng.normal(0.0, 3.0, (25, 2)), axis=0)
        near = set(road._segments_near(path, 4.0).tolist())
        distance, _ = _all_segment_distances(road, path)
        within = set(np.flatnonzero((distance <= 4.0).any(axis=0)).tolist())
        assert within <= near and len(near) < len(road._a)
