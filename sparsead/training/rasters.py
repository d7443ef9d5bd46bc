"""The `bev_raster` of stored training frames, rendered on the fly (shards store no rasters: they are large).

`FrameRasterizer` draws a frame with `envs.render.BevRenderer` from what its shard holds: the observation's
agents and map elements (with their traffic lights), moved into the world frame at the frame's ego pose
(from the episode log), over the scenario's drivable area (its static map). That is what the env draws in
closed loop, with one difference: the observation keeps the `ObservationConfig.max_agents` nearest agents
and `max_map_elements` elements, while the env's raster draws every agent and element in range.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from envs.geometry import ego_to_world
from envs.render import BevRenderer, RasterConfig
from envs.scene import (
    HISTORY_FRAMES,
    AgentsInRange,
    AgentsSnapshot,
    Command,
    EgoState,
    MapElementsInRange,
    Route,
    SceneFrame,
    StaticMap,
)

DEFAULT_RASTER = RasterConfig()  # the env's (ObservationConfig.raster's default)


def scene_of_observation(obs: dict[str, np.ndarray], ego_pose_world: np.ndarray) -> SceneFrame:
    """A `SceneFrame` of one stored observation (ego frame) at the ego's world pose (x_m, y_m, yaw_rad)."""
    x, y, yaw = (float(v) for v in ego_pose_world)
    ego_xy = np.array([x, y])
    agents = np.asarray(obs["agents"], dtype=np.float64)[np.asarray(obs["agents_mask"]) > 0.5]
    boxes = agents[:, :5].copy()
    boxes[:, 0:2] = ego_to_world(agents[:, 0:2], ego_xy, yaw)
    boxes[:, 2] = agents[:, 2] + yaw
    n = len(boxes)
    in_range = AgentsInRange(np.arange(n), agents[:, 7].round().astype(np.int64), boxes, np.zeros((n, 2)),
                             np.zeros((n, HISTORY_FRAMES, 5)), np.zeros((n, HISTORY_FRAMES), dtype=bool))
    keep = np.asarray(obs["map_mask"]) > 0.5
    points = np.asarray(obs["map_points"], dtype=np.float64)[keep]
    world_points = ego_to_world(points.reshape(-1, 2), ego_xy, yaw).reshape(points.shape)
    elements = MapElementsInRange(np.asarray(obs["map_types"])[keep].round().astype(np.int64), world_points,
                                  tuple(str(i) for i in range(int(keep.sum()))),
                                  np.asarray(obs["map_traffic_lights"])[keep].round().astype(np.int64))
    status = np.asarray(obs["ego_status"], dtype=np.float64)
    ego = EgoState(x, y, yaw, float(status[0]), 0.0, 0.0, float(status[3]), float(status[4]))
    return SceneFrame(0.0, ego, np.zeros((HISTORY_FRAMES, 5)), np.zeros(HISTORY_FRAMES),
                      np.zeros(HISTORY_FRAMES, dtype=bool), in_range, elements, Route(np.zeros((2, 2)), 0.0), 0.0,
                      Command.STRAIGHT, float("inf"), DEFAULT_RASTER.range_m, AgentsSnapshot.empty())


class FrameRasterizer:
    """Rasters of a `FrameTable`'s rows: `poses` (N, 3) the ego's world pose per row, `static_maps` one per
    episode, `episode_of_row` (N,)."""

    def __init__(self, poses: np.ndarray, episode_of_row: np.ndarray, static_maps: Sequence[StaticMap],
                 config: RasterConfig = DEFAULT_RASTER):
        self.poses, self.episode_of_row, self.config = np.asarray(poses), np.asarray(episode_of_row), config
        renderers: dict[int, BevRenderer] = {}  # one per distinct map (its drivable area's bitmap is built once)
        self._renderers = [renderers.setdefault(id(m), BevRenderer(m, config)) for m in static_maps]

    def __call__(self, rows: np.ndarray, obs: dict[str, np.ndarray]) -> np.ndarray:
        """(len(rows), C, S, S) uint8: row k of `obs` (the table's observations at `rows`) drawn."""
        out = []
        for k, row in enumerate(np.asarray(rows).reshape(-1)):
            frame = {name: v[k] for name, v in obs.items()}
            scene = scene_of_observation(frame, self.poses[row])
            out.append(self._renderers[self.episode_of_row[row]].raster(scene))
        return np.stack(out)


_STATIC_MAPS: dict[str, StaticMap] = {}  # per process: open-loop scoring asks once per episode


def scenario_static_map(scenario: str, seed: int) -> StaticMap:
    """The static map an episode of `scenario` and `seed` drove on (its env reset with that seed; built once
    per scenario and process, as a scenario's map is the same for every seed)."""
    if scenario not in _STATIC_MAPS:
        from envs.env import ClosedLoopEnv
        from scenarios.catalog import get_scenario

        env = ClosedLoopEnv(get_scenario(scenario))
        try:
            env.reset(seed=seed)
            _STATIC_MAPS[scenario] = env.unwrapped.backend.static_map()
        finally:
            env.close()
    return _STATIC_MAPS[scenario]


def rasterizer_for(episodes: Sequence, config: RasterConfig = DEFAULT_RASTER) -> FrameRasterizer:
    """A `FrameRasterizer` for a `FrameTable` of `episodes` (`envs.shards.EpisodeData` loaded with their logs):
    the ego's pose at each frame's tick, and its scenario's static map (`scenario_static_map`)."""
    poses, maps = [], []
    for episode in episodes:
        if episode.log is None:
            raise ValueError(f"episode {episode.meta.key}: rasters need the episode log (load_episodes(..., with_log=True))")
        ticks = np.asarray(episode.labels["frame_tick"]).astype(np.int64)
        poses.append(np.asarray(episode.log.ego_boxes, dtype=np.float64)[ticks, 0:3])
        maps.append(scenario_static_map(episode.meta.scenario, episode.meta.seed))
    lengths = np.array([len(p) for p in poses], dtype=np.int64)
    return FrameRasterizer(np.concatenate(poses), np.repeat(np.arange(len(episodes)), lengths), maps, config)
