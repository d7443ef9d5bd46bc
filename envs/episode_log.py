"""Per-tick record of one closed-loop episode: the input of every closed-loop metric."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from envs.scene import AgentsSnapshot, EgoState


@dataclass(frozen=True, eq=False)
class EpisodeLog:
    """States at the simulator rate, world frame. T ticks, N distinct agents seen.

    Agent slot j holds the agent `agent_ids[j]` on every tick; `agent_valid[t, j]` says whether it
    existed at tick t (the other entries of that slot are then undefined).
    """

    dt_s: float  # simulator tick
    time_s: np.ndarray  # (T,)
    ego_boxes: np.ndarray  # (T, 5) x_m, y_m, yaw_rad, length_m, width_m
    ego_speed_mps: np.ndarray  # (T,) signed, negative when reversing
    ego_acceleration_mps2: np.ndarray  # (T,) longitudinal, as simulated
    ego_yaw_rate_radps: np.ndarray  # (T,)
    ego_lane_heading_rad: np.ndarray  # (T,) driving direction of the nearest lane; NaN if none
    ego_in_multiple_lanes: np.ndarray  # (T,) bool: ego box spans more than one lane (changing lanes)
    speed_limit_mps: np.ndarray  # (T,)
    route_progress_m: np.ndarray  # (T,) arclength along the route
    route_length_m: float
    agent_ids: np.ndarray  # (N,) int64
    agent_classes: np.ndarray  # (N,) int64 AgentClass
    agent_boxes: np.ndarray  # (T, N, 5)
    agent_velocities_xy_mps: np.ndarray  # (T, N, 2)
    agent_valid: np.ndarray  # (T, N) bool
    simulator_collision: np.ndarray  # (T,) bool: the simulator's own flag, for reference
    ran_red_light: np.ndarray  # (T,) bool
    drivable_area: shapely.Geometry

    @property
    def num_ticks(self) -> int:
        return len(self.time_s)

    @property
    def duration_s(self) -> float:
        return float(self.num_ticks * self.dt_s)

    @property
    def route_goal_m(self) -> float:
        """The route progress (of the ego's centre) at which the route counts as completed."""
        return route_goal_m(self.route_length_m, float(self.ego_boxes[0, 3]) if self.num_ticks else 0.0)


ROUTE_END_MARGIN_M = 1.0  # the route counts as completed when the ego's front is this close to its end


def route_goal_m(route_length_m: float, ego_length_m: float) -> float:
    """Progress of the ego's centre along a route at which its front is `ROUTE_END_MARGIN_M` short of the
    end: completing a route that ends at the map's edge never takes the ego's front off the map."""
    return route_length_m - ego_length_m / 2.0 - ROUTE_END_MARGIN_M


@dataclass(frozen=True, eq=False)
class _TickRecord:
    """One recorded tick, world frame; `slots` are the agents' slots in the log (first sight order)."""

    time_s: float
    ego: EgoState
    slots: np.ndarray  # (n,) int64
    agent_boxes: np.ndarray  # (n, 5)
    agent_velocities_xy_mps: np.ndarray  # (n, 2)
    lane_heading_rad: float
    in_multiple_lanes: bool
    speed_limit_mps: float
    route_progress_m: float
    simulator_collision: bool
    ran_red_light: bool


class EpisodeRecorder:
    """Collects ticks and builds an `EpisodeLog`; agents get a slot on first sight."""

    def __init__(self, dt_s: float, route_length_m: float, drivable_area: shapely.Geometry):
        self._dt_s = dt_s
        self._route_length_m = route_length_m
        self._drivable_area = drivable_area
        self._ticks: list[_TickRecord] = []
        self._slot_of: dict[int, int] = {}
        self._classes: list[int] = []

    def record(
        self,
        time_s: float,
        ego: EgoState,
        agents: AgentsSnapshot,
        lane_heading_rad: float,
        in_multiple_lanes: bool,
        speed_limit_mps: float,
        route_progress_m: float,
        simulator_collision: bool,
        ran_red_light: bool,
    ) -> None:
        for agent_id, agent_class in zip(agents.ids.tolist(), agents.classes.tolist()):
            if agent_id not in self._slot_of:
                self._slot_of[agent_id] = len(self._slot_of)
                self._classes.append(agent_class)
        slots = np.array([self._slot_of[i] for i in agents.ids.tolist()], dtype=np.int64)
        self._ticks.append(_TickRecord(
            time_s=time_s, ego=ego, slots=slots, agent_boxes=agents.boxes.copy(),
            agent_velocities_xy_mps=agents.velocities_xy_mps.copy(), lane_heading_rad=lane_heading_rad,
            in_multiple_lanes=in_multiple_lanes, speed_limit_mps=speed_limit_mps, route_progress_m=route_progress_m,
            simulator_collision=simulator_collision, ran_red_light=ran_red_light,
        ))

    def finish(self) -> EpisodeLog:
        ticks = self._ticks
        t, n = len(ticks), len(self._slot_of)
        boxes = np.zeros((t, n, 5))
        velocities = np.zeros((t, n, 2))
        valid = np.zeros((t, n), dtype=bool)
        for k, tick in enumerate(ticks):
            boxes[k, tick.slots] = tick.agent_boxes
            velocities[k, tick.slots] = tick.agent_velocities_xy_mps
            valid[k, tick.slots] = True
        egos = [tick.ego for tick in ticks]
        ids = np.zeros(n, dtype=np.int64)
        for agent_id, slot in self._slot_of.items():
            ids[slot] = agent_id

        def series(name: str, dtype=np.float64) -> np.ndarray:
            return np.array([getattr(tick, name) for tick in ticks], dtype=dtype)

        return EpisodeLog(
            dt_s=self._dt_s,
            time_s=series("time_s"),
            ego_boxes=np.array([e.box for e in egos]).reshape(t, 5),
            ego_speed_mps=np.array([e.speed_mps for e in egos], dtype=np.float64),
            ego_acceleration_mps2=np.array([e.acceleration_mps2 for e in egos], dtype=np.float64),
            ego_yaw_rate_radps=np.array([e.yaw_rate_radps for e in egos], dtype=np.float64),
            ego_lane_heading_rad=series("lane_heading_rad"),
            ego_in_multiple_lanes=series("in_multiple_lanes", bool),
            speed_limit_mps=series("speed_limit_mps"),
            route_progress_m=series("route_progress_m"),
            route_length_m=float(self._route_length_m),
            agent_ids=ids,
            agent_classes=np.array(self._classes, dtype=np.int64),
            agent_boxes=boxes,
            agent_velocities_xy_mps=velocities,
            agent_valid=valid,
            simulator_collision=series("simulator_collision", bool),
            ran_red_light=series("ran_red_light", bool),
            drivable_area=self._drivable_area,
        )


# ----------------------------------------------------------------------------------------------
# Serialisation: a log as a flat dict of numpy arrays (for .npz files), and back.
_ARRAY_FIELDS = ("time_s", "ego_boxes", "ego_speed_mps", "ego_acceleration_mps2", "ego_yaw_rate_radps",
                 "ego_lane_heading_rad", "ego_in_multiple_lanes", "speed_limit_mps", "route_progress_m",
                 "agent_ids", "agent_classes", "agent_boxes", "agent_velocities_xy_mps", "agent_valid",
                 "simulator_collision", "ran_red_light")


def log_to_arrays(log: EpisodeLog, prefix: str = "log__") -> dict[str, np.ndarray]:
    """Every field as an array; the drivable area as WKB bytes (uint8)."""
    out = {prefix + name: np.asarray(getattr(log, name)) for name in _ARRAY_FIELDS}
    out[prefix + "dt_s"] = np.asarray(log.dt_s, dtype=np.float64)
    out[prefix + "route_length_m"] = np.asarray(log.route_length_m, dtype=np.float64)
    out[prefix + "drivable_area_wkb"] = np.frombuffer(shapely.to_wkb(log.drivable_area), dtype=np.uint8)
    return out


def log_from_arrays(arrays, prefix: str = "log__") -> EpisodeLog:
    """Inverse of `log_to_arrays`; `arrays` is any mapping (an open NpzFile works)."""
    missing = [n for n in (*_ARRAY_FIELDS, "dt_s", "route_length_m", "drivable_area_wkb") if prefix + n not in arrays]
    if missing:
        raise KeyError(f"episode log lacks field(s) {missing}")
    fields = {name: np.asarray(arrays[prefix + name]) for name in _ARRAY_FIELDS}
    return EpisodeLog(
        dt_s=float(arrays[prefix + "dt_s"]),
        route_length_m=float(arrays[prefix + "route_length_m"]),
        drivable_area=shapely.from_wkb(np.asarray(arrays[prefix + "drivable_area_wkb"]).tobytes()),
        **fields,
    )
