"""Occupancy-grid collision rate (ST-P3 / UniAD / VAD protocol).

At each future step the ground-truth agent boxes are rasterised into a BEV grid, x and y in
[-50 m, 50 m) at 0.5 m (200 x 200 cells). The ego box (4.084 m x 1.85 m) is centred 0.5 m ahead
(+x) of the waypoint and is NOT rotated with the planned heading; the cells under it are those
whose centre lies inside it (edges included), in every convention.

Rasterisation rule of the agent boxes (``PlanningConvention.occupancy_raster``):

- ``cell_centre_in_box`` (ours): a cell is occupied if its centre lies inside (or on the edge of)
  an agent box; a box smaller than a cell can occupy no cell.
- ``polygon_fill`` (ST-P3 / UniAD / VAD's cv2.fillPoly, as we understand it): the box corners are
  rounded to the nearest cell (cell i has integer coordinate i at its centre) and every cell
  inside or on the edge of that integer polygon is occupied, so a box in the grid always marks at
  least one cell.

- ``obj_col``: the cell containing the waypoint is occupied.
- ``obj_box_col``: any cell under the ego box is occupied.

Steps where the ground-truth ego waypoint collides are masked (`conventions.gt_masked`): ours
masks ``obj_col`` by the ground truth's ``obj_col`` and ``obj_box_col`` by its ``obj_box_col`` and
drops masked steps from the denominator; the published code masks both by the box test and
counts masked steps as non-collisions. Only the cells the ego can touch are evaluated, which
gives the same result as testing against a full raster.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.geometry import box_corners
from eval.metrics.open_loop.common import (
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    HorizonSums,
    check_agents,
    check_plans,
    check_valid,
    horizon_columns,
)
from eval.metrics.open_loop.conventions import (
    BOX_TEST,
    CELL_CENTRE,
    OURS,
    POLYGON_FILL,
    PlanningConvention,
    gt_masked,
    sample_valid,
)
from eval.metrics.spec import MetricSpec

OBJ_COL_SPEC = MetricSpec(name="obj_col", tier="open_loop", columns=horizon_columns("obj_col", "obj_col", "%"),
                          depends_on=("plan", "agent boxes at the future ticks", "ego_future_valid"))
OBJ_BOX_COL_SPEC = MetricSpec(name="obj_box_col", tier="open_loop",
                              columns=horizon_columns("obj_box_col", "obj_box_col", "%"),
                              depends_on=("plan", "agent boxes at the future ticks", "ego_future_valid"))

BEV_MIN_M = -50.0  # grid lower edge, x and y
BEV_MAX_M = 50.0  # grid upper edge (exclusive)
BEV_RESOLUTION_M = 0.5  # cell side
EGO_CENTRE_AHEAD_M = 0.5  # ego box centre ahead of the waypoint, along +x (not rotated)
INSIDE_TOL_M = 1e-9  # cell centres on a box edge count as inside
_CHUNK_ELEMENTS = 200_000  # (samples x steps x cells x agents) per vectorised chunk: bounds the memory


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

    def nearest_cell(self, coord_m: np.ndarray) -> np.ndarray:
        """(...,) coordinate -> (...,) int index of the cell whose centre is nearest (polygon-fill vertices)."""
        return np.rint((np.asarray(coord_m, dtype=np.float64) - self.min_m) / self.resolution_m - 0.5).astype(np.int64)

    def in_grid(self, index: np.ndarray) -> np.ndarray:
        return (index >= 0) & (index < self.num_cells)


@dataclass(frozen=True)
class OccupancyEgo:
    length_m: float = EGO_LENGTH_M
    width_m: float = EGO_WIDTH_M
    centre_ahead_m: float = EGO_CENTRE_AHEAD_M


def points_in_boxes(points_xy: np.ndarray, boxes: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(..., P, 2) points, (..., N, 5) boxes, (..., N) mask -> (..., P) bool: inside (edge included) any valid box."""
    d = points_xy[..., :, None, :] - boxes[..., None, :, :2]  # (..., P, N, 2)
    c, s = np.cos(boxes[..., 2]), np.sin(boxes[..., 2])  # (..., N)
    c, s = c[..., None, :], s[..., None, :]
    lon = d[..., 0] * c + d[..., 1] * s  # (..., P, N)
    lat = -d[..., 0] * s + d[..., 1] * c
    inside = (np.abs(lon) <= boxes[..., None, :, 3] / 2.0 + INSIDE_TOL_M) & (
        np.abs(lat) <= boxes[..., None, :, 4] / 2.0 + INSIDE_TOL_M)
    return (inside & valid[..., None, :]).any(axis=-1)


def cells_in_filled_polygons(cells: np.ndarray, boxes: np.ndarray, valid: np.ndarray, grid: BevGrid) -> np.ndarray:
    """(..., P, 2) int cell indices, (..., N, 5) boxes, (..., N) mask -> (..., P) bool (polygon-fill rule).

    The corners are rounded to the nearest cell; a cell is filled when it lies inside or on the
    edge of that convex integer polygon (exact integer cross products). A polygon that rounds to
    a segment or a point fills the cells on it, so a valid box always fills at least one cell.
    """
    v = grid.nearest_cell(box_corners(boxes))  # (..., N, 4, 2)
    e = np.roll(v, -1, axis=-2) - v  # (..., N, 4, 2) edges
    r = cells[..., :, None, None, :] - v[..., None, :, :, :]  # (..., P, N, 4, 2)
    cross = e[..., None, :, :, 0] * r[..., 1] - e[..., None, :, :, 1] * r[..., 0]  # (..., P, N, 4)
    inside = (cross >= 0).all(axis=-1) | (cross <= 0).all(axis=-1)
    lo, hi = v.min(axis=-2), v.max(axis=-2)  # (..., N, 2)
    in_box = ((cells[..., :, None, :] >= lo[..., None, :, :]) & (cells[..., :, None, :] <= hi[..., None, :, :])).all(-1)
    return (inside & in_box & valid[..., None, :]).any(axis=-1)


def _occupied(cells: np.ndarray, cell_ok: np.ndarray, boxes: np.ndarray, valid: np.ndarray, grid: BevGrid,
              raster: str) -> np.ndarray:
    """(B, T, P, 2) int cells, (B, T, P) mask, (B, T, N, 5) boxes, (B, T, N) -> (B, T) any occupied cell."""
    if raster == POLYGON_FILL:
        hit = cells_in_filled_polygons(cells, boxes, valid, grid)
    elif raster == CELL_CENTRE:
        hit = points_in_boxes(grid.cell_centre(cells), boxes, valid)
    else:
        raise ValueError(f"unknown occupancy raster {raster!r}; use {CELL_CENTRE!r} or {POLYGON_FILL!r}")
    return (hit & cell_ok).any(axis=-1)


def rasterise_boxes(boxes: np.ndarray, valid: np.ndarray | None = None, grid: BevGrid = BevGrid(),
                    raster: str = CELL_CENTRE) -> np.ndarray:
    """(N, 5) ego-frame boxes -> (C, C) bool occupancy, indexed [x_cell, y_cell] (rule `raster`, module doc)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    valid = np.ones(len(boxes), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    n = grid.num_cells
    occupancy = np.zeros((n, n), dtype=bool)
    for box, ok in zip(boxes, valid):
        if not ok:
            continue
        corners = box_corners(box)  # (4, 2)
        lo = np.clip(np.minimum(grid.cell_index(corners.min(axis=0)), grid.nearest_cell(corners.min(axis=0))), 0, n - 1)
        hi = np.clip(np.maximum(grid.cell_index(corners.max(axis=0)), grid.nearest_cell(corners.max(axis=0))), 0, n - 1)
        ix, iy = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        cells = np.stack([ix.ravel(), iy.ravel()], axis=-1)  # (P, 2)
        one = np.ones(1, dtype=bool)
        if raster == POLYGON_FILL:
            hit = cells_in_filled_polygons(cells, box[None, :], one, grid)
        elif raster == CELL_CENTRE:
            hit = points_in_boxes(grid.cell_centre(cells), box[None, :], one)
        else:
            raise ValueError(f"unknown occupancy raster {raster!r}; use {CELL_CENTRE!r} or {POLYGON_FILL!r}")
        occupancy[cells[hit, 0], cells[hit, 1]] = True
    return occupancy


def _ego_cell_offsets(grid: BevGrid, half_m: float) -> np.ndarray:
    """Candidate cell offsets from the lowest touched cell that can hold a centre within +-half_m."""
    return np.arange(int(np.ceil(2.0 * half_m / grid.resolution_m)) + 2)


def _ego_cells(plans: np.ndarray, grid: BevGrid, ego: OccupancyEgo) -> tuple[np.ndarray, np.ndarray]:
    """(B, T, 2) waypoints -> cells (B, T, K, 2) int under the unrotated ego box, mask (B, T, K)."""
    half_l, half_w = ego.length_m / 2.0, ego.width_m / 2.0
    cx, cy = plans[..., 0] + ego.centre_ahead_m, plans[..., 1]  # (B, T)
    ix = grid.cell_index(cx - half_l)[..., None] + _ego_cell_offsets(grid, half_l)  # (B, T, Kx)
    iy = grid.cell_index(cy - half_w)[..., None] + _ego_cell_offsets(grid, half_w)  # (B, T, Ky)
    ok_x = grid.in_grid(ix) & (np.abs(grid.cell_centre(ix) - cx[..., None]) <= half_l + INSIDE_TOL_M)
    ok_y = grid.in_grid(iy) & (np.abs(grid.cell_centre(iy) - cy[..., None]) <= half_w + INSIDE_TOL_M)
    kx, ky = ix.shape[-1], iy.shape[-1]
    cells = np.stack(np.broadcast_arrays(ix[..., :, None], iy[..., None, :]), axis=-1)  # (B, T, Kx, Ky, 2)
    ok = ok_x[..., :, None] & ok_y[..., None, :]
    return cells.reshape(plans.shape[:2] + (kx * ky, 2)), ok.reshape(plans.shape[:2] + (kx * ky,))


def occupancy_collision_flags(
    plans: np.ndarray,
    agent_boxes: np.ndarray,
    agent_valid: np.ndarray | None = None,
    grid: BevGrid = BevGrid(),
    ego: OccupancyEgo = OccupancyEgo(),
    raster: str = CELL_CENTRE,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-step collision flags.

    plans: (B, 6, 2) ego-frame waypoints. agent_boxes: (B, 6, N, 5) ground-truth agent boxes at
    the waypoint times (vehicles and pedestrians; mask out the rest). agent_valid: (B, 6, N).
    raster: the agent rasterisation rule (module docstring). Returns (obj_col, obj_box_col), each
    (B, 6) bool.
    """
    plans = check_plans(plans)
    batch, steps = plans.shape[:2]
    boxes, valid = check_agents(agent_boxes, agent_valid, batch)
    obj_col = np.zeros((batch, steps), dtype=bool)
    obj_box_col = np.zeros((batch, steps), dtype=bool)
    if boxes.shape[2] == 0:
        return obj_col, obj_box_col
    # obj_col: the cell containing the waypoint. obj_box_col: the cells under the unrotated ego box.
    point_cells = grid.cell_index(plans)[:, :, None, :]  # (B, T, 1, 2)
    point_ok = grid.in_grid(point_cells).all(axis=-1)  # (B, T, 1)
    box_cells, box_ok = _ego_cells(plans, grid, ego)  # (B, T, K, 2), (B, T, K)
    rows = max(1, _CHUNK_ELEMENTS // max(1, steps * box_cells.shape[2] * boxes.shape[2]))
    for lo in range(0, batch, rows):
        sl = slice(lo, lo + rows)
        obj_col[sl] = _occupied(point_cells[sl], point_ok[sl], boxes[sl], valid[sl], grid, raster)
        obj_box_col[sl] = _occupied(box_cells[sl], box_ok[sl], boxes[sl], valid[sl], grid, raster)
    return obj_col, obj_box_col


def occupancy_collision_sums(
    plans: np.ndarray,
    gt_plans: np.ndarray,
    agent_boxes: np.ndarray,
    agent_valid: np.ndarray | None = None,
    gt_valid: np.ndarray | None = None,
    grid: BevGrid = BevGrid(),
    ego: OccupancyEgo = OccupancyEgo(),
    convention: PlanningConvention = OURS,
) -> dict[str, HorizonSums]:
    """The per-waypoint sums and counts behind `occupancy_collisions` (same keys, `HorizonSums` values)."""
    plans = check_plans(plans)
    gt_plans = check_plans(gt_plans, "gt_plans")
    valid = sample_valid(check_valid(gt_valid, plans.shape[0]), convention)
    obj_col, obj_box_col = occupancy_collision_flags(plans, agent_boxes, agent_valid, grid, ego,
                                                     convention.occupancy_raster)
    gt_obj_col, gt_obj_box_col = occupancy_collision_flags(gt_plans, agent_boxes, agent_valid, grid, ego,
                                                           convention.occupancy_raster)
    obj_col_mask = gt_obj_box_col if convention.obj_col_gt_mask == BOX_TEST else gt_obj_col
    return {
        "obj_col": HorizonSums.of(*gt_masked(obj_col, obj_col_mask, valid, convention)),
        "obj_box_col": HorizonSums.of(*gt_masked(obj_box_col, gt_obj_box_col, valid, convention)),
        "gt_obj_col": HorizonSums.of(gt_obj_col, valid),
        "gt_obj_box_col": HorizonSums.of(gt_obj_box_col, valid),
    }


def occupancy_collisions(
    plans: np.ndarray,
    gt_plans: np.ndarray,
    agent_boxes: np.ndarray,
    agent_valid: np.ndarray | None = None,
    gt_valid: np.ndarray | None = None,
    grid: BevGrid = BevGrid(),
    ego: OccupancyEgo = OccupancyEgo(),
    convention: PlanningConvention = OURS,
) -> dict:
    """Occupancy collision rates (fractions in [0, 1]).

    Returns {"obj_col": {"per_step": {"obj_col_1s", ..., "obj_col_avg"}, "running_mean": {...}},
    "obj_box_col": {...}, "gt_obj_col": {...}, "gt_obj_box_col": {...}}. The "gt_" entries are
    the ground-truth audit: the logged trajectory's own rate (masked by gt_valid only). With the
    default convention (ours) the planned rates exclude steps where the ground truth collides
    under the same test and steps where gt_valid (B, 6) is False; `convention` selects the
    published code's choices instead (`eval.metrics.open_loop.conventions`).
    """
    sums = occupancy_collision_sums(plans, gt_plans, agent_boxes, agent_valid, gt_valid, grid, ego, convention)
    return {k: v.summary("obj_box_col" if "box" in k else "obj_col") for k, v in sums.items()}
