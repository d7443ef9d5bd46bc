"""Builds small `EpisodeLog`s by hand for the closed-loop metric tests."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from envs.episode_log import EpisodeLog
from envs.scene import AgentClass

DT_S = 0.1
EGO_LENGTH_M = 4.0
EGO_WIDTH_M = 2.0
ROAD = shapely.box(-1000.0, -10.0, 1000.0, 10.0)


@dataclass
class Agent:
    boxes: np.ndarray  # (T, 5)
    velocities_xy_mps: np.ndarray  # (T, 2)
    agent_class: AgentClass = AgentClass.VEHICLE
    valid: np.ndarray | None = None  # (T,) bool; None = always


def moving_agent(
    x_m: float,
    y_m: float,
    num_ticks: int,
    yaw_rad: float = 0.0,
    velocity_xy_mps: tuple[float, float] = (0.0, 0.0),
    agent_class: AgentClass = AgentClass.VEHICLE,
    length_m: float = 4.0,
    width_m: float = 2.0,
    dt_s: float = DT_S,
) -> Agent:
    """Constant-velocity agent starting at (x_m, y_m) at tick 0."""
    t = np.arange(num_ticks) * dt_s
    v = np.asarray(velocity_xy_mps, dtype=np.float64)
    boxes = np.zeros((num_ticks, 5))
    boxes[:, 0] = x_m + v[0] * t
    boxes[:, 1] = y_m + v[1] * t
    boxes[:, 2:] = (yaw_rad, length_m, width_m)
    return Agent(boxes, np.tile(v, (num_ticks, 1)), agent_class)


def straight_ego(
    x0_m: float, speed_mps: float, num_ticks: int, y_m: float = 0.0, yaw_rad: float = 0.0, dt_s: float = DT_S
) -> tuple[np.ndarray, np.ndarray]:
    """(T, 2) centres and (T,) signed speeds of an ego moving along its heading at a constant speed."""
    s = x0_m + speed_mps * np.arange(num_ticks) * dt_s
    xy = np.stack([s * np.cos(yaw_rad), y_m + s * np.sin(yaw_rad)], -1)
    return xy, np.full(num_ticks, float(speed_mps))


def make_log(
    ego_xy: np.ndarray,
    ego_speed_mps: np.ndarray | float,
    ego_yaw_rad: np.ndarray | float = 0.0,
    agents: tuple[Agent, ...] = (),
    dt_s: float = DT_S,
    lane_heading_rad: np.ndarray | float = 0.0,
    in_multiple_lanes: np.ndarray | bool = False,
    speed_limit_mps: np.ndarray | float = 30.0,
    route_progress_m: np.ndarray | None = None,
    route_length_m: float = 1000.0,
    drivable_area: shapely.Geometry = ROAD,
    ran_red_light: np.ndarray | bool = False,
) -> EpisodeLog:
    """Scalars are broadcast over the T ticks; route progress defaults to the ego x."""
    ego_xy = np.asarray(ego_xy, dtype=np.float64).reshape(-1, 2)
    t = len(ego_xy)

    def per_tick(value, dtype=np.float64) -> np.ndarray:
        return np.broadcast_to(np.asarray(value, dtype=dtype), (t,)).copy()

    ego_boxes = np.column_stack(
        [ego_xy, per_tick(ego_yaw_rad), np.full(t, EGO_LENGTH_M), np.full(t, EGO_WIDTH_M)]
    )
    n = len(agents)
    agent_boxes = np.zeros((t, n, 5))
    agent_velocities = np.zeros((t, n, 2))
    agent_valid = np.zeros((t, n), dtype=bool)
    for j, agent in enumerate(agents):
        agent_boxes[:, j] = agent.boxes
        agent_velocities[:, j] = agent.velocities_xy_mps
        agent_valid[:, j] = True if agent.valid is None else agent.valid
    return EpisodeLog(
        dt_s=dt_s,
        time_s=np.arange(t) * dt_s,
        ego_boxes=ego_boxes,
        ego_speed_mps=per_tick(ego_speed_mps),
        ego_acceleration_mps2=np.zeros(t),
        ego_yaw_rate_radps=np.zeros(t),
        ego_lane_heading_rad=per_tick(lane_heading_rad),
        ego_in_multiple_lanes=per_tick(in_multiple_lanes, bool),
        speed_limit_mps=per_tick(speed_limit_mps),
        route_progress_m=ego_xy[:, 0].copy() if route_progress_m is None else per_tick(route_progress_m),
        route_length_m=route_length_m,
        agent_ids=np.arange(100, 100 + n, dtype=np.int64),
        agent_classes=np.array([a.agent_class for a in agents], dtype=np.int64),
        agent_boxes=agent_boxes,
        agent_velocities_xy_mps=agent_velocities,
        agent_valid=agent_valid,
        simulator_collision=np.zeros(t, dtype=bool),
        ran_red_light=per_tick(ran_red_light, bool),
        drivable_area=drivable_area,
    )
