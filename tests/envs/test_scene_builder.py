"""The scene builder's map clipping: the vectorised `map_in_range` gives, value for value, what clipping
and resampling each element on its own gives, on real maps of both simulators."""

import numpy as np
import pytest
import shapely

from envs.env import ClosedLoopEnv
from envs.geometry import resample_polyline, resample_polylines
from envs.scene import EgoState, TrafficLight
from envs.scene_builder import SceneBuilder


def per_element_clip(builder: SceneBuilder, ego: EgoState, lights: dict) -> tuple[list, list, list, list]:
    """The reference: one GEOS clip per element, its longest part resampled on its own."""
    area = shapely.Point(ego.x_m, ego.y_m).buffer(builder.range_m, quad_segs=16)
    ids, types, points, states = [], [], [], []
    for line in builder.static_map.polylines:
        geom = shapely.LineString(line.points_xy_m)
        if not shapely.intersects(geom, area):
            continue
        parts = [g for g in shapely.get_parts(shapely.intersection(geom, area))
                 if isinstance(g, shapely.LineString) and g.length > 0]
        if not parts:
            continue
        piece = max(parts, key=lambda g: g.length)
        ids.append(line.element_id)
        types.append(int(line.element_type))
        points.append(resample_polyline(np.asarray(piece.coords)[:, :2], builder.points_per_element))
        states.append(int(lights.get(line.element_id, TrafficLight.NONE)))
    return ids, types, points, states


def ego_at(x: float, y: float) -> EgoState:
    return EgoState(x_m=x, y_m=y, yaw_rad=0.0, speed_mps=0.0, acceleration_mps2=0.0, yaw_rate_radps=0.0,
                    length_m=5.0, width_m=2.0)


@pytest.mark.parametrize("scenario", ["roundabout", "intersection", "sumo-grid-light", "sumo-roundabout-light"])
def test_map_in_range_matches_the_per_element_clip(scenario):
    env = ClosedLoopEnv(scenario)
    try:
        env.reset(seed=0)
        static_map, route = env.backend.static_map(), env.backend.route()
        builder = SceneBuilder(static_map, route, perception_range_m=51.2, points_per_element=20)
        points = np.concatenate([p.points_xy_m for p in static_map.polylines])
        lo, hi = points.min(axis=0), points.max(axis=0)
        rng = np.random.default_rng(0)
        # egos all over the map (lines leaving and re-entering the range among them), and one far away
        egos = [ego_at(*rng.uniform(lo, hi)) for _ in range(25)] + [ego_at(*(hi + 500.0))]
        lights = {line.element_id: TrafficLight.RED for line in static_map.polylines[::3]}
        seen = 0
        for ego in egos:
            got = builder.map_in_range(ego, lights)
            ids, types, pts, states = per_element_clip(builder, ego, lights)
            assert got.element_ids == tuple(ids)
            assert np.array_equal(got.points_xy_m, np.array(pts).reshape(len(pts), 20, 2))  # bit for bit
            assert got.traffic_lights.tolist() == states
            assert got.types.tolist() == types
            seen += len(ids)
        assert seen > 0
        assert len(builder.map_in_range(egos[-1], lights).element_ids) == 0  # far from every element
    finally:
        env.close()


def test_resample_polylines_matches_resample_polyline_value_for_value():
    rng = np.random.default_rng(1)
    for trial in range(300):
        e, k, count = int(rng.integers(1, 5)), int(rng.integers(1, 10)), int(rng.integers(2, 21))
        pts = rng.normal(0.0, 30.0, (e, k, 2))
        if trial % 3 == 0:  # repeated points: zero-length segments inside a line
            pts[:, 1::2] = pts[:, ::2][:, : pts[:, 1::2].shape[1]]
        counts = rng.integers(1, k + 1, e)
        out = resample_polylines(pts, counts, count)
        for i in range(e):
            assert np.array_equal(out[i], resample_polyline(pts[i, : counts[i]], count))


def test_resample_polylines_hand_cases():
    # an L of two 1 m legs, 5 samples: every 0.5 m along it; padding beyond the count is ignored
    corner = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [9.0, 9.0]]])
    np.testing.assert_array_equal(resample_polylines(corner, np.array([3]), 5)[0],
                                  [[0, 0], [0.5, 0], [1, 0], [1, 0.5], [1, 1]])
    # a single point, and a line of no length: every sample is the first point
    still = np.array([[[2.0, 3.0], [7.0, 7.0]], [[4.0, 4.0], [4.0, 4.0]]])
    np.testing.assert_array_equal(resample_polylines(still, np.array([1, 2]), 3),
                                  [[[2, 3]] * 3, [[4, 4]] * 3])
    with pytest.raises(ValueError, match="count >= 2"):
        resample_polylines(corner, np.array([3]), 1)
