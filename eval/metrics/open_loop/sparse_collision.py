"""Sparse (box-overlap) collision rate (SparseAD appendix; SparseDrive's planning metric).

No grid: the ego box, centred on the waypoint and rotated to the planned heading, is tested
for exact oriented-box overlap (touching counts) against the ground-truth agent boxes at the
same future time (`envs.geometry.boxes_overlap`).

Heading at step t: the direction of waypoint[t] - waypoint[t-1], the first from the current
position, the origin (0, 0). If that displacement is shorter than 0.5 m the previous heading is
kept; the heading before the first step is 0 (+x, ego forward).
"""

from __future__ import annotations

import numpy as np

from envs.geometry import boxes_overlap
from eval.metrics.open_loop.common import (
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    check_agents,
    check_plans,
    check_valid,
    summarise_horizon,
)

MIN_HEADING_DISPLACEMENT_M = 0.5  # below this, the previous heading is kept
INITIAL_HEADING_RAD = 0.0  # ego forward (+x) in the ego frame


def plan_headings(plans: np.ndarray, min_displacement_m: float = MIN_HEADING_DISPLACEMENT_M) -> np.ndarray:
    """(B, T, 2) waypoints -> (B, T) heading, rad, from successive displacements (see module doc)."""
    plans = np.asarray(plans, dtype=np.float64)
    prev = np.concatenate([np.zeros_like(plans[:, :1]), plans[:, :-1]], axis=1)  # (B, T, 2)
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
) -> np.ndarray:
    """(B, 6, 2) plans, (B, 6, N, 5) agent boxes, (B, 6, N) mask -> (B, 6) bool collision flags."""
    plans = check_plans(plans)
    boxes, valid = check_agents(agent_boxes, agent_valid, plans.shape[0])
    headings = plan_headings(plans)  # (B, 6)
    ego = np.concatenate(
        [plans, headings[..., None], np.full(headings.shape + (1,), ego_length_m), np.full(headings.shape + (1,), ego_width_m)],
        axis=-1,
    )  # (B, 6, 5)
    if boxes.shape[2] == 0:
        return np.zeros(plans.shape[:2], dtype=bool)
    overlap = boxes_overlap(ego[:, :, None, :], boxes)  # (B, 6, N)
    return (overlap & valid).any(axis=-1)


def sparse_collisions(
    plans: np.ndarray,
    gt_plans: np.ndarray,
    agent_boxes: np.ndarray,
    agent_valid: np.ndarray | None = None,
    gt_valid: np.ndarray | None = None,
    ego_length_m: float = EGO_LENGTH_M,
    ego_width_m: float = EGO_WIDTH_M,
) -> dict:
    """Sparse collision rates (fractions in [0, 1]).

    Returns {"unmasked": {"per_step": {"col_1s", ..., "col_avg"}, "running_mean": {...}},
    "gt_masked": {...}, "gt": {...}}: "unmasked" counts every valid step, "gt_masked" excludes
    steps where the ground-truth trajectory (its heading derived the same way) collides, and
    "gt" is the ground-truth audit (the logged trajectory's own rate).
    """
    plans = check_plans(plans)
    gt_plans = check_plans(gt_plans, "gt_plans")
    valid = check_valid(gt_valid, plans.shape[0])
    col = sparse_collision_flags(plans, agent_boxes, agent_valid, ego_length_m, ego_width_m)
    gt_col = sparse_collision_flags(gt_plans, agent_boxes, agent_valid, ego_length_m, ego_width_m)
    return {
        "unmasked": summarise_horizon(col, valid, "col"),
        "gt_masked": summarise_horizon(col, valid & ~gt_col, "col"),
        "gt": summarise_horizon(gt_col, valid, "col"),
    }
