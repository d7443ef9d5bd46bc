"""Where the expert expects other agents to go: along the lane graph, or at constant turn rate.

`RoadMap` links the static map's centerlines into successors and predicts an agent on a lane along
every way the lane continues; `predict_ctrv` covers agents off the lanes.
"""

from __future__ import annotations

import numpy as np
import shapely

from envs.geometry import polyline_arclength, wrap_angle
from envs.scene import StaticMap

JOINED_M = 0.5  # lane ends and starts this close are joined
NEAR_SLACK_M = 1e-6  # pre-filters keep this much more, so rounding cannot drop a segment


def heading(vector: np.ndarray) -> float:
    """Direction of a 2-vector, rad."""
    return float(np.arctan2(vector[1], vector[0]))


def along_polyline(points: np.ndarray, s_points: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(Q, 2) points at arclengths `s` on the polyline, extended straight past either end."""
    inside = np.clip(s, s_points[0], s_points[-1])
    xy = np.stack([np.interp(inside, s_points, points[:, 0]), np.interp(inside, s_points, points[:, 1])], axis=1)
    if len(points) >= 2:
        first, last = points[1] - points[0], points[-1] - points[-2]
        xy += np.minimum(s - s_points[0], 0.0)[:, None] * first / max(np.linalg.norm(first), 1e-9)
        xy += np.maximum(s - s_points[-1], 0.0)[:, None] * last / max(np.linalg.norm(last), 1e-9)
    return xy


def travel(speed: np.ndarray, accel: np.ndarray, times_s: np.ndarray, accel_horizon_s: float):
    """(N, T) distance and speed at `times_s` of agents keeping `accel` (N,) >= 0 for at most
    `accel_horizon_s`, then their speed."""
    held = np.minimum(times_s, accel_horizon_s)[None]
    end_speed = speed[:, None] + accel[:, None] * held
    distance = speed[:, None] * held + 0.5 * accel[:, None] * held**2 + end_speed * (times_s[None] - held)
    return distance, end_speed


def predict_ctrv(agents, velocity: np.ndarray, yaw_rate: np.ndarray, times_s: np.ndarray, distance: np.ndarray,
                  speed: np.ndarray) -> np.ndarray:
    """(N, T, 4) centre x, y, yaw and speed of every agent turning at a constant rate, at increasing `times_s`,
    having travelled `distance` (N, T) at `speed` (N, T)."""
    course = np.arctan2(velocity[:, 1], velocity[:, 0])
    turn = yaw_rate[:, None] * times_s[None]  # (N, T)
    # Integrate in small steps: exact enough and free of the yaw_rate -> 0 singularity.
    dt = np.diff(np.concatenate([[0.0], times_s]))
    mid_course = course[:, None] + turn - yaw_rate[:, None] * dt[None] / 2
    step = np.diff(np.concatenate([np.zeros((len(distance), 1)), distance], axis=1), axis=1)
    direction = np.stack([np.cos(mid_course), np.sin(mid_course)], -1)
    xy = agents.boxes[:, None, :2] + np.cumsum(step[..., None] * direction, axis=1)
    yaw = agents.boxes[:, 2, None] + turn
    return np.concatenate([xy, yaw[..., None], speed[..., None]], axis=-1)


def _project_on_segments(rel: np.ndarray, ab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points relative to segment starts (..., 2) and the segments' vectors (..., 2), broadcast: where each
    point projects along its segment (...,), 0..1, and its distance to the segment (...,) m."""
    t = np.clip((rel * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12), 0.0, 1.0)
    return t, np.linalg.norm(rel - t[..., None] * ab, axis=-1)


class RoadMap:
    """What the expert reads of the static map: the drivable area, prepared for point tests (a copy: the
    map's own stays untouched), and the lane centerlines as flat segments and as a lane graph."""

    def __init__(self, static_map: StaticMap, successor_gap_m: float, successor_angle_rad: float,
                 merge_gap_m: float = 0.0):
        self.drivable_area = shapely.from_wkb(shapely.to_wkb(static_map.drivable_area))
        shapely.prepare(self.drivable_area)
        self._lanes = [line.points_xy_m for line in static_map.centerlines() if len(line.points_xy_m) >= 2]
        # Every lane's segments, flat: start, end, lane, arclength of the start along the lane.
        self._a = np.concatenate([p[:-1] for p in self._lanes]) if self._lanes else np.zeros((0, 2))
        self._b = np.concatenate([p[1:] for p in self._lanes]) if self._lanes else np.zeros((0, 2))
        self._lane = np.concatenate([np.full(len(p) - 1, i) for i, p in enumerate(self._lanes)]).astype(int) \
            if self._lanes else np.zeros(0, dtype=int)
        self._s0 = np.concatenate([polyline_arclength(p)[:-1] for p in self._lanes]) if self._lanes else np.zeros(0)
        self._ab = self._b - self._a  # each segment's vector
        self._box_lo, self._box_hi = np.minimum(self._a, self._b), np.maximum(self._a, self._b)  # its bounding box
        self.heading = np.arctan2(self._ab[:, 1], self._ab[:, 0])
        # Lane B continues lane A where it starts at A's end, or a little ahead of it and heading about
        # the same way (highway-env's roundabout leaves gaps of metres between its entries, exits and
        # ring); not where it only starts beside A's end (the next lane over).
        self._successors = []
        for p in self._lanes:
            end_heading = heading(p[-1] - p[-2])
            self._successors.append([
                j for j, q in enumerate(self._lanes)
                if np.linalg.norm(q[0] - p[-1]) <= JOINED_M
                or (np.linalg.norm(q[0] - p[-1]) <= successor_gap_m
                    and abs(wrap_angle(heading(q[0] - p[-1]) - end_heading)) <= successor_angle_rad
                    and abs(wrap_angle(heading(q[1] - q[0]) - end_heading)) <= 2 * successor_angle_rad)])
        # A lane that ends with nothing ahead (an acceleration lane) merges into the nearest parallel
        # lane starting beside its end: highway-env then steers its cars there, whether or not the
        # gap is safe, so the merge must be foreseen.
        for i, p in enumerate(self._lanes):
            if self._successors[i] or merge_gap_m <= 0.0:
                continue
            end_heading = heading(p[-1] - p[-2])
            beside = [(float(np.linalg.norm(q[0] - p[-1])), j) for j, q in enumerate(self._lanes)
                      if j != i and np.linalg.norm(q[0] - p[-1]) <= merge_gap_m
                      and abs(wrap_angle(heading(q[1] - q[0]) - end_heading)) <= successor_angle_rad]
            if beside:
                self._successors[i] = [min(beside)[1]]
        self._lane_length_m = [float(polyline_arclength(p)[-1]) for p in self._lanes]
        self._routes_cache: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    def junctions(self, path: np.ndarray, half_width_m: float, min_angle_rad: float, on_lane_m: float,
                  count: int) -> np.ndarray:
        """(K,) bool: the junctions on the first `count` path points. A junction runs from the start of the
        lane the path is on where a lane at more than `min_angle_rad` to the path first passes within
        `half_width_m` of it, to where no such lane does any more."""
        marked = np.zeros(len(path), dtype=bool)
        n = min(count, len(path))
        if n < 2 or not len(self._a):
            return marked
        d = np.gradient(path[:n], axis=0)
        heading = np.arctan2(d[:, 1], d[:, 0])
        # Only segments within reach of the path's box can be within either distance below of a path
        # point; the others would only add distances that pass neither test (the same answer).
        near = self._segments_near(path[:n], max(half_width_m, on_lane_m))
        a, ab = self._a[near], self._ab[near]
        t, distance = _project_on_segments(path[:n, None, :] - a[None], ab)  # (n, M') each
        angle = np.abs(wrap_angle(heading[:, None] - self.heading[near][None]))
        crossed = ((distance <= half_width_m) & (angle > min_angle_rad) & (np.pi - angle > min_angle_rad)).any(axis=1)
        marked[:n] = crossed
        for first in np.flatnonzero(crossed & ~np.concatenate([[False], crossed[:-1]])):
            along = np.where(angle[first] < min_angle_rad, distance[first], np.inf)
            segment = int(np.argmin(along))
            if along[segment] <= on_lane_m:  # back to where the path's lane into the junction begins
                lane_start = self._lanes[self._lane[near[segment]]][0]
                entry = int(np.argmin(np.linalg.norm(path[: first + 1] - lane_start, axis=1)))
                marked[entry:first] = True
        return marked

    def _segments_near(self, points: np.ndarray, reach_m: float) -> np.ndarray:
        """Indices (ascending) of the segments whose bounding box comes within `reach_m` (plus 1e-6 m, for
        rounding) of the points' (K, 2) bounding box: every segment within `reach_m` of some point."""
        lo, hi = points.min(axis=0) - reach_m - NEAR_SLACK_M, points.max(axis=0) + reach_m + NEAR_SLACK_M
        return np.flatnonzero(((self._box_hi >= lo) & (self._box_lo <= hi)).all(axis=1))

    def nearest_segments(self, xy: np.ndarray, yaw: np.ndarray, max_offset_m: float,
                         max_heading_error_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For points (N, 2) heading `yaw` (N,): the nearest segment (N,) among those within `max_offset_m`
        and heading within `max_heading_error_rad` (the first of equally near ones), whether there is one
        (N,) bool, and where along it the point projects (N,), 0..1 (0 and 0 where there is none). Distances are computed only for the
        (point, segment) pairs whose box test leaves them within `max_offset_m` (plus a rounding slack):
        every other pair is farther, so it could not be chosen."""
        n = len(xy)
        reach = max_offset_m + NEAR_SLACK_M
        pair = ((xy[:, None, :] >= self._box_lo[None] - reach) & (xy[:, None, :] <= self._box_hi[None] + reach)).all(axis=-1)
        point_of, segment_of = np.nonzero(pair)  # (P,) each
        t_p, distance_p = _project_on_segments(xy[point_of] - self._a[segment_of], self._ab[segment_of])
        aligned = np.abs(wrap_angle(yaw[point_of] - self.heading[segment_of])) < max_heading_error_rad
        keep = aligned & (distance_p <= max_offset_m)
        point_of, segment_of, t_p, distance_p = point_of[keep], segment_of[keep], t_p[keep], distance_p[keep]
        # per point the nearest, the lowest segment index among equally near ones (as an argmin over all)
        order = np.lexsort((segment_of, distance_p, point_of))
        first = order[np.r_[True, point_of[order][1:] != point_of[order][:-1]]] if len(order) else order
        nearest, found, t = np.zeros(n, dtype=int), np.zeros(n, dtype=bool), np.zeros(n)
        nearest[point_of[first]], found[point_of[first]], t[point_of[first]] = segment_of[first], True, t_p[first]
        return nearest, found, t

    def lane_futures(self, agents, eligible: np.ndarray, times: np.ndarray, travelled: np.ndarray, speed: np.ndarray,
                     max_heading_error_rad: float, max_offset_m: float, max_routes: int,
                     lane_change_heading_rad: float | None = None) -> list[np.ndarray | None]:
        """Per agent, (H, T, 4) centre x, y, yaw and speed at `times`, having driven `travelled` (N, T) at `speed`
        (N, T) along each of up to `max_routes` ways through the lane graph from the lane it is on; None for
        one on no lane (or not `eligible`). On a lane: its centerline within `max_offset_m`, heading within
        `max_heading_error_rad`. With `lane_change_heading_rad`, an agent on a lane heading off it by more
        than that (a lane change under way) also gets one hypothesis straight along its heading."""
        out: list[np.ndarray | None] = [None] * len(agents)
        if not len(agents) or not len(self._a):
            return out
        xy, yaw = agents.boxes[:, :2], agents.boxes[:, 2]
        nearest, on_lane, t = self.nearest_segments(xy, yaw, max_offset_m, max_heading_error_rad)
        for j in np.flatnonzero(eligible & on_lane):
            m = nearest[j]
            s_start = self._s0[m] + t[j] * np.linalg.norm(self._ab[m])
            s_at = s_start + travelled[j]
            futures = []
            for route in self._routes(int(self._lane[m]), float(s_at[-1]), max_routes):
                points, s_points, s_middles, heading = self._route_polyline(route)
                course = np.interp(s_at, s_middles, heading)
                futures.append(np.concatenate([along_polyline(points, s_points, s_at), course[:, None],
                                               speed[j, :, None]], axis=1))
            if lane_change_heading_rad is not None and abs(float(wrap_angle(yaw[j] - self.heading[m]))) > lane_change_heading_rad:
                direction = np.array([np.cos(yaw[j]), np.sin(yaw[j])])
                straight = xy[j] + travelled[j][:, None] * direction
                futures.append(np.concatenate([straight, np.full((len(times), 1), yaw[j]), speed[j, :, None]], axis=1))
            out[j] = np.stack(futures)
        return out

    def _routes(self, lane: int, reach_m: float, max_routes: int) -> list[tuple[int, ...]]:
        """Lane sequences from `lane` through its successors, each until it is `reach_m` long or ends."""
        done, todo = [], [((lane,), self._lane_length_m[lane])]
        while todo:
            route, length = todo.pop(0)
            nxt = self._successors[route[-1]]
            if length >= reach_m or not nxt or len(done) + len(todo) + len(nxt) > max_routes:
                done.append(route)
                continue
            todo += [(route + (k,), length + self._lane_length_m[k]) for k in nxt]
        return done

    def _route_polyline(self, route: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """A route's points, their arclengths, its segments' middle arclengths and unwrapped headings."""
        if route not in self._routes_cache:
            points = np.concatenate([self._lanes[k] for k in route])
            keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6])
            points = points[keep]
            s_points = polyline_arclength(points)
            heading = np.unwrap(np.arctan2(np.diff(points[:, 1]), np.diff(points[:, 0])))
            self._routes_cache[route] = (points, s_points, 0.5 * (s_points[:-1] + s_points[1:]), heading)
        return self._routes_cache[route]
