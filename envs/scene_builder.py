"""Backend snapshots -> `SceneFrame`: perception range, 2 Hz history, map elements clipped to range."""

from __future__ import annotations

from collections import deque

import numpy as np
import shapely

from envs.geometry import polyline_arclength, resample_polylines, world_to_ego
from envs.scene import (
    HISTORY_DT_S,
    HISTORY_FRAMES,
    AgentsInRange,
    AgentsSnapshot,
    Command,
    EgoState,
    MapElementsInRange,
    Route,
    SceneFrame,
    StaticMap,
    TrafficLight,
)

COMMAND_LATERAL_THRESHOLD_M = 2.0  # METRICS.md: |final lateral offset| >= 2 m is a turn
COMMAND_HORIZON_S = 3.0
COMMAND_MIN_LOOKAHEAD_M = 10.0  # a stopped ego still needs to know where the route turns
_LINE_TYPE_IDS = np.array([int(shapely.GeometryType.LINESTRING), int(shapely.GeometryType.LINEARRING)])


class HistoryBuffer:
    """Ego and agent states every `HISTORY_DT_S`, the last `HISTORY_FRAMES` kept."""

    def __init__(self) -> None:
        # The present frame plus HISTORY_FRAMES past ones.
        self._frames: deque[tuple[EgoState, dict[int, np.ndarray]]] = deque(maxlen=HISTORY_FRAMES + 1)
        self._next_time_s = 0.0

    def reset(self) -> None:
        self._frames.clear()
        self._next_time_s = 0.0

    def seed_steady_ego_past(self, ego: EgoState) -> None:
        """Fill the past of an empty buffer with the ego in steady motion up to `ego`: HISTORY_FRAMES
        frames `HISTORY_DT_S` apart, straight back along its heading at its speed (acceleration and
        yaw rate 0, as the tracker's actuator starts). Agents have no seeded past: they stay unseen
        before the episode began. Call before the first `maybe_record`."""
        if self._frames:
            raise RuntimeError("seed_steady_ego_past needs an empty history (call it right after reset)")
        heading = np.array([np.cos(ego.yaw_rad), np.sin(ego.yaw_rad)])
        for k in range(HISTORY_FRAMES, 0, -1):  # oldest first
            x, y = ego.xy - heading * ego.speed_mps * k * HISTORY_DT_S
            past = EgoState(x_m=float(x), y_m=float(y), yaw_rad=ego.yaw_rad, speed_mps=ego.speed_mps,
                            acceleration_mps2=0.0, yaw_rate_radps=0.0, length_m=ego.length_m, width_m=ego.width_m)
            self._frames.append((past, {}))

    def maybe_record(self, time_s: float, ego: EgoState, agents: AgentsSnapshot) -> None:
        """Keep a frame when `time_s` reaches the next 0.5 s mark."""
        if time_s + 1e-9 >= self._next_time_s:
            self._frames.append((ego, {int(i): b.copy() for i, b in zip(agents.ids, agents.boxes)}))
            self._next_time_s += HISTORY_DT_S

    def past(self) -> list[tuple[EgoState, dict[int, np.ndarray]]]:
        """Frames before the current one, oldest first (the newest kept frame is the present)."""
        return list(self._frames)[:-1]


class SceneBuilder:
    def __init__(self, static_map: StaticMap, route: Route, perception_range_m: float, points_per_element: int):
        self.static_map = static_map
        self.route = route
        self.range_m = perception_range_m
        self.points_per_element = points_per_element
        self._lines = np.array([shapely.LineString(p.points_xy_m) for p in static_map.polylines], dtype=object)
        self._tree = shapely.STRtree(self._lines)
        self._route_s = polyline_arclength(route.points_xy_m)

    def command(self, ego: EgoState, route_progress_m: float) -> Command:
        lookahead = max(COMMAND_MIN_LOOKAHEAD_M, ego.speed_mps * COMMAND_HORIZON_S)
        s = min(route_progress_m + lookahead, self._route_s[-1])
        pts = self.route.points_xy_m
        target = np.array([np.interp(s, self._route_s, pts[:, 0]), np.interp(s, self._route_s, pts[:, 1])])
        lateral = world_to_ego(target, ego.xy, ego.yaw_rad)[1]
        if lateral >= COMMAND_LATERAL_THRESHOLD_M:
            return Command.LEFT
        if lateral <= -COMMAND_LATERAL_THRESHOLD_M:
            return Command.RIGHT
        return Command.STRAIGHT

    def map_in_range(self, ego: EgoState, lights: dict[str, TrafficLight]) -> MapElementsInRange:
        """Every map element that enters the perception range (a 64-gon circle), clipped to it (a line
        leaving and re-entering the range keeps its longer part) and resampled to P points. One
        vectorised GEOS call per step over the elements the tree finds near the ego, instead of one
        Python-level clip per element: the same pieces and the same points, value for value
        (`tests/envs/test_scene_builder.py` checks it against the per-element clip)."""
        area = shapely.Point(ego.x_m, ego.y_m).buffer(self.range_m, quad_segs=16)
        near = np.sort(self._tree.query(area, predicate="intersects"))
        # Only the elements that cross the range's edge are clipped; one wholly inside is its own clip
        # (GEOS returns its points unchanged), found at a tenth of the clip's cost.
        clipped = self._lines[near]
        crossing = ~shapely.contains_properly(area, clipped)
        clipped[crossing] = shapely.intersection(clipped[crossing], area)
        parts, owner = shapely.get_parts(clipped, return_index=True)
        lengths = shapely.length(parts)
        keep = np.flatnonzero(np.isin(shapely.get_type_id(parts), _LINE_TYPE_IDS) & (lengths > 0))
        # per element, its longest part (the first of equally long ones, as Python's max)
        order = keep[np.lexsort((keep, -lengths[keep], owner[keep]))]
        first = np.r_[True, owner[order][1:] != owner[order][:-1]] if len(order) else np.zeros(0, bool)
        pieces, elements = parts[order[first]], near[owner[order[first]]]
        p = self.points_per_element
        coords, piece_of = shapely.get_coordinates(pieces, return_index=True)
        counts = np.bincount(piece_of, minlength=len(pieces))
        padded = np.zeros((len(pieces), int(counts.max()) if len(pieces) else 1, 2))
        padded[piece_of, np.arange(len(coords)) - np.repeat(np.cumsum(counts) - counts, counts)] = coords
        lines = [self.static_map.polylines[k] for k in elements]
        return MapElementsInRange(
            types=np.array([int(line.element_type) for line in lines], dtype=np.int64),
            points_xy_m=resample_polylines(padded, counts, p) if lines else np.zeros((0, p, 2)),
            element_ids=tuple(line.element_id for line in lines),
            traffic_lights=np.array([int(lights.get(line.element_id, TrafficLight.NONE)) for line in lines],
                                    dtype=np.int64),
        )

    def build(self, time_s: float, ego: EgoState, agents: AgentsSnapshot, history: HistoryBuffer,
              route_progress_m: float, speed_limit_mps: float, lights: dict[str, TrafficLight]) -> SceneFrame:
        past = history.past()
        h = HISTORY_FRAMES
        ego_hist = np.zeros((h, 5))
        ego_speed = np.zeros(h)
        ego_valid = np.zeros(h, dtype=bool)
        offset = h - len(past)
        for k, (e, _) in enumerate(past):
            ego_hist[offset + k] = e.box
            ego_speed[offset + k] = e.speed_mps
            ego_valid[offset + k] = True

        in_range = np.linalg.norm(agents.boxes[:, :2] - ego.xy, axis=1) <= self.range_m if len(agents) else np.zeros(0, bool)
        ids = agents.ids[in_range]
        agent_hist = np.zeros((len(ids), h, 5))
        agent_valid = np.zeros((len(ids), h), dtype=bool)
        for k, (_, boxes_by_id) in enumerate(past):
            for j, agent_id in enumerate(ids.tolist()):
                box = boxes_by_id.get(agent_id)
                if box is not None:
                    agent_hist[j, offset + k] = box
                    agent_valid[j, offset + k] = True
        return SceneFrame(
            time_s=time_s,
            ego=ego,
            ego_history_boxes=ego_hist,
            ego_history_speeds_mps=ego_speed,
            ego_history_valid=ego_valid,
            agents=AgentsInRange(ids=ids, classes=agents.classes[in_range], boxes=agents.boxes[in_range],
                                 velocities_xy_mps=agents.velocities_xy_mps[in_range],
                                 history_boxes=agent_hist, history_valid=agent_valid),
            map_elements=self.map_in_range(ego, lights),
            route=self.route,
            route_progress_m=route_progress_m,
            command=self.command(ego, route_progress_m),
            speed_limit_mps=speed_limit_mps,
            perception_range_m=self.range_m,
            all_agents=agents,
        )
