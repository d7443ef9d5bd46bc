"""The bird's-eye-view renderer: boxes, lines and areas where they belong, to the pixel, and env.render()."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import shapely

import envs  # noqa: F401  (registers the environments)
from envs.env import ClosedLoopEnv
from envs.render import RASTER_CHANNELS, BevRenderer, RasterConfig, ego_to_pixel
from envs.scene import (
    HISTORY_FRAMES,
    AgentClass,
    AgentsInRange,
    AgentsSnapshot,
    Command,
    EgoState,
    MapElementsInRange,
    MapElementType,
    MapPolyline,
    Route,
    SceneFrame,
    StaticMap,
    TrafficLight,
)

# 8 x 8 pixels of 1 m: pixel (r, c) has its centre at ego-frame x = 3.5 - r, y = 3.5 - c.
SMALL = RasterConfig(range_m=4.0, resolution_m_per_px=1.0)
EGO_XY, EGO_YAW = np.array([10.0, 20.0]), math.pi / 2  # heading north: ego x = world +y, ego y = world -x


def world(x_ego: float, y_ego: float) -> tuple[float, float]:
    """Ego-frame point -> world, for the ego above."""
    return EGO_XY[0] - y_ego, EGO_XY[1] + x_ego


def scene(boxes=(), classes=(), lines=(), line_types=(), lights=()) -> SceneFrame:
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    n = len(boxes)
    agents = AgentsInRange(np.arange(n), np.asarray(classes, dtype=np.int64).reshape(n), boxes, np.zeros((n, 2)),
                           np.zeros((n, HISTORY_FRAMES, 5)), np.zeros((n, HISTORY_FRAMES), bool))
    pts = np.asarray(lines, dtype=np.float64).reshape(len(line_types), -1, 2) if len(line_types) else np.zeros((0, 2, 2))
    elements = MapElementsInRange(np.asarray(line_types, dtype=np.int64), pts, tuple(str(i) for i in range(len(pts))),
                                  np.asarray(lights or [0] * len(pts), dtype=np.int64))
    ego = EgoState(EGO_XY[0], EGO_XY[1], EGO_YAW, 5.0, 0.0, 0.0, 4.5, 1.9)
    return SceneFrame(0.0, ego, np.zeros((HISTORY_FRAMES, 5)), np.zeros(HISTORY_FRAMES), np.zeros(HISTORY_FRAMES, bool),
                      agents, elements, Route(np.zeros((2, 2)), 0.0), 0.0, Command.STRAIGHT, 13.9, 51.2,
                      AgentsSnapshot.empty())


def channel(raster: np.ndarray, name: str) -> np.ndarray:
    return raster[RASTER_CHANNELS.index(name)]


def test_the_default_raster_is_128_pixels_of_0_8_m_and_the_ego_sits_at_its_centre():
    assert RasterConfig().size_px == 128
    np.testing.assert_allclose(ego_to_pixel(np.zeros(2), RasterConfig()), [64.0, 64.0])
    with pytest.raises(ValueError, match="whole number of pixels"):
        RasterConfig(range_m=10.0, resolution_m_per_px=3.0)


def test_a_box_fills_exactly_the_pixels_whose_centres_it_holds():
    # ego frame: x in [1, 3], y in [-2, 0] -> centres x = 2.5, 1.5 (rows 1, 2) and y = -0.5, -1.5 (columns 4, 5)
    x, y = world(2.0, -1.0)
    raster = BevRenderer(None, SMALL).raster(scene([[x, y, EGO_YAW, 2.0, 2.0]], [AgentClass.VEHICLE]))
    expected = np.zeros((8, 8), bool)
    expected[1:3, 4:6] = True
    np.testing.assert_array_equal(channel(raster, "vehicle") > 0, expected)
    np.testing.assert_array_equal(channel(raster, "vehicle_heading")[expected], 128)  # aligned with the ego
    assert not channel(raster, "other_agents").any()


def test_a_box_a_centimetre_short_of_a_pixel_centre_leaves_it_empty():
    # x in [1.51, 2.49] holds no row centre (2.5 and 1.5 are 1 cm outside); widened by 2 cm it holds both
    x, y = world(2.0, -1.0)
    short = BevRenderer(None, SMALL).raster(scene([[x, y, EGO_YAW, 0.98, 2.0]], [AgentClass.VEHICLE]))
    assert not channel(short, "vehicle").any()
    wide = BevRenderer(None, SMALL).raster(scene([[x, y, EGO_YAW, 1.02, 2.0]], [AgentClass.VEHICLE]))
    assert (channel(wide, "vehicle") > 0).sum() == 4


def test_a_rotated_box_and_its_heading():
    # A pedestrian-class square turned 45 degrees, centred on the pixel centre x = 0.5, y = 0.5 (row 3,
    # column 3): half-diagonal 0.99 m reaches no neighbouring centre (1 m away along an axis), so one pixel.
    x, y = world(0.5, 0.5)
    raster = BevRenderer(None, SMALL).raster(scene([[x, y, EGO_YAW + math.pi / 4, 1.4, 1.4]], [AgentClass.PEDESTRIAN]))
    assert np.argwhere(channel(raster, "other_agents")).tolist() == [[3, 3]]
    # a vehicle facing the ego (yaw + pi relative): the heading channel holds 1 + round(0 / (2 pi) * 254) = 1
    raster = BevRenderer(None, SMALL).raster(scene([[x, y, EGO_YAW + math.pi, 2.0, 2.0]], [AgentClass.VEHICLE]))
    assert set(channel(raster, "vehicle_heading")[channel(raster, "vehicle") > 0]) == {1}


def test_map_lines_land_in_their_class_channel_and_a_red_light_in_the_light_channel():
    # a centreline straight ahead at y = 0.5 (column 3), a divider at y = -2.5 (column 6)
    centre = [world(-3.5, 0.5), world(3.5, 0.5)]
    divider = [world(-3.5, -2.5), world(3.5, -2.5)]
    raster = BevRenderer(None, SMALL).raster(
        scene(lines=[centre, divider], line_types=[MapElementType.CENTERLINE, MapElementType.DIVIDER],
              lights=[TrafficLight.RED, TrafficLight.NONE]))
    assert set(np.nonzero(channel(raster, "centerline"))[1]) == {3}
    assert set(np.nonzero(channel(raster, "divider"))[1]) == {6}
    assert set(np.unique(channel(raster, "traffic_light"))) == {0, 255}
    assert set(np.nonzero(channel(raster, "traffic_light"))[1]) == {3}
    assert not channel(raster, "boundary").any() and not channel(raster, "crossing").any()


def test_the_drivable_area_is_the_pixels_whose_centres_lie_in_it():
    # the world square x in [9, 11], y in [18, 24] = ego frame x in [-2, 4], y in [-1, 1]: rows 0..5, columns 3..4
    area = shapely.box(9.0, 18.0, 11.0, 24.0)
    raster = BevRenderer(StaticMap((MapPolyline(MapElementType.CENTERLINE, np.zeros((2, 2)), "x"),), area), SMALL).raster(scene())
    expected = np.zeros((8, 8), bool)
    expected[0:6, 3:5] = True
    np.testing.assert_array_equal(channel(raster, "drivable_area") > 0, expected)


def test_a_pedestrian_narrower_than_a_pixel_is_marked_in_the_colour_picture_only():
    from envs.render import VRU_MARKER_COLOURS

    # a 0.4 m pedestrian at ego x = 2.0, y = -1.0: a pixel corner, so no pixel centre lies in its box
    x, y = world(2.0, -1.0)
    walker = scene([[x, y, EGO_YAW, 0.4, 0.4]], [AgentClass.PEDESTRIAN])
    renderer = BevRenderer(None, SMALL)
    assert not channel(renderer.raster(walker), "other_agents").any()  # the raster stays exact
    picture = renderer.rgb(walker, scale=4)
    column, row = ego_to_pixel(np.array([2.0, -1.0]), SMALL) * 4  # the corner (column 20, row 8) at scale 4
    np.testing.assert_array_equal(picture[int(row), int(column)], VRU_MARKER_COLOURS[AgentClass.PEDESTRIAN])
    cyclist = renderer.rgb(scene([[x, y, EGO_YAW, 0.4, 0.4]], [AgentClass.CYCLIST]), scale=4)
    np.testing.assert_array_equal(cyclist[int(row), int(column)], VRU_MARKER_COLOURS[AgentClass.CYCLIST])
    vehicle = renderer.rgb(scene([[x, y, EGO_YAW, 0.4, 0.4]], [AgentClass.VEHICLE]), scale=4)
    assert not (vehicle == VRU_MARKER_COLOURS[AgentClass.PEDESTRIAN]).all(-1).any()


def test_an_empty_scene_renders_blank():
    raster = BevRenderer(None, SMALL).raster(scene())
    assert raster.shape == (len(RASTER_CHANNELS), 8, 8) and raster.dtype == np.uint8 and not raster.any()


@pytest.mark.parametrize("scenario", ["highway", "sumo-merge-light"])
def test_env_render_follows_the_gymnasium_api(scenario):
    env = gym.make("sparsead/Highway-v0", scenario=scenario, render_mode="rgb_array")
    assert "rgb_array" in env.metadata["render_modes"] and env.metadata["render_fps"] == 2
    obs, _ = env.reset(seed=0)
    t = 0.5 * np.arange(1, 7)
    obs, *_ = env.step(np.stack([float(obs["ego_status"][0]) * t, np.zeros(6)], axis=1))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] == frame.shape[1]
    centre = frame[frame.shape[0] // 2, frame.shape[1] // 2]
    np.testing.assert_array_equal(centre, [60, 220, 120])  # the ego is drawn at the centre
    env.close()
    quiet = gym.make("sparsead/Highway-v0", scenario="highway")
    quiet.reset(seed=0)
    assert quiet.render() is None  # no render mode: Gymnasium's warning, no picture
    with pytest.raises(ValueError, match="render_mode"):  # (gym.make wraps "human" around rgb_array itself)
        ClosedLoopEnv("highway", render_mode="depth_array")


def test_the_bev_raster_observation_key_is_there_only_when_asked_for():
    from envs.env import EnvConfig
    from envs.observation import ObservationConfig

    plain = ClosedLoopEnv("highway")
    assert "bev_raster" not in plain.reset(seed=0)[0] and "bev_raster" not in plain.observation_space.spaces
    env = ClosedLoopEnv("highway", EnvConfig(observation=ObservationConfig(bev_raster=True)))
    obs, _ = env.reset(seed=0)
    raster = obs["bev_raster"]
    assert raster.shape == (len(RASTER_CHANNELS), 128, 128) and raster.dtype == np.uint8
    assert env.observation_space.contains(obs)
    np.testing.assert_array_equal(raster, BevRenderer(env.backend.static_map()).raster(env.scene))
    vehicles = channel(raster, "vehicle") > 0
    assert vehicles.any() and channel(raster, "drivable_area")[vehicles].all()  # highway traffic is on the road


def test_visibility_leaves_out_what_a_vehicle_hides_and_nothing_else():
    # ahead: A at x = 10 (silhouette corners (8, +-1): a wedge of +-0.124 rad beyond x = 8) hides B at x = 25
    # (+-1 m wide, inside the wedge's +-3.1 m there); C at x = 25, y = 10 is beside the wedge and stays
    config = RasterConfig(range_m=32.0, resolution_m_per_px=1.0, visibility=True)
    a, b, c = world(10.0, 0.0), world(25.0, 0.0), world(25.0, 10.0)
    frame = scene([[*a, EGO_YAW, 4.0, 2.0], [*b, EGO_YAW, 4.0, 2.0], [*c, EGO_YAW, 4.0, 2.0]], [AgentClass.VEHICLE] * 3,
                  lines=[[world(-30.0, 0.0), world(30.0, 0.0)]], line_types=[MapElementType.CENTERLINE])
    seen = BevRenderer(None, config).raster(frame)
    full = BevRenderer(None, RasterConfig(range_m=32.0, resolution_m_per_px=1.0)).raster(frame)
    x_of_row = 32.0 - (np.arange(64) + 0.5)
    rows = lambda img: set(x_of_row[np.nonzero(img)[0]])  # noqa: E731  (ego-frame x of the lit pixels)
    assert rows(channel(full, "vehicle")) == set(np.arange(8.5, 12.0)) | set(np.arange(23.5, 27.0))
    lit = channel(seen, "vehicle") > 0
    assert set(x_of_row[np.nonzero(lit)[0]]) == set(np.arange(8.5, 12.0)) | set(np.arange(23.5, 27.0))  # A and C
    assert not lit[:, 32 - 1 : 32 + 1][x_of_row > 20].any()  # B is gone
    assert lit[:, 32 - 10 - 1 : 32 - 10 + 1].any()  # C stands where it was (y = +10: column 21 or 22)
    line = channel(seen, "centerline") > 0  # the centreline along y = 0: hidden beyond A, seen before and behind
    assert line[x_of_row < 7.5].any() and not line[(x_of_row > 12.5)].any()
    hidden = BevRenderer(None, config).occluded(frame)
    assert not hidden[x_of_row < 8.0].any()  # nothing between the ego and A, nor behind the ego


def test_the_shadows_are_the_pixels_whose_line_of_sight_crosses_a_box():
    # against the definition, pixel by pixel: the segment from the ego's centre to the pixel centre meets a
    # box that does not hold the pixel (shapely), on random scenes of boxes around the ego
    from envs.geometry import box_corners

    config = RasterConfig(range_m=16.0, resolution_m_per_px=1.0, visibility=True)
    renderer = BevRenderer(None, config)
    xs = 16.0 - (np.arange(32) + 0.5)
    px, py = np.meshgrid(xs, xs, indexing="ij")
    sight = shapely.linestrings(np.stack([np.zeros_like(px), np.zeros_like(py), px, py], -1).reshape(-1, 2, 2))
    centres = shapely.points(px.ravel(), py.ravel())
    rng = np.random.default_rng(0)
    for _ in range(10):
        n = int(rng.integers(1, 7))
        radius, bearing = rng.uniform(4.0, 15.0, n), rng.uniform(-math.pi, math.pi, n)
        local = np.column_stack([radius * np.cos(bearing), radius * np.sin(bearing), rng.uniform(-math.pi, math.pi, n),
                                 rng.uniform(2.0, 6.0, n), rng.uniform(1.0, 2.5, n)])
        expected = np.zeros(32 * 32, dtype=bool)
        for quad in box_corners(local):
            box = shapely.Polygon(quad)
            expected |= shapely.intersects(sight, box) & ~shapely.covers(box, centres)
        world_boxes = [[*world(x, y), EGO_YAW + yaw, length, width] for x, y, yaw, length, width in local]
        got = renderer.occluded(scene(world_boxes, [AgentClass.VEHICLE] * n))
        np.testing.assert_array_equal(got.ravel(), expected)
