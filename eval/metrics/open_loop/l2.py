"""L2 displacement error of planned waypoints, in both published conventions (metres)."""

from __future__ import annotations

import numpy as np

from eval.metrics.open_loop.common import check_plans, check_valid, summarise_horizon


def l2_errors(plans: np.ndarray, gt_plans: np.ndarray, gt_valid: np.ndarray | None = None) -> dict:
    """L2 error at 1 / 2 / 3 s, m.

    plans, gt_plans: (B, 6, 2) ego-frame waypoints at 0.5 s spacing. gt_valid: optional (B, 6)
    bool, waypoints whose ground truth is missing are left out of the batch mean.
    Returns {"per_step": {"l2_1s", "l2_2s", "l2_3s", "l2_avg"}, "running_mean": {...}}.
    """
    plans = check_plans(plans)
    gt_plans = check_plans(gt_plans, "gt_plans")
    if plans.shape != gt_plans.shape:
        raise ValueError(f"plans {plans.shape} and gt_plans {gt_plans.shape} differ")
    valid = check_valid(gt_valid, plans.shape[0])
    errors_m = np.linalg.norm(plans - gt_plans, axis=-1)  # (B, 6)
    return summarise_horizon(errors_m, valid, prefix="l2")
