"""Occupancy-grid collision rate (ST-P3 / UniAD / VAD protocol).

At each future step the ground-truth agent boxes are rasterised into a BEV grid, x and y in
[-50 m, 50 m) at 0.5 m (200 x 200 cells). Rasterisation rule: a cell is occupied if its centre
lies inside (or on the edge of) an agent box. The ego box (4.084 m x 1.85 m) is centred 0.5 m
ahead (+x) of the waypoint and is NOT rotated with the planned heading; the cells under it are
those whose centre lies inside it (same rule).

- ``obj_col``: the cell containing the waypoint is occupied.
- ``obj_box_col``: any cell under the ego box is occupied.

Steps where the ground-truth ego waypoint collides under the same test (``obj_col`` for
``obj_col``, ``obj_box_col`` for ``obj_box_col``) are excluded from the rate. Only the cells the
ego can touch are evaluated, which gives the same result as testing against a full raster.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.geometry import box_corners
from eval.metrics.open_loop.common import (
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    check_agents,
    check_plans,
    check_valid,
    summarise_horizon,
)

BEV_MIN_M = -50.0  # grid lower edge, x and y
BEV_MAX_M = 50.0  # grid upper edge (exclusive)
BEV_RESOLUTION_M = 0.5  # cell side
EGO_CENTRE_AHEAD_M = 0.5  # ego box centre ahead of the waypoint, along +x (not rotated)
INSIDE_TOL_M = 1e-9  # cell centres on a box edge count as inside


@dataclass(frozen=True)
class BevGrid:
    min_m: float = BEV_MIN_M
    max_m: float = BEV_MAX_M
    resolution_m: float = BEV_RESOLUTION_M

    @property
    def num_cells(self) -> int:
        return int(round((self.max_m - self.min_m) / self.resolution_m))

    def cell_index(self, coord_m: np.ndarray) -> np.ndarray:
        """(...,) coordinate -> (...,) int cell index (may be outside [0, num_cells))."""
        return np.floor((np.asarray(coord_m, dtype=np.float64) - self.min_m) / self.resolution_m).astype(np.int64)

    def cell_centre(self, index: np.ndarray) -> np.ndarray:
        return self.min_m + (np.asarray(index, dtype=np.float64) + 0.5) * self.resolution_m

    def in_grid(self, index: np.ndarray) -> np.ndarray:
        return (index >= 0) & (index < self.num_cells)


@dataclass(frozen=True)
class OccupancyEgo:
    length_m: float = EGO_LENGTH_M
    width_m: float = EGO_WIDTH_M
    centre_ahead_m: float = EGO_CENTRE_AHEAD_M


def points_in_boxes(points_xy: np.ndarray, boxes: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(P, 2) points, (N, 5) boxes, (N,) mask -> (P,) bool: inside (edge included) any valid box."""
    d = points_xy[:, None, :] - boxes[None, :, :2]  # (P, N, 2)
    c, s = np.cos(boxes[:, 2]), np.sin(boxes[:, 2])  # (N,)
    lon = d[..., 0] * c + d[..., 1] * s  # (P, N)
    lat = -d[..., 0] * s + d[..., 1] * c
    inside = (np.abs(lon) <= boxes[:, 3] / 2.0 + INSIDE_TOL_M) & (np.abs(lat) <= boxes[:, 4] / 2.0 + INSIDE_TOL_M)
    return (inside & valid[None, :]).any(axis=1)


def rasterise_boxes(boxes: np.ndarray, valid: np.ndarray | None = None, grid: BevGrid = BevGrid()) -> np.ndarray:
    """(N, 5) ego-frame boxes -> (C, C) bool occupancy, indexed [x_cell, y_cell].

    A cell is occupied if its centre lies inside a valid box (edges included).
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    valid = np.ones(len(boxes), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    n = grid.num_cells
    occupancy = np.zeros((n, n), dtype=bool)
    for box, ok in zip(boxes, valid):
        if not ok:
            continue
        corners = box_corners(box)  # (4, 2)
        lo = np.clip(grid.cell_index(corners.min(axis=0)), 0, n - 1)
        hi = np.clip(grid.cell_index(corners.max(axis=0)), 0, n - 1)
        ix, iy = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        centres = np.stack([grid.cell_centre(ix.ravel()), grid.cell_centre(iy.ravel())], axis=-1)
        hit = points_in_boxes(centres, box[None, :], np.ones(1, dtype=bool))
        occupancy[ix.ravel()[hit], iy.ravel()[hit]] = True
    return occupancy


def _ego_cell_offsets(grid: BevGrid, half_m: float) -> np.ndarray:
    """Candidate cell offsets from the lowest touched cell that can hold a centre within +-half_m."""
    return np.arange(int(np.ceil(2.0 * half_m / grid.resolution_m)) + 2)


def occupancy_collision_flags(
    plans: np.ndarray,
    agent_boxes: np.ndarray,
    agent_valid: np.ndarray | None = None,
    grid: BevGrid = BevGrid(),
    ego: OccupancyEgo = OccupancyEgo(),
) -> tuple[np.ndarray, np.ndarray]:
    """Per-step collision flags.

    plans: (B, 6, 2) ego-frame waypoints. agent_boxes: (B, 6, N, 5) ground-truth agent boxes at
    the waypoint times (vehicles and pedestrians; mask out the rest). agent_valid: (B, 6, N).
    Returns (obj_col, obj_box_col), each (B, 6) bool.
    """
    plans = check_plans(plans)
    batch = plans.shape[0]
    boxes, valid = check_agents(agent_boxes, agent_valid, batch)
    steps = plans.shape[1]
    obj_col = np.zeros((batch, steps), dtype=bool)
    obj_box_col = np.zeros((batch, steps), dtype=bool)
    half_l, half_w = ego.length_m / 2.0, ego.width_m / 2.0
    off_x, off_y = _ego_cell_offsets(grid, half_l), _ego_cell_offsets(grid, half_w)
    for b in range(batch):
        for t in range(steps):
            if not valid[b, t].any():
                continue
            x, y = plans[b, t]
            # obj_col: the cell containing the waypoint.
            ix, iy = grid.cell_index(x), grid.cell_index(y)
            if grid.in_grid(ix) and grid.in_grid(iy):
                centre = np.array([[grid.cell_centre(ix), grid.cell_centre(iy)]])
                obj_col[b, t] = points_in_boxes(centre, boxes[b, t], valid[b, t])[0]
            # obj_box_col: cells whose centre lies in the axis-aligned ego box.
            cx, cy = x + ego.centre_ahead_m, y
            cand_x = grid.cell_index(cx - half_l) + off_x  # (Kx,)
            cand_y = grid.cell_index(cy - half_w) + off_y  # (Ky,)
            cand_x = cand_x[grid.in_grid(cand_x) & (np.abs(grid.cell_centre(cand_x) - cx) <= half_l + INSIDE_TOL_M)]
            cand_y = cand_y[grid.in_grid(cand_y) & (np.abs(grid.cell_centre(cand_y) - cy) <= half_w + INSIDE_TOL_M)]
            if cand_x.size == 0 or cand_y.size == 0:
                continue
            gx, gy = np.meshgrid(grid.cell_centre(cand_x), grid.cell_centre(cand_y), indexing="ij")
            centres = np.stack([gx.ravel(), gy.ravel()], axis=-1)  # (Kx * Ky, 2)
            obj_box_col[b, t] = points_in_boxes(centres, boxes[b, t], valid[b, t]).any()
    return obj_col, obj_box_col


def occupancy_collisions(
    plans: np.ndarray,
    gt_plans: np.ndarray,
    agent_boxes: np.ndarray,
    agent_valid: np.ndarray | None = None,
    gt_valid: np.ndarray | None = None,
    grid: BevGrid = BevGrid(),
    ego: OccupancyEgo = OccupancyEgo(),
) -> dict:
    """Occupancy collision rates (fractions in [0, 1]).

    Returns {"obj_col": {"per_step": {"obj_col_1s", ..., "obj_col_avg"}, "running_mean": {...}},
    "obj_box_col": {...}, "gt_obj_col": {...}, "gt_obj_box_col": {...}}. The "gt_" entries are
    the ground-truth audit: the logged trajectory's own rate (masked by gt_valid only).
    The planned rates exclude steps where the ground truth collides under the same test and
    steps where gt_valid (B, 6) is False.
    """
    plans = check_plans(plans)
    gt_plans = check_plans(gt_plans, "gt_plans")
    valid = check_valid(gt_valid, plans.shape[0])
    obj_col, obj_box_col = occupancy_collision_flags(plans, agent_boxes, agent_valid, grid, ego)
    gt_obj_col, gt_obj_box_col = occupancy_collision_flags(gt_plans, agent_boxes, agent_valid, grid, ego)
    return {
        "obj_col": summarise_horizon(obj_col, valid & ~gt_obj_col, "obj_col"),
        "obj_box_col": summarise_horizon(obj_box_col, valid & ~gt_obj_box_col, "obj_box_col"),
        "gt_obj_col": summarise_horizon(gt_obj_col, valid, "obj_col"),
        "gt_obj_box_col": summarise_horizon(gt_obj_box_col, valid, "obj_box_col"),
    }
