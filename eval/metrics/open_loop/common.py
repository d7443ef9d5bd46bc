"""Shared constants and the horizon reduction used by every open-loop metric.

Every per-step quantity is a (B, 6) array over the 6 future ego waypoints at 0.5 s spacing
(waypoint k is at (k + 1) * 0.5 s). `summarise_horizon` turns it into the two published
conventions:

- ``per_step`` (UniAD): the value at waypoint index 1, 3, 5 (exactly 1, 2, 3 s).
- ``running_mean`` (ST-P3, VAD, SparseDrive): the mean over waypoints 0..2t-1.

The batch is reduced first: per waypoint, the mean over the valid samples of the batch; the
running mean is then the mean of those per-waypoint means (the ST-P3 / VAD order). A waypoint
with no valid sample gives NaN in ``per_step`` and is skipped by ``running_mean`` (NaN if the
whole window is empty). ``avg`` is the mean of the three horizons (NaN-skipping).
"""

from __future__ import annotations

import warnings

import numpy as np

NUM_WAYPOINTS = 6  # future ego waypoints
WAYPOINT_DT_S = 0.5  # spacing of the waypoints, s
HORIZONS_S = (1, 2, 3)  # reported horizons, s
EGO_LENGTH_M = 4.084  # nuScenes ego (Renault Zoe) box used by ST-P3 / UniAD / VAD
EGO_WIDTH_M = 1.85

PER_STEP = "per_step"
RUNNING_MEAN = "running_mean"


def horizon_index(horizon_s: float) -> int:
    """Index of the waypoint at `horizon_s` (1 s -> 1, 2 s -> 3, 3 s -> 5)."""
    return int(round(horizon_s / WAYPOINT_DT_S)) - 1


def _nanmean(values: np.ndarray) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.nanmean(values)) if values.size else float("nan")


def per_waypoint_mean(values: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """(B, 6) values, optional (B, 6) bool mask -> (6,) batch mean per waypoint (NaN if none valid)."""
    values = np.asarray(values, dtype=np.float64)
    mask = np.ones(values.shape, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    count = mask.sum(axis=0)  # (6,)
    total = np.where(mask, values, 0.0).sum(axis=0)  # (6,)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def summarise_horizon(values: np.ndarray, valid: np.ndarray | None = None, prefix: str = "") -> dict:
    """(B, 6) per-waypoint values -> {"per_step": {...}, "running_mean": {...}}.

    Keys inside each convention: f"{prefix}_1s", f"{prefix}_2s", f"{prefix}_3s", f"{prefix}_avg".
    """
    means = per_waypoint_mean(values, valid)  # (6,)
    out: dict = {PER_STEP: {}, RUNNING_MEAN: {}}
    for t in HORIZONS_S:
        k = horizon_index(t)
        out[PER_STEP][f"{prefix}_{t}s"] = float(means[k])
        out[RUNNING_MEAN][f"{prefix}_{t}s"] = _nanmean(means[: k + 1])
    for conv in (PER_STEP, RUNNING_MEAN):
        out[conv][f"{prefix}_avg"] = _nanmean(np.array([out[conv][f"{prefix}_{t}s"] for t in HORIZONS_S]))
    return out


def check_plans(plans: np.ndarray, name: str = "plans") -> np.ndarray:
    """Validate a (B, 6, 2) waypoint array and return it as float64."""
    plans = np.asarray(plans, dtype=np.float64)
    if plans.ndim != 3 or plans.shape[1:] != (NUM_WAYPOINTS, 2):
        raise ValueError(f"{name} must be (B, {NUM_WAYPOINTS}, 2), got {plans.shape}")
    return plans


def check_agents(agent_boxes: np.ndarray, agent_valid: np.ndarray | None, batch: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate (B, 6, N, 5) boxes and a (B, 6, N) mask (all valid if None)."""
    boxes = np.asarray(agent_boxes, dtype=np.float64)
    if boxes.ndim != 4 or boxes.shape[0] != batch or boxes.shape[1] != NUM_WAYPOINTS or boxes.shape[3] != 5:
        raise ValueError(f"agent_boxes must be ({batch}, {NUM_WAYPOINTS}, N, 5), got {boxes.shape}")
    valid = np.ones(boxes.shape[:3], dtype=bool) if agent_valid is None else np.asarray(agent_valid, dtype=bool)
    if valid.shape != boxes.shape[:3]:
        raise ValueError(f"agent_valid must be {boxes.shape[:3]}, got {valid.shape}")
    return boxes, valid


def check_valid(gt_valid: np.ndarray | None, batch: int) -> np.ndarray:
    """(B, 6) bool mask of valid ground-truth waypoints (all valid if None)."""
    if gt_valid is None:
        return np.ones((batch, NUM_WAYPOINTS), dtype=bool)
    gt_valid = np.asarray(gt_valid, dtype=bool)
    if gt_valid.shape != (batch, NUM_WAYPOINTS):
        raise ValueError(f"gt_valid must be ({batch}, {NUM_WAYPOINTS}), got {gt_valid.shape}")
    return gt_valid
