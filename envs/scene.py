"""The scene contract: what every simulator backend emits, in world coordinates.

Units: metres, seconds, radians, m/s. World frame: x east, y north, yaw counter-clockwise
from +x (see `envs.geometry`). Arrays carry their shapes in the field comments.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
import shapely

HISTORY_FRAMES = 5  # past frames kept for ego and agents
HISTORY_DT_S = 0.5  # spacing of history frames (2 Hz, as nuScenes)


class AgentClass(enum.IntEnum):
    VEHICLE = 0
    PEDESTRIAN = 1
    CYCLIST = 2
    STATIC = 3


class MapElementType(enum.IntEnum):
    CENTERLINE = 0  # points ordered along the lane's driving direction
    DIVIDER = 1
    BOUNDARY = 2
    CROSSING = 3


class Command(enum.IntEnum):
    LEFT = 0
    STRAIGHT = 1
    RIGHT = 2


class TrafficLight(enum.IntEnum):
    NONE = 0  # element has no signal
    GREEN = 1
    YELLOW = 2
    RED = 3


@dataclass(frozen=True, eq=False)
class EgoState:
    x_m: float  # box centre
    y_m: float
    yaw_rad: float
    speed_mps: float  # signed: negative when reversing
    acceleration_mps2: float  # longitudinal
    yaw_rate_radps: float
    length_m: float
    width_m: float

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m])

    @property
    def box(self) -> np.ndarray:
        """(5,) x, y, yaw, length, width."""
        return np.array([self.x_m, self.y_m, self.yaw_rad, self.length_m, self.width_m])

    @property
    def velocity_xy_mps(self) -> np.ndarray:
        return self.speed_mps * np.array([np.cos(self.yaw_rad), np.sin(self.yaw_rad)])


@dataclass(frozen=True, eq=False)
class AgentsSnapshot:
    """Every other road user at one instant (N may be 0)."""

    ids: np.ndarray  # (N,) int64, stable over the episode
    classes: np.ndarray  # (N,) int64 AgentClass
    boxes: np.ndarray  # (N, 5) x_m, y_m, yaw_rad, length_m, width_m
    velocities_xy_mps: np.ndarray  # (N, 2) world frame

    @staticmethod
    def empty() -> "AgentsSnapshot":
        return AgentsSnapshot(
            np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 5)), np.zeros((0, 2))
        )

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def speeds_mps(self) -> np.ndarray:
        return np.linalg.norm(self.velocities_xy_mps, axis=-1)


@dataclass(frozen=True, eq=False)
class MapPolyline:
    element_type: MapElementType
    points_xy_m: np.ndarray  # (K, 2) world frame; centerlines ordered in driving direction
    element_id: str
    lane_width_m: float = 0.0  # centerlines only
    speed_limit_mps: float = float("nan")  # centerlines only
    road_id: str = ""  # centerlines only: lanes side by side on one road share it ("" = its own road)


@dataclass(frozen=True, eq=False)
class StaticMap:
    """The map of one episode, built once at reset."""

    polylines: tuple[MapPolyline, ...]
    drivable_area: shapely.Geometry  # union of lane surfaces and junctions

    def centerlines(self) -> tuple[MapPolyline, ...]:
        return tuple(p for p in self.polylines if p.element_type == MapElementType.CENTERLINE)


@dataclass(frozen=True, eq=False)
class Route:
    points_xy_m: np.ndarray  # (R, 2) world frame polyline the ego is asked to follow
    length_m: float


@dataclass(frozen=True, eq=False)
class AgentsInRange:
    """Agents within the perception range, with history, for one scene frame."""

    ids: np.ndarray  # (N,) int64
    classes: np.ndarray  # (N,) int64 AgentClass
    boxes: np.ndarray  # (N, 5) world frame
    velocities_xy_mps: np.ndarray  # (N, 2) world frame
    history_boxes: np.ndarray  # (N, HISTORY_FRAMES, 5) oldest first, world frame
    history_valid: np.ndarray  # (N, HISTORY_FRAMES) bool


@dataclass(frozen=True, eq=False)
class MapElementsInRange:
    types: np.ndarray  # (M,) int64 MapElementType
    points_xy_m: np.ndarray  # (M, P, 2) world frame, resampled to P points inside the range
    element_ids: tuple[str, ...]  # (M,)
    traffic_lights: np.ndarray  # (M,) int64 TrafficLight


@dataclass(frozen=True, eq=False)
class SceneFrame:
    """Everything a policy may know at one planning step (privileged ones see all of it)."""

    time_s: float
    ego: EgoState
    ego_history_boxes: np.ndarray  # (HISTORY_FRAMES, 5) oldest first, world frame
    ego_history_speeds_mps: np.ndarray  # (HISTORY_FRAMES,)
    ego_history_valid: np.ndarray  # (HISTORY_FRAMES,) bool; False before the episode began
    agents: AgentsInRange
    map_elements: MapElementsInRange
    route: Route
    route_progress_m: float  # ego's arclength along the route
    command: Command
    speed_limit_mps: float
    perception_range_m: float
    all_agents: AgentsSnapshot = field(repr=False)  # unfiltered, for privileged policies

    def to_ego(self, points_xy: np.ndarray) -> np.ndarray:
        from envs.geometry import world_to_ego

        return world_to_ego(points_xy, self.ego.xy, self.ego.yaw_rad)
