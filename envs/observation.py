"""The Gymnasium observation: fixed-size float32 arrays with masks, in the ego frame.

All positions are in the ego frame at the planning time (x forward, y left, metres, origin at
the ego box centre); yaw in radians relative to the ego heading; velocities in m/s. Masks are
1.0 for a real entry and 0.0 for padding (padding entries are all zero).

| key                 | shape                     | content                                          |
|---------------------|---------------------------|--------------------------------------------------|
| ego_status          | (5,)                      | speed, longitudinal accel, yaw rate, length, width |
| speed_limit         | (1,)                      | of the ego's lane, m/s (kept apart: not ego status)  |
| ego_history         | (H, 4)                    | x, y, yaw, speed of the past H frames, oldest first (0.5 s apart) |
| ego_history_mask    | (H,)                      |                                                  |
| command             | (3,)                      | one-hot left / straight / right                   |
| route               | (R, 2)                    | route points ahead, `route_spacing_m` apart       |
| agents              | (A, 8)                    | x, y, yaw, length, width, vx, vy, class id        |
| agent_ids           | (A,)                      | stable id of each agent (0 for padding)           |
| agents_mask         | (A,)                      | nearest first                                     |
| agent_history       | (A, H, 3)                 | x, y, yaw of the past H frames, oldest first      |
| agent_history_mask  | (A, H)                    |                                                  |
| map_points          | (M, P, 2)                 | polyline points; centerlines in driving direction |
| map_types           | (M,)                      | MapElementType id                                 |
| map_traffic_lights  | (M,)                      | TrafficLight id (0 none)                          |
| map_mask            | (M,)                      | nearest first                                     |
| bev_raster          | (C, S, S) uint8, optional | ego-centred BEV raster, channels `envs.render.RASTER_CHANNELS` (only with `ObservationConfig.bev_raster`) |

H = `envs.scene.HISTORY_FRAMES`; A, M, P, R from `ObservationConfig`; C, S from `envs.render`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import gymnasium as gym
import numpy as np

from envs.geometry import polyline_arclength, vectors_world_to_ego, world_to_ego, wrap_angle
from envs.render import RASTER_CHANNELS, RasterConfig
from envs.scene import HISTORY_FRAMES, SceneFrame

AGENT_FEATURES = ("x_m", "y_m", "yaw_rad", "length_m", "width_m", "vx_mps", "vy_mps", "class_id")
EGO_STATUS_FEATURES = ("speed_mps", "acceleration_mps2", "yaw_rate_radps", "length_m", "width_m")


OBS_BOUND = 1.0e4  # |value| bound of every real-valued entry (metres, m/s, rad): far beyond any scene
MAX_AGENT_ID = 2.0**24  # ids are exact in float32 up to here


@dataclass(frozen=True)
class ObservationConfig:
    max_agents: int = 32
    max_map_elements: int = 48
    points_per_element: int = 20
    route_points: int = 20
    route_spacing_m: float = 2.5
    perception_range_m: float = 51.2
    # The ego's past at the episode's first frames. "empty" (every shipped dataset and figure): no past
    # before t = 0 (masked), so a planner that reads only past poses does not see its speed on the first
    # frame. "steady": it arrived at its spawn state in steady motion (HISTORY_FRAMES frames straight
    # back along its heading at its initial speed), as nuPlan, NAVSIM and Waymax hand every planner a
    # past at its first step; a model trained without it meets an input it never saw (README).
    ego_history_at_start: Literal["empty", "steady"] = "empty"
    bev_raster: bool = False  # add the `bev_raster` key (rasters are large: off unless a policy reads them)
    raster: RasterConfig = field(default_factory=RasterConfig)

    def __post_init__(self) -> None:
        if self.ego_history_at_start not in EGO_HISTORY_AT_START:
            raise ValueError(f"ego_history_at_start must be one of {tuple(EGO_HISTORY_AT_START)}, "
                             f"got {self.ego_history_at_start!r}")


EGO_HISTORY_AT_START = {
    "empty": "no past before t = 0: the ego's history is masked until the episode has driven it (2 Hz)",
    "steady": "the ego's past before t = 0 is steady motion up to its spawn state: HISTORY_FRAMES frames 0.5 s "
              "apart straight back along its spawn heading at its spawn speed (acceleration and yaw rate 0, as "
              "the tracker starts), valid; agents have no past before t = 0 (nuPlan, NAVSIM and Waymax give "
              "every planner a logged past at its first step; our simulators spawn the ego already moving)",
}


def observation_choices(config: ObservationConfig) -> dict[str, str]:
    """The observation's choices, as a run records them (`observation_choices` in summary.json and
    compare.json)."""
    return {"ego_history_at_start": f"{config.ego_history_at_start}: {EGO_HISTORY_AT_START[config.ego_history_at_start]}"}


def observation_space(config: ObservationConfig) -> gym.spaces.Dict:
    a, m, p, h, r = config.max_agents, config.max_map_elements, config.points_per_element, HISTORY_FRAMES, config.route_points

    def real(*shape: int) -> gym.spaces.Box:
        return gym.spaces.Box(-OBS_BOUND, OBS_BOUND, shape=shape, dtype=np.float32)

    def mask(*shape: int) -> gym.spaces.Box:
        return gym.spaces.Box(0.0, 1.0, shape=shape, dtype=np.float32)

    return gym.spaces.Dict(
        {
            "ego_status": real(len(EGO_STATUS_FEATURES)),
            "speed_limit": real(1),
            "ego_history": real(h, 4),
            "ego_history_mask": mask(h),
            "command": mask(3),
            "route": real(r, 2),
            "agents": real(a, len(AGENT_FEATURES)),
            "agent_ids": gym.spaces.Box(0.0, MAX_AGENT_ID, shape=(a,), dtype=np.float32),
            "agents_mask": mask(a),
            "agent_history": real(a, h, 3),
            "agent_history_mask": mask(a, h),
            "map_points": real(m, p, 2),
            "map_types": gym.spaces.Box(0.0, 3.0, shape=(m,), dtype=np.float32),
            "map_traffic_lights": gym.spaces.Box(0.0, 3.0, shape=(m,), dtype=np.float32),
            "map_mask": mask(m),
            **({"bev_raster": gym.spaces.Box(0, 255, shape=(len(RASTER_CHANNELS), config.raster.size_px,
                                                            config.raster.size_px), dtype=np.uint8)}
               if config.bev_raster else {}),
        }
    )


def encode_observation(scene: SceneFrame, config: ObservationConfig) -> dict[str, np.ndarray]:
    """Scene frame (world) -> observation arrays (ego frame), nearest entries first."""
    ego = scene.ego
    origin, yaw0 = ego.xy, ego.yaw_rad
    h = HISTORY_FRAMES
    obs: dict[str, np.ndarray] = {}

    obs["ego_status"] = np.array(
        [ego.speed_mps, ego.acceleration_mps2, ego.yaw_rate_radps, ego.length_m, ego.width_m], dtype=np.float32
    )
    # No limit known (off every lane so far) is encoded as the bound, i.e. "unlimited".
    obs["speed_limit"] = np.array([min(scene.speed_limit_mps, OBS_BOUND)], dtype=np.float32)
    ego_hist = np.zeros((h, 4), np.float32)
    hist_xy = world_to_ego(scene.ego_history_boxes[:, :2], origin, yaw0)
    ego_hist[:, :2] = hist_xy
    ego_hist[:, 2] = wrap_angle(scene.ego_history_boxes[:, 2] - yaw0)
    ego_hist[:, 3] = scene.ego_history_speeds_mps
    ego_hist[~scene.ego_history_valid] = 0.0
    obs["ego_history"] = ego_hist
    obs["ego_history_mask"] = scene.ego_history_valid.astype(np.float32)

    command = np.zeros(3, np.float32)
    command[int(scene.command)] = 1.0
    obs["command"] = command
    obs["route"] = _route_ahead(scene, config).astype(np.float32)

    # Agents, nearest first.
    ag = scene.agents
    a = config.max_agents
    agents = np.zeros((a, len(AGENT_FEATURES)), np.float32)
    agent_ids = np.zeros(a, np.float32)
    agents_mask = np.zeros(a, np.float32)
    agent_hist = np.zeros((a, h, 3), np.float32)
    agent_hist_mask = np.zeros((a, h), np.float32)
    if len(ag.ids):
        xy = world_to_ego(ag.boxes[:, :2], origin, yaw0)
        order = np.argsort(np.linalg.norm(xy, axis=1), kind="stable")[:a]
        n = len(order)
        agents[:n, 0:2] = xy[order]
        agents[:n, 2] = wrap_angle(ag.boxes[order, 2] - yaw0)
        agents[:n, 3:5] = ag.boxes[order, 3:5]
        agents[:n, 5:7] = vectors_world_to_ego(ag.velocities_xy_mps[order], yaw0)
        agents[:n, 7] = ag.classes[order]
        agent_ids[:n] = ag.ids[order]
        agents_mask[:n] = 1.0
        hist = ag.history_boxes[order]
        valid = ag.history_valid[order]
        agent_hist[:n, :, 0:2] = world_to_ego(hist[..., :2], origin, yaw0)
        agent_hist[:n, :, 2] = wrap_angle(hist[..., 2] - yaw0)
        agent_hist[:n][~valid] = 0.0
        agent_hist_mask[:n] = valid
    obs["agents"] = agents
    obs["agent_ids"] = agent_ids
    obs["agents_mask"] = agents_mask
    obs["agent_history"] = agent_hist
    obs["agent_history_mask"] = agent_hist_mask

    # Map elements, nearest first.
    me = scene.map_elements
    m, p = config.max_map_elements, config.points_per_element
    map_points = np.zeros((m, p, 2), np.float32)
    map_types = np.zeros(m, np.float32)
    map_lights = np.zeros(m, np.float32)
    map_mask = np.zeros(m, np.float32)
    if len(me.types):
        pts = world_to_ego(me.points_xy_m, origin, yaw0)  # (M, P, 2)
        order = np.argsort(np.linalg.norm(pts, axis=-1).min(axis=1), kind="stable")[:m]
        n = len(order)
        map_points[:n] = pts[order]
        map_types[:n] = me.types[order]
        map_lights[:n] = me.traffic_lights[order]
        map_mask[:n] = 1.0
    obs["map_points"] = map_points
    obs["map_types"] = map_types
    obs["map_traffic_lights"] = map_lights
    obs["map_mask"] = map_mask
    return obs


def _route_ahead(scene: SceneFrame, config: ObservationConfig) -> np.ndarray:
    """Route points from the ego's progress onwards, in the ego frame; the last repeats at the end."""
    pts = scene.route.points_xy_m
    s = polyline_arclength(pts)
    target = scene.route_progress_m + config.route_spacing_m * np.arange(config.route_points)
    target = np.clip(target, 0.0, s[-1] if len(s) else 0.0)
    world = np.stack([np.interp(target, s, pts[:, 0]), np.interp(target, s, pts[:, 1])], axis=-1)
    return world_to_ego(world, scene.ego.xy, scene.ego.yaw_rad)
