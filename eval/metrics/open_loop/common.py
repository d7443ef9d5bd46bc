"""Shared constants, input checks and the horizon reduction used by every open-loop metric.

Every per-step quantity is a (B, 6) array over the 6 future ego waypoints at 0.5 s spacing
(waypoint k is at (k + 1) * 0.5 s). `summarise_horizon` turns it into the two published
conventions:

- ``per_step`` (UniAD): the value at waypoint index 1, 3, 5 (exactly 1, 2, 3 s).
- ``running_mean`` (ST-P3, VAD, SparseDrive): the mean over waypoints 0..2t-1.

The batch is reduced first: per waypoint, the mean over the valid samples of the batch; the
running mean is then the mean of those per-waypoint means (the ST-P3 / VAD order). A waypoint
with no valid sample gives NaN in ``per_step`` and is skipped by ``running_mean`` (NaN if the
whole window is empty). ``avg`` is the mean of the three horizons (NaN-skipping).

The per-waypoint means are ratios of sums, so the reduction is exact over any union of batches:
`HorizonSums` holds the (6,) sums and counts of one batch (one episode, say), sums of those are
the sums of the union, and ``HorizonSums.summary`` gives the same numbers as `summarise_horizon`
on the concatenated batch (the "pooled" reduction of `eval.compare`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from eval.metrics.spec import Column

NUM_WAYPOINTS = 6  # future ego waypoints
WAYPOINT_DT_S = 0.5  # spacing of the waypoints, s
HORIZONS_S = (1, 2, 3)  # reported horizons, s
EGO_LENGTH_M = 4.084  # nuScenes ego (Renault Zoe) box used by ST-P3 / UniAD / VAD
EGO_WIDTH_M = 1.85

PER_STEP = "per_step"
RUNNING_MEAN = "running_mean"
HORIZON_CONVENTIONS = (PER_STEP, RUNNING_MEAN)  # how a horizon's value reduces the waypoints up to it
HORIZONS = ("1s", "2s", "3s", "avg")  # the record's horizon tags ("avg": the mean of the three)
PUBLISHED_SUFFIX = "__published"  # column suffix of the published code's convention


def horizon_column_key(metric: str, horizon: str, convention: str, prefix: str = "", suffix: str = "") -> str:
    """A planning metric's record column: '{prefix}{metric}_{horizon}__{convention}{suffix}'."""
    return f"{prefix}{metric}_{horizon}__{convention}{suffix}"


def horizon_columns(metric: str, title: str, unit: str) -> tuple[Column, ...]:
    """The `Column`s of a planning metric at every horizon and convention, ours and the published code's."""
    return tuple(
        Column(horizon_column_key(metric, h, c, suffix=suffix), f"{title} {h} ({c}{', published' if suffix else ''})",
               unit=unit, digits=2 if unit == "%" else 3)
        for suffix in ("", PUBLISHED_SUFFIX) for c in HORIZON_CONVENTIONS for h in HORIZONS
    )


def horizon_index(horizon_s: float) -> int:
    """Index of the waypoint at `horizon_s` (1 s -> 1, 2 s -> 3, 3 s -> 5)."""
    return int(round(horizon_s / WAYPOINT_DT_S)) - 1


def _nanmean(values: np.ndarray) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.nanmean(values)) if values.size else float("nan")


@dataclass(frozen=True, eq=False)
class HorizonSums:
    """Per-waypoint sums and counts of one batch: ``sums`` (6,) of the values, ``counts`` (6,) valid samples."""

    sums: np.ndarray  # (6,) float
    counts: np.ndarray  # (6,) int

    @classmethod
    def of(cls, values: np.ndarray, valid: np.ndarray | None = None) -> "HorizonSums":
        """(B, 6) values, optional (B, 6) bool mask -> the batch's sums and counts per waypoint."""
        values = np.asarray(values, dtype=np.float64)
        mask = np.ones(values.shape, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
        return cls(np.where(mask, values, 0.0).sum(axis=0), mask.sum(axis=0).astype(np.int64))

    @classmethod
    def empty(cls) -> "HorizonSums":
        return cls(np.zeros(NUM_WAYPOINTS), np.zeros(NUM_WAYPOINTS, dtype=np.int64))

    def __add__(self, other: "HorizonSums") -> "HorizonSums":
        return HorizonSums(self.sums + other.sums, self.counts + other.counts)

    def means(self) -> np.ndarray:
        """(6,) mean per waypoint, NaN where no sample is valid."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.counts > 0, self.sums / np.maximum(self.counts, 1), np.nan)

    def summary(self, prefix: str = "") -> dict:
        """{"per_step": {f"{prefix}_1s", ..., f"{prefix}_avg"}, "running_mean": {...}} (module docstring)."""
        return _summarise_means(self.means(), prefix)

    def to_list(self) -> list[list[float]]:
        """[[6 sums], [6 counts]]: JSON-ready."""
        return [[float(v) for v in self.sums], [int(v) for v in self.counts]]

    @classmethod
    def from_list(cls, data) -> "HorizonSums":
        sums, counts = (np.asarray(x, dtype=np.float64) for x in data)
        if sums.shape != (NUM_WAYPOINTS,) or counts.shape != (NUM_WAYPOINTS,):
            raise ValueError(f"HorizonSums needs 2 x {NUM_WAYPOINTS} numbers, got {np.shape(data)}")
        return cls(sums, counts.astype(np.int64))


def per_waypoint_mean(values: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """(B, 6) values, optional (B, 6) bool mask -> (6,) batch mean per waypoint (NaN if none valid)."""
    return HorizonSums.of(values, valid).means()


def _summarise_means(means: np.ndarray, prefix: str) -> dict:
    out: dict = {PER_STEP: {}, RUNNING_MEAN: {}}
    for t in HORIZONS_S:
        k = horizon_index(t)
        out[PER_STEP][f"{prefix}_{t}s"] = float(means[k])
        out[RUNNING_MEAN][f"{prefix}_{t}s"] = _nanmean(means[: k + 1])
    for conv in (PER_STEP, RUNNING_MEAN):
        out[conv][f"{prefix}_avg"] = _nanmean(np.array([out[conv][f"{prefix}_{t}s"] for t in HORIZONS_S]))
    return out


def summarise_horizon(values: np.ndarray, valid: np.ndarray | None = None, prefix: str = "") -> dict:
    """(B, 6) per-waypoint values -> {"per_step": {...}, "running_mean": {...}}.

    Keys inside each convention: f"{prefix}_1s", f"{prefix}_2s", f"{prefix}_3s", f"{prefix}_avg".
    """
    return HorizonSums.of(values, valid).summary(prefix)


def check_plans(plans: np.ndarray, name: str = "plans") -> np.ndarray:
    """Validate a (B, 6, 2) waypoint array of finite numbers and return it as float64.

    Non-finite waypoints are refused: NaN compares false everywhere, so a NaN plan would pass
    every separating-axis test and "collide" with any box (and give a NaN L2).
    """
    plans = np.asarray(plans, dtype=np.float64)
    if plans.ndim != 3 or plans.shape[1:] != (NUM_WAYPOINTS, 2):
        raise ValueError(f"{name} must be (B, {NUM_WAYPOINTS}, 2), got {plans.shape}")
    bad = ~np.isfinite(plans).all(axis=-1)  # (B, 6)
    if bad.any():
        b, k = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} has {int(bad.sum())} non-finite (NaN or inf) waypoint(s), the first at "
                         f"sample {b}, waypoint {k}: {plans[b, k].tolist()}; the open-loop metrics need finite waypoints")
    return plans


def check_agents(agent_boxes: np.ndarray, agent_valid: np.ndarray | None, batch: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate (B, 6, N, 5) boxes and a (B, 6, N) mask (all valid if None); valid boxes must be finite."""
    boxes = np.asarray(agent_boxes, dtype=np.float64)
    if boxes.ndim != 4 or boxes.shape[0] != batch or boxes.shape[1] != NUM_WAYPOINTS or boxes.shape[3] != 5:
        raise ValueError(f"agent_boxes must be ({batch}, {NUM_WAYPOINTS}, N, 5), got {boxes.shape}")
    valid = np.ones(boxes.shape[:3], dtype=bool) if agent_valid is None else np.asarray(agent_valid, dtype=bool)
    if valid.shape != boxes.shape[:3]:
        raise ValueError(f"agent_valid must be {boxes.shape[:3]}, got {valid.shape}")
    if not np.isfinite(boxes[valid]).all():
        raise ValueError("agent_boxes has non-finite (NaN or inf) values in valid boxes; mask them with agent_valid")
    return boxes, valid


def check_valid(gt_valid: np.ndarray | None, batch: int) -> np.ndarray:
    """(B, 6) bool mask of valid ground-truth waypoints (all valid if None)."""
    if gt_valid is None:
        return np.ones((batch, NUM_WAYPOINTS), dtype=bool)
    gt_valid = np.asarray(gt_valid, dtype=bool)
    if gt_valid.shape != (batch, NUM_WAYPOINTS):
        raise ValueError(f"gt_valid must be ({batch}, {NUM_WAYPOINTS}), got {gt_valid.shape}")
    return gt_valid
