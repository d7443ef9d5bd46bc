"""Where the ego is on the map: the lane it drives in, and whether it spans several lanes.

Backend-independent: works on the `StaticMap` centerlines (with their widths and road ids).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from envs.geometry import box_corners, polyline_arclength, wrap_angle
from envs.scene import StaticMap

LANE_HEADING_TOLERANCE_RAD = np.pi / 2  # a lane counts as "the ego's" only if not opposing its heading
CORNER_REACH_SLACK_M = 1e-6  # beyond half the ego's diagonal, for rounding, when preselecting segments
# `query` looks only at the segments filed under the grid cell of the ego's centre: each segment is filed
# under every cell its bounding box, widened by half its lane width plus GRID_MARGIN_M, touches. That
# holds every segment the answer can depend on while the ego's reach (half its diagonal) stays within
# half the margin (beyond: every segment, as without the grid).
GRID_CELL_M = 20.0
GRID_MARGIN_M = 8.0
_NO_SEGMENTS = np.zeros(0, dtype=np.int64)  # a grid cell no segment is filed under


@dataclass(frozen=True)
class LaneQuery:
    heading_rad: float  # driving direction of the lane under the ego centre; NaN if none
    in_multiple_lanes: bool  # ego corners lie in two or more lanes of one road (changing lanes)
    speed_limit_mps: float  # of that lane; NaN if none


class LaneLocator:
    """Vectorised point-to-centerline queries over all segments of the map's centerlines."""

    def __init__(self, static_map: StaticMap):
        self.static_map = static_map
        a, b, lane, s0, width, heading = [], [], [], [], [], []
        self._roads: list[str] = []
        self._limits: list[float] = []
        for k, line in enumerate(static_map.centerlines()):
            pts = line.points_xy_m
            if len(pts) < 2:
                continue
            s = polyline_arclength(pts)
            a.append(pts[:-1]), b.append(pts[1:]), s0.append(s[:-1])
            lane.append(np.full(len(pts) - 1, k))
            width.append(np.full(len(pts) - 1, line.lane_width_m))
            d = np.diff(pts, axis=0)
            heading.append(np.arctan2(d[:, 1], d[:, 0]))
            self._roads.append(line.road_id or line.element_id)
            self._limits.append(line.speed_limit_mps)
        empty = np.zeros((0, 2))
        self._a = np.concatenate(a) if a else empty
        self._b = np.concatenate(b) if b else empty
        self._lane = np.concatenate(lane) if lane else np.zeros(0, int)
        self._width = np.concatenate(width) if width else np.zeros(0)
        self._heading = np.concatenate(heading) if heading else np.zeros(0)
        self._first = np.concatenate([[True], self._lane[1:] != self._lane[:-1]]) if len(self._lane) else np.zeros(0, bool)
        self._last = np.concatenate([self._lane[1:] != self._lane[:-1], [True]]) if len(self._lane) else np.zeros(0, bool)
        self._ab = self._b - self._a  # (S, 2), static: computed once, not at every tick
        self._length = np.maximum(np.linalg.norm(self._ab, axis=1), 1e-9)
        self._grid = self._file_segments()
        self._cells: dict[tuple[int, int] | None, _Segments] = {}  # a grid cell's segments (None: all)

    def _file_segments(self) -> dict[tuple[int, int], np.ndarray]:
        """Grid cell (ix, iy) -> the ascending indices of the segments filed under it (`GRID_CELL_M`)."""
        if not len(self._a):
            return {}
        pad = (self._width / 2.0 + GRID_MARGIN_M)[:, None]
        lo = np.floor((np.minimum(self._a, self._b) - pad) / GRID_CELL_M).astype(np.int64)
        hi = np.floor((np.maximum(self._a, self._b) + pad) / GRID_CELL_M).astype(np.int64)
        cells: dict[tuple[int, int], list[int]] = {}
        for k, ((x0, y0), (x1, y1)) in enumerate(zip(lo.tolist(), hi.tolist())):
            for ix in range(x0, x1 + 1):
                for iy in range(y0, y1 + 1):
                    cells.setdefault((ix, iy), []).append(k)
        return {cell: np.array(ks, dtype=np.int64) for cell, ks in cells.items()}

    def _cell_of(self, centre: np.ndarray, reach_m: float) -> tuple[int, int] | None:
        """The grid cell whose segments `query` must test for an ego centred at `centre` (2,) with this
        reach; None: all segments."""
        if self._grid is None or 2.0 * reach_m > GRID_MARGIN_M:
            return None
        ix, iy = np.floor(centre / GRID_CELL_M).astype(np.int64).tolist()
        return ix, iy

    def _inside(self, points: np.ndarray, segments: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Q, 2) points -> (Q, S') bool 'point lies on segment's lane strip', (Q, S') |lateral| m and (Q, S')
        along m, over the segments `segments` (S' indices; None: all S)."""
        return _strip_test(points, self._segments(segments))

    def _best_segments(self, inside: np.ndarray, yaws: np.ndarray, segments: np.ndarray | None = None) -> np.ndarray:
        """(Q,) index of the segment each point lies on (`_inside`'s (Q, S') mask over `segments`, ascending;
        None: all S), -1 where none: among lanes under a point (overlaps in junctions), the one best matching
        the heading `yaws` (Q,), a lane not opposing it first."""
        cols = np.flatnonzero(inside.any(0))  # only segments holding some point (a few of the map's)
        if not len(cols):
            return np.full(len(inside), -1)
        index = cols if segments is None else segments[cols]
        diff = np.abs(wrap_angle(self._heading[index][None] - np.asarray(yaws, dtype=np.float64)[:, None]))
        rank = np.where(inside[:, cols], diff + np.where(diff <= LANE_HEADING_TOLERANCE_RAD, 0.0, 2.0 * np.pi), np.inf)
        best = rank.argmin(-1)  # (Q,) the lowest index among equals, as before
        return np.where(np.isfinite(rank[np.arange(len(best)), best]), index[best], -1)

    def headings(self, points: np.ndarray, yaws: np.ndarray) -> np.ndarray:
        """(Q,) driving direction of the lane under each point (Q, 2) for a vehicle heading `yaws` (Q,), as
        `query` picks it; NaN where no lane holds the point."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(self._a) == 0:
            return np.full(len(points), np.nan)
        best = self._best_segments(self._inside(points)[0], yaws)
        return np.where(best >= 0, self._heading[best], np.nan)

    def query(self, ego_box: np.ndarray) -> LaneQuery:
        if len(self._a) == 0:
            return LaneQuery(float("nan"), False, float("nan"))
        ego_box = np.asarray(ego_box, dtype=np.float64)
        # A corner lies within half the box's diagonal of the centre: the grid cell of the centre holds every
        # segment whose strip can hold the centre or a corner (the same answer as testing every segment).
        reach = 0.5 * float(np.hypot(ego_box[3], ego_box[4])) + CORNER_REACH_SLACK_M
        cell_key = self._cell_of(ego_box[:2], reach)
        candidates = None if cell_key is None else self._grid.get(cell_key, _NO_SEGMENTS)
        cell = self._cells.get(cell_key)
        if cell is None:  # gathered once per cell
            cell = self._cells[cell_key] = self._segments(candidates)
        # the centre (row 0) and the four corners, tested in one go
        points = np.concatenate([ego_box[None, :2], box_corners(ego_box)])
        inside = _strip_test(points, cell)[0]
        best = int(self._best_segments(inside[:1], ego_box[2:3], candidates)[0])
        if best >= 0:
            heading = float(self._heading[best])
            limit = float(self._limits[self._lane[best]])
        else:
            heading, limit = float("nan"), float("nan")
        aligned = np.abs(wrap_angle(cell.heading - ego_box[2])) <= LANE_HEADING_TOLERANCE_RAD
        lanes_hit = np.unique(cell.lane[inside[1:].any(axis=0) & aligned])
        roads = [self._roads[k] for k in lanes_hit]
        multiple = len(roads) != len(set(roads))
        return LaneQuery(heading, multiple, limit)

    def _segments(self, indices: np.ndarray | None) -> "_Segments":
        """The segments at `indices` (None: all)."""
        sel = slice(None) if indices is None else indices
        return _Segments(self._a[sel], self._ab[sel], self._length[sel], self._first[sel], self._last[sel],
                         self._width[sel], self._heading[sel], self._lane[sel])

    def query_every_segment(self, ego_box: np.ndarray) -> LaneQuery:
        """`query` without the grid (every segment tested): the reference it is checked against."""
        grid, self._grid = self._grid, None
        try:
            return self.query(ego_box)
        finally:
            self._grid = grid


class _Segments(NamedTuple):
    """Centerline segments, (S',) each: start (S', 2), vector (S', 2), length m, first / last of their lane,
    lane width m, heading rad, lane index."""

    a: np.ndarray
    ab: np.ndarray
    length: np.ndarray
    first: np.ndarray
    last: np.ndarray
    width: np.ndarray
    heading: np.ndarray
    lane: np.ndarray


def _strip_test(points: np.ndarray, seg: _Segments) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q, 2) points against S' segments: (Q, S') 'the point lies on the segment's lane strip', |lateral| m
    and along m."""
    rel = points[:, None, :] - seg.a[None]  # (Q, S', 2)
    along = (rel * seg.ab).sum(-1) / seg.length  # (Q, S')
    lateral = np.abs(seg.ab[:, 0] * rel[..., 1] - seg.ab[:, 1] * rel[..., 0]) / seg.length
    # A point belongs to the segment whose foot lies on it; ends open so consecutive lanes
    # of a route do not both claim the point at their joint.
    on_segment = (along >= 0.0) & (along < seg.length)
    on_segment |= (along < 0.0) & seg.first & (along > -1e-6)
    on_segment |= (along >= seg.length) & seg.last & (along < seg.length + 1e-6)
    return on_segment & (lateral <= seg.width / 2.0), lateral, along


class RouteTracker:
    """Ego progress along the route, searched near the last value so loops do not make it jump."""

    SEARCH_BACK_M = 5.0
    SEARCH_AHEAD_M = 40.0

    def __init__(self, route_points_xy: np.ndarray, start_xy: np.ndarray):
        self._pts = np.asarray(route_points_xy, dtype=np.float64)
        self._s = polyline_arclength(self._pts)
        self._a = self._pts[:-1]
        self._ab = self._pts[1:] - self._a
        self._seg_len = np.maximum(np.linalg.norm(self._ab, axis=1), 1e-12)
        self.progress_m = self._project(np.asarray(start_xy, dtype=np.float64), window=False)

    def _project(self, xy: np.ndarray, window: bool = True) -> float:
        # With the window, only the segments whose arclength span meets it: a point's projection onto a
        # segment lies within the segment's span, so the others would be masked out anyway.
        lo, hi = 0, len(self._a)
        if window:
            lo = max(int(np.searchsorted(self._s, self.progress_m - self.SEARCH_BACK_M, side="left")) - 1, 0)
            hi = min(int(np.searchsorted(self._s, self.progress_m + self.SEARCH_AHEAD_M, side="right")), len(self._a))
        a, ab, seg_len = self._a[lo:hi], self._ab[lo:hi], self._seg_len[lo:hi]
        t = np.clip(((xy - a) * ab).sum(1) / seg_len**2, 0.0, 1.0)
        s = self._s[lo:hi] + t * seg_len
        d2 = ((a + t[:, None] * ab - xy) ** 2).sum(1)
        if window:
            outside = (s < self.progress_m - self.SEARCH_BACK_M) | (s > self.progress_m + self.SEARCH_AHEAD_M)
            d2 = np.where(outside, np.inf, d2)
            if not np.isfinite(d2).any():
                return self.progress_m
        return float(s[int(np.argmin(d2))])

    def update(self, xy: np.ndarray) -> float:
        self.progress_m = self._project(np.asarray(xy, dtype=np.float64))
        return self.progress_m
