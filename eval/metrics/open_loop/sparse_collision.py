"""Sparse (box-overlap) collision rate (SparseAD appendix; SparseDrive's planning metric).

No grid: the ego box, rotated to the planned heading, is tested for exact oriented-box overlap
(touching counts) against the ground-truth agent boxes at the same future time
(`envs.geometry.boxes_overlap`).

Ours (METRICS.md, ``PlanningConvention`` defaults): the box is centred on the waypoint; the
heading at step t is the direction of waypoint[t] - waypoint[t-1], the first from the current
position, the origin (0, 0); if that displacement is shorter than 0.5 m the previous heading is
kept; the heading before the first step is 0 (+x, ego forward).

SparseDrive's released planning_eval.py, as we understand it (``PUBLISHED``): the box centre is
0.5 m ahead of the waypoint along the heading (``sparse_box_centre``); headings are central
differences, waypoint[t+1] - waypoint[t-1] (the origin before the first waypoint, a backward
difference at the last), and only when the whole trajectory moves less than 0.5 m (first to last
waypoint) is the heading held, straight ahead, for every step (``sparse_heading``).
"""

from __future__ import annotations

import numpy as np

from envs.geometry import boxes_overlap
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
    AHEAD_ALONG_HEADING,
    BACKWARD_DIFFERENCE,
    CENTRAL_DIFFERENCE,
    OURS,
    PlanningConvention,
    gt_masked,
    sample_valid,
)
from eval.metrics.spec import MetricSpec

SPARSE_COL_SPEC = MetricSpec(name="sparse_col", tier="open_loop", columns=horizon_columns("sparse_col", "sparse_col", "%"),
                             depends_on=("plan", "ego_status", "agent boxes at the future ticks", "ego_future_valid"))
SPARSE_COL_UNMASKED_SPEC = MetricSpec(
    name="sparse_col_unmasked", tier="open_loop", columns=horizon_columns("sparse_col_unmasked", "sparse_col unmasked", "%"),
    depends_on=("plan", "ego_status", "agent boxes at the future ticks", "ego_future_valid"))

MIN_HEADING_DISPLACEMENT_M = 0.5  # below this, the previous heading is kept (SparseDrive: the held heading)
INITIAL_HEADING_RAD = 0.0  # ego forward (+x) in the ego frame
SPARSEDRIVE_CENTRE_AHEAD_M = 0.5  # SparseDrive's ego box centre ahead of the waypoint, along the heading


def plan_headings(plans: np.ndarray, min_displacement_m: float = MIN_HEADING_DISPLACEMENT_M,
                  method: str = BACKWARD_DIFFERENCE) -> np.ndarray:
    """(B, T, 2) waypoints -> (B, T) heading, rad (``method``: see the module docstring)."""
    plans = np.asarray(plans, dtype=np.float64)
    prev = np.concatenate([np.zeros_like(plans[:, :1]), plans[:, :-1]], axis=1)  # (B, T, 2) waypoint t-1
    if method == CENTRAL_DIFFERENCE:
        nxt = np.concatenate([plans[:, 1:], plans[:, -1:]], axis=1)  # waypoint t+1; the last is itself
        delta = nxt - prev  # (B, T, 2): central differences, a backward one at the last step
        headings = np.arctan2(delta[..., 1], delta[..., 0])
        short = np.linalg.norm(plans[:, -1] - plans[:, 0], axis=-1) < min_displacement_m  # (B,)
        return np.where(short[:, None], INITIAL_HEADING_RAD, headings)
    if method != BACKWARD_DIFFERENCE:
        raise ValueError(f"unknown heading method {method!r}; use {BACKWARD_DIFFERENCE!r} or {CENTRAL_DIFFERENCE!r}")
    delta = plans - prev  # (B, T, 2)
    moved = np.linalg.norm(delta, axis=-1) >= min_displacement_m  # (B, T)
    raw = np.arctan2(delta[..., 1], delta[..., 0])  # (B, T)
    headings = np.empty(plans.shape[:2])
    current = np.full(plans.shape[0], INITIAL_HEADING_RAD)
    for t in range(plans.shape[1]):
        current = np.where(moved[:, t], raw[:, t], current)
        headings[:, t] = current
    return headings


def sparse_collision_flags(
    plans: np.ndarray,
    agent_boxes: np.ndarray,
    agent_valid: np.ndarray | None = None,
    ego_length_m: float = EGO_LENGTH_M,
    ego_width_m: float = EGO_WIDTH_M,
    convention: PlanningConvention = OURS,
) -> np.ndarray:
    """(B, 6, 2) plans, (B, 6, N, 5) agent boxes, (B, 6, N) mask -> (B, 6) bool collision flags."""
    plans = check_plans(plans)
    boxes, valid = check_agents(agent_boxes, agent_valid, plans.shape[0])
    headings = plan_headings(plans, method=convention.sparse_heading)  # (B, 6)
    centres = plans
    if convention.sparse_box_centre == AHEAD_ALONG_HEADING:
        centres = plans + SPARSEDRIVE_CENTRE_AHEAD_M * np.stack([np.cos(headings), np.sin(headings)], -1)
    ego = np.concatenate(
        [centres, headings[..., None], np.full(headings.shape + (1,), ego_length_m),
         np.full(headings.shape + (1,), ego_width_m)],
        axis=-1,
    )  # (B, 6, 5)
    if boxes.shape[2] == 0:
        return np.zeros(plans.shape[:2], dtype=bool)
    overlap = boxes_overlap(ego[:, :, None, :], boxes)  # (B, 6, N)
    return (overlap & valid).any(axis=-1)


def sparse_collision_sums(
    plans: np.ndarray,
    gt_plans: np.ndarray,
    agent_boxes: np.ndarray,
    agent_valid: np.ndarray | None = None,
    gt_valid: np.ndarray | None = None,
    ego_length_m: float = EGO_LENGTH_M,
    ego_width_m: float = EGO_WIDTH_M,
    convention: PlanningConvention = OURS,
) -> dict[str, HorizonSums]:
    """The per-waypoint sums and counts behind `sparse_collisions` (same keys, `HorizonSums` values)."""
    plans = check_plans(plans)
    gt_plans = check_plans(gt_plans, "gt_plans")
    valid = sample_valid(check_valid(gt_valid, plans.shape[0]), convention)
    col = sparse_collision_flags(plans, agent_boxes, agent_valid, ego_length_m, ego_width_m, convention)
    gt_col = sparse_collision_flags(gt_plans, agent_boxes, agent_valid, ego_length_m, ego_width_m, convention)
    return {
        "unmasked": HorizonSums.of(col, valid),
        "gt_masked": HorizonSums.of(*gt_masked(col, gt_col, valid, convention)),
        "gt": HorizonSums.of(gt_col, valid),
    }


def sparse_collisions(
    plans: np.ndarray,
    gt_plans: np.ndarray,
    agent_boxes: np.ndarray,
    agent_valid: np.ndarray | None = None,
    gt_valid: np.ndarray | None = None,
    ego_length_m: float = EGO_LENGTH_M,
    ego_width_m: float = EGO_WIDTH_M,
    convention: PlanningConvention = OURS,
) -> dict:
    """Sparse collision rates (fractions in [0, 1]).

    Returns {"unmasked": {"per_step": {"col_1s", ..., "col_avg"}, "running_mean": {...}},
    "gt_masked": {...}, "gt": {...}}: "unmasked" counts every valid step, "gt_masked" masks
    steps where the ground-truth trajectory (its heading derived the same way) collides (ours:
    they leave the denominator; `convention` selects the published code's choices), and "gt" is
    the ground-truth audit (the logged trajectory's own rate).
    """
    sums = sparse_collision_sums(plans, gt_plans, agent_boxes, agent_valid, gt_valid, ego_length_m, ego_width_m,
                                 convention)
    return {k: v.summary("col") for k, v in sums.items()}
