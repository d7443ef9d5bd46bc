"""Vectorised map elements, the MapTR protocol: AP per class over Chamfer-distance thresholds.

Definitions follow MapTR's evaluation (``projects/mmdet3d_plugin/datasets/map_utils/mean_ap.py``
and ``tpfp.py``: ``custom_tpfp_gen``, ``custom_polyline_score``, ``average_precision``) as we
understand that code; differences are named in `eval.metrics.perception.PERCEPTION_CHOICES`:

- Classes: divider, crossing, boundary (MapTR's three) and our centerlines as a fourth
  (`envs.scene.MapElementType`). Matching is within a class.
- Every polyline, predicted and ground truth, is resampled to MAP_RESAMPLE_POINTS points equally
  spaced in arclength.
- Chamfer distance of two polylines = (the mean over A's points of the distance to the nearest
  point of B + the same from B to A) / 2, metres.
- Per frame, class and threshold, predictions in decreasing score (ties: the earlier first) are
  each compared with their nearest ground truth only: a true positive when that Chamfer distance
  is strictly below the threshold (METRICS.md; MapTR's code accepts equality) and that ground
  truth is not yet taken, else a false positive.
- AP: over all frames pooled, predictions sorted by score (stable), precision and recall from
  the cumulative counts, AP = the area under the precision envelope (VOC "area"). Thresholds
  0.5, 1.0, 1.5 m; the mean AP is the mean over the classes present in the ground truth and the
  three thresholds.

`map_frame` matches one frame into a `MapAccumulation`; `MapAccumulation.concatenate` pools
frames and episodes; `compute_map` gives the metrics of the union.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Iterable

import numpy as np

from eval.metrics.perception.common import (
    MAP_CLASSES,
    PERCEPTION_RANGE_M,
    as_array,
    check_finite,
    check_same_length,
    class_name,
    in_range,
)

MAP_THRESHOLDS_M = (0.5, 1.0, 1.5)  # Chamfer-distance thresholds
MAP_RESAMPLE_POINTS = 20  # points per resampled polyline (MapTR's fixed_ptsnum_per_line)
_EPS = np.finfo(np.float64).eps


@dataclass(frozen=True, eq=False)
class MapAccumulation:
    """Matched predictions of one or more frames: labels (n,) MapElementType, scores (n,),
    tp (n, 3) bool per MAP_THRESHOLDS_M; num_gt (C,) per class of MAP_CLASSES; frames."""

    labels: np.ndarray
    scores: np.ndarray
    tp: np.ndarray
    num_gt: np.ndarray
    frames: int = 0

    @classmethod
    def empty(cls) -> "MapAccumulation":
        return cls(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, len(MAP_THRESHOLDS_M)), bool),
                   np.zeros(len(MAP_CLASSES), np.int64), 0)

    @classmethod
    def concatenate(cls, parts: Iterable["MapAccumulation"]) -> "MapAccumulation":
        parts = list(parts)
        if not parts:
            return cls.empty()
        return cls(np.concatenate([p.labels for p in parts]), np.concatenate([p.scores for p in parts]),
                   np.concatenate([p.tp for p in parts]), np.sum([p.num_gt for p in parts], axis=0),
                   int(sum(p.frames for p in parts)))


@dataclass(frozen=True)
class MapResult:
    mean_ap: float
    ap: dict = field(default_factory=dict)  # class name -> {threshold m: AP}
    ap_per_class: dict = field(default_factory=dict)  # class name -> mean over thresholds
    ap_per_threshold: dict = field(default_factory=dict)  # threshold m -> mean over classes
    num_gt: dict = field(default_factory=dict)
    num_pred: dict = field(default_factory=dict)
    frames: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


def resample_polylines(polylines: np.ndarray, num_points: int = MAP_RESAMPLE_POINTS) -> np.ndarray:
    """(m, P, 2) polylines -> (m, num_points, 2), equally spaced in arclength (a point stays a point)."""
    lines = np.asarray(polylines, dtype=np.float64)
    m, p = lines.shape[:2]
    if m == 0:
        return np.zeros((0, num_points, 2))
    seg = np.linalg.norm(np.diff(lines, axis=1), axis=-1)  # (m, P-1)
    s = np.concatenate([np.zeros((m, 1)), np.cumsum(seg, axis=1)], axis=1)  # (m, P)
    target = np.linspace(0.0, 1.0, num_points)[None, :] * s[:, -1:]  # (m, N)
    if p == 1:
        return np.repeat(lines, num_points, axis=1)
    k = np.clip((s[:, None, :] <= target[:, :, None]).sum(-1) - 1, 0, p - 2)  # (m, N) segment index
    rows = np.arange(m)[:, None]
    length = seg[rows, k]
    t = np.divide(target - s[rows, k], length, out=np.zeros_like(target), where=length > 0)
    a, b = lines[rows, k], lines[rows, k + 1]  # (m, N, 2)
    return a + np.clip(t, 0.0, 1.0)[..., None] * (b - a)


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m, N, 2), (g, N', 2) -> (m, g) symmetric Chamfer distance, m (module docstring)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    d = np.linalg.norm(a[:, None, :, None, :] - b[None, :, None, :, :], axis=-1)  # (m, g, N, N')
    return 0.5 * (d.min(axis=3).mean(axis=2) + d.min(axis=2).mean(axis=2))


def _check_lines(lines, name: str) -> np.ndarray:
    lines = as_array(lines, name, (None, 2))
    check_finite(lines, name)
    return lines


def map_frame(
    pred_polylines: np.ndarray,
    pred_scores: np.ndarray,
    pred_labels: np.ndarray,
    gt_polylines: np.ndarray,
    gt_labels: np.ndarray,
    range_m: float = PERCEPTION_RANGE_M,
    num_points: int = MAP_RESAMPLE_POINTS,
) -> MapAccumulation:
    """Match one frame (module docstring) -> its `MapAccumulation`.

    pred_polylines (m, S, 2), pred_scores (m,), pred_labels (m,) MapElementType ids;
    gt_polylines (g, P, 2), gt_labels (g,). An element counts when at least one of its resampled
    points is inside the square range; labels outside MAP_CLASSES are left out.
    """
    pred = resample_polylines(_check_lines(pred_polylines, "pred_polylines"), num_points)
    scores = as_array(pred_scores, "pred_scores")
    check_finite(scores, "pred_scores")
    labels = as_array(pred_labels, "pred_labels", dtype=np.int64)
    gt = resample_polylines(_check_lines(gt_polylines, "gt_polylines"), num_points)
    gt_lab = as_array(gt_labels, "gt_labels", dtype=np.int64)
    check_same_length("pred_polylines", pred, "pred_scores", scores)
    check_same_length("pred_polylines", pred, "pred_labels", labels)
    check_same_length("gt_polylines", gt, "gt_labels", gt_lab)
    known = [int(c) for c in MAP_CLASSES]
    keep = in_range(pred, range_m).any(axis=1) & np.isin(labels, known)
    pred, scores, labels = pred[keep], scores[keep], labels[keep]
    keep_gt = in_range(gt, range_m).any(axis=1) & np.isin(gt_lab, known)
    gt, gt_lab = gt[keep_gt], gt_lab[keep_gt]
    thresholds = np.asarray(MAP_THRESHOLDS_M)
    tp = np.zeros((len(pred), len(thresholds)), dtype=bool)
    for c in known:
        pi, gi = np.flatnonzero(labels == c), np.flatnonzero(gt_lab == c)
        if len(pi) == 0 or len(gi) == 0:
            continue
        cd = chamfer_distance(pred[pi], gt[gi])  # (mp, mg)
        nearest = np.argmin(cd, axis=1)
        nearest_cd = cd[np.arange(len(pi)), nearest]
        covered = np.zeros((len(thresholds), len(gi)), dtype=bool)
        for r in np.argsort(-scores[pi], kind="stable"):
            ok = (nearest_cd[r] < thresholds) & ~covered[:, nearest[r]]  # (D,)
            covered[ok, nearest[r]] = True
            tp[pi[r]] = ok
    num_gt = np.array([(gt_lab == c).sum() for c in known], dtype=np.int64)
    return MapAccumulation(labels, scores.astype(np.float64), tp, num_gt, 1)


def average_precision_area(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC 'area' AP: the area under the monotone precision envelope of a (n,) PR curve."""
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    steps = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))


def compute_map(accumulation: MapAccumulation | Iterable[MapAccumulation]) -> MapResult:
    """MapTR map AP of one accumulation, or of several pooled (module docstring)."""
    acc = accumulation if isinstance(accumulation, MapAccumulation) else MapAccumulation.concatenate(accumulation)
    ap, n_gt, n_pred = {}, {}, {}
    for ci, c in enumerate(MAP_CLASSES):
        name = class_name(c)
        mine = acc.labels == int(c)
        n_gt[name], n_pred[name] = int(acc.num_gt[ci]), int(mine.sum())
        if acc.num_gt[ci] == 0:
            continue
        order = np.argsort(-acc.scores[mine], kind="stable")
        ap[name] = {}
        for di, th in enumerate(MAP_THRESHOLDS_M):
            tp = acc.tp[mine, di][order].astype(float)
            tps, fps = np.cumsum(tp), np.cumsum(1.0 - tp)
            recall = tps / max(float(acc.num_gt[ci]), _EPS)
            precision = tps / np.maximum(tps + fps, _EPS)
            ap[name][th] = average_precision_area(recall, precision)
    if not ap:
        return MapResult(math.nan, {}, {}, {}, n_gt, n_pred, acc.frames)
    per_class = {n: float(np.mean(list(v.values()))) for n, v in ap.items()}
    per_th = {th: float(np.mean([ap[n][th] for n in ap])) for th in MAP_THRESHOLDS_M}
    return MapResult(float(np.mean(list(per_class.values()))), ap, per_class, per_th, n_gt, n_pred, acc.frames)
