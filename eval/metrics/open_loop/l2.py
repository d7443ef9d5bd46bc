"""L2 displacement error of planned waypoints, in both published conventions (metres)."""

from __future__ import annotations

import numpy as np

from eval.metrics.open_loop.common import HorizonSums, check_plans, check_valid, horizon_columns
from eval.metrics.open_loop.conventions import OURS, PlanningConvention, sample_valid
from eval.metrics.spec import MetricSpec

SPEC = MetricSpec(name="l2", tier="open_loop", columns=horizon_columns("l2", "L2", "m"),
                  depends_on=("plan", "ego_future_xy_m", "ego_future_valid"))


def l2_sums(plans: np.ndarray, gt_plans: np.ndarray, gt_valid: np.ndarray | None = None,
            convention: PlanningConvention = OURS) -> HorizonSums:
    """Per-waypoint sums of the L2 error (m) and counts of the samples that count (see `l2_errors`)."""
    plans = check_plans(plans)
    gt_plans = check_plans(gt_plans, "gt_plans")
    if plans.shape != gt_plans.shape:
        raise ValueError(f"plans {plans.shape} and gt_plans {gt_plans.shape} differ")
    valid = sample_valid(check_valid(gt_valid, plans.shape[0]), convention)
    errors_m = np.linalg.norm(plans - gt_plans, axis=-1)  # (B, 6)
    return HorizonSums.of(errors_m, valid)


def l2_errors(plans: np.ndarray, gt_plans: np.ndarray, gt_valid: np.ndarray | None = None,
              convention: PlanningConvention = OURS) -> dict:
    """L2 error at 1 / 2 / 3 s, m.

    plans, gt_plans: (B, 6, 2) finite ego-frame waypoints at 0.5 s spacing. gt_valid: optional
    (B, 6) bool; waypoints whose ground truth is missing are left out of the batch mean
    (``convention.partial_future``: ours per waypoint; the published code skips the whole sample).
    Returns {"per_step": {"l2_1s", "l2_2s", "l2_3s", "l2_avg"}, "running_mean": {...}}.
    """
    return l2_sums(plans, gt_plans, gt_valid, convention).summary("l2")
