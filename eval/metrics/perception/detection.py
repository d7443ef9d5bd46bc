"""3D detection in BEV, the nuScenes detection protocol: mAP over centre-distance thresholds, TP errors, NDS.

Definitions follow nuscenes-devkit's ``nuscenes/eval/detection/algo.py`` (``accumulate``,
``calc_ap``, ``calc_tp``) and ``data_classes.py`` (``DetectionMetrics.nd_score``) as we understand
that code; where we differ it is named in `eval.metrics.perception.PERCEPTION_CHOICES`:

- Matching, per class and per distance threshold: predictions in decreasing score (ties: the
  later one first) each take the nearest still-unmatched ground-truth box of the same class
  and frame by BEV centre distance, a true positive when that distance is strictly below the
  threshold (0.5, 1, 2, 4 m), else a false positive.
- AP: precision and confidence are interpolated at 101 recall points (0, 0.01, ..., 1; zero
  beyond the largest recall reached); the points at recall <= 0.1 are dropped, 0.1 is taken off
  the precision (clipped at 0) and the mean is divided by 0.9 (min_recall = min_precision = 0.1).
- True-positive errors at the 2 m threshold: ATE the BEV centre distance (m), ASE 1 - IoU of the
  two BEV rectangles after aligning centre and yaw, AOE the absolute yaw difference (rad, period
  2 pi), AVE the velocity L2 (m/s). Each is the cumulative mean over the true positives in score
  order, interpolated at the confidences of the recall points, then averaged from recall 0.11 to
  the largest recall reached (1 if that is not above 0.1).
- mAP = mean over the classes present in the ground truth and the four thresholds; mATE etc. =
  the mean over those classes; NDS = (5 mAP + sum of the four (1 - min(1, error))) / 9. The
  nuScenes NDS has a fifth TP term (attributes, mAAE) and divides by 10; we have no attributes.

Results pool across frames and episodes exactly: `detection_frame` matches one frame and keeps,
per prediction, its score, its TP flag at each threshold and its TP errors (a
`DetectionAccumulation`); `DetectionAccumulation.concatenate` joins frames (in order), and
`compute_detection` computes the metrics of the union.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Iterable

import numpy as np

from eval.metrics.perception.common import (
    DETECTION_CLASSES,
    PERCEPTION_RANGE_M,
    as_array,
    check_finite,
    check_same_length,
    class_name,
    in_range,
    score_order,
    wrap_angle,
)

DETECTION_THRESHOLDS_M = (0.5, 1.0, 2.0, 4.0)  # BEV centre-distance match thresholds
TP_THRESHOLD_M = 2.0  # threshold at which the true-positive errors are measured
MIN_RECALL = 0.1  # nuScenes min_recall
MIN_PRECISION = 0.1  # nuScenes min_precision
RECALL_POINTS = 101  # recall 0, 0.01, ..., 1
TP_ERRORS = ("ate_m", "ase", "aoe_rad", "ave_mps")  # translation, scale, orientation, velocity
NDS_MAP_WEIGHT = 5.0  # mAP's weight in NDS (nuScenes mean_ap_weight)
BOX_FIELDS = 7  # x, y, yaw, length, width, vx, vy
_TP_INDEX = DETECTION_THRESHOLDS_M.index(TP_THRESHOLD_M)


@dataclass(frozen=True, eq=False)
class DetectionAccumulation:
    """Matched predictions of one or more frames (concatenate frames in order to pool them).

    labels (n,) int AgentClass; scores (n,); tp (n, 4) bool per DETECTION_THRESHOLDS_M;
    tp_errors (n, 4) TP_ERRORS at TP_THRESHOLD_M (NaN where not a TP there); num_gt (C,) ground
    truth boxes per class of DETECTION_CLASSES; frames: how many frames this holds.
    """

    labels: np.ndarray
    scores: np.ndarray
    tp: np.ndarray
    tp_errors: np.ndarray
    num_gt: np.ndarray
    frames: int = 0

    @classmethod
    def empty(cls) -> "DetectionAccumulation":
        d, c = len(DETECTION_THRESHOLDS_M), len(DETECTION_CLASSES)
        return cls(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, d), bool), np.zeros((0, len(TP_ERRORS))),
                   np.zeros(c, np.int64), 0)

    @classmethod
    def concatenate(cls, parts: Iterable["DetectionAccumulation"]) -> "DetectionAccumulation":
        parts = list(parts)
        if not parts:
            return cls.empty()
        return cls(np.concatenate([p.labels for p in parts]), np.concatenate([p.scores for p in parts]),
                   np.concatenate([p.tp for p in parts]), np.concatenate([p.tp_errors for p in parts]),
                   np.sum([p.num_gt for p in parts], axis=0), int(sum(p.frames for p in parts)))


@dataclass(frozen=True)
class DetectionResult:
    """nuScenes detection metrics; NaN where undefined (no ground truth at all)."""

    mean_ap: float
    nds: float  # 4 TP terms, see the module docstring
    mate_m: float
    mase: float
    maoe_rad: float
    mave_mps: float
    ap: dict = field(default_factory=dict)  # class name -> {threshold m: AP}
    ap_per_class: dict = field(default_factory=dict)  # class name -> mean AP over the thresholds
    tp_errors: dict = field(default_factory=dict)  # class name -> {TP_ERRORS name: value}
    num_gt: dict = field(default_factory=dict)  # class name -> boxes
    num_pred: dict = field(default_factory=dict)  # class name -> boxes
    frames: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


def aligned_iou(size_a: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    """(..., 2) length, width -> (...,) IoU of the rectangles with centre and yaw aligned."""
    inter = np.prod(np.minimum(size_a, size_b), axis=-1)
    union = np.prod(size_a, axis=-1) + np.prod(size_b, axis=-1) - inter
    return inter / union


def _check_boxes(boxes, name: str) -> np.ndarray:
    boxes = as_array(boxes, name, (BOX_FIELDS,))
    check_finite(boxes, name)
    if (boxes[:, 3:5] <= 0).any():
        raise ValueError(f"{name}: box length and width must be > 0")
    return boxes


def detection_frame(
    pred_boxes: np.ndarray,
    pred_scores: np.ndarray,
    pred_labels: np.ndarray,
    gt_boxes: np.ndarray,
    gt_labels: np.ndarray,
    range_m: float = PERCEPTION_RANGE_M,
) -> DetectionAccumulation:
    """Match one frame (module docstring) -> its `DetectionAccumulation`.

    pred_boxes (n, 7) x, y, yaw, length, width, vx, vy; pred_scores (n,); pred_labels (n,)
    AgentClass ids; gt_boxes (g, 7), gt_labels (g,). Boxes whose centre is outside the square
    range |x|, |y| <= range_m, and labels outside DETECTION_CLASSES, are left out.
    """
    pred = _check_boxes(pred_boxes, "pred_boxes")
    scores = as_array(pred_scores, "pred_scores")
    check_finite(scores, "pred_scores")
    labels = as_array(pred_labels, "pred_labels", dtype=np.int64)
    gt = _check_boxes(gt_boxes, "gt_boxes")
    gt_lab = as_array(gt_labels, "gt_labels", dtype=np.int64)
    check_same_length("pred_boxes", pred, "pred_scores", scores)
    check_same_length("pred_boxes", pred, "pred_labels", labels)
    check_same_length("gt_boxes", gt, "gt_labels", gt_lab)
    known = [int(c) for c in DETECTION_CLASSES]
    keep = in_range(pred[:, :2], range_m) & np.isin(labels, known)
    pred, scores, labels = pred[keep], scores[keep], labels[keep]
    keep_gt = in_range(gt[:, :2], range_m) & np.isin(gt_lab, known)
    gt, gt_lab = gt[keep_gt], gt_lab[keep_gt]

    d = len(DETECTION_THRESHOLDS_M)
    thresholds = np.asarray(DETECTION_THRESHOLDS_M)
    tp = np.zeros((len(pred), d), dtype=bool)
    match = np.full(len(pred), -1)  # ground-truth index matched at TP_THRESHOLD_M
    dist = np.linalg.norm(pred[:, None, :2] - gt[None, :, :2], axis=-1)  # (n, g)
    dist = np.where(labels[:, None] == gt_lab[None, :], dist, np.inf)  # matching is within a class
    taken = np.zeros((d, len(gt)), dtype=bool)
    if len(gt):
        for p in score_order(scores):
            cand = np.where(taken, np.inf, dist[p][None, :])  # (D, g)
            g = np.argmin(cand, axis=1)  # first nearest, as nuScenes' strict '<' scan
            ok = cand[np.arange(d), g] < thresholds
            taken[np.flatnonzero(ok), g[ok]] = True
            tp[p] = ok
            if ok[_TP_INDEX]:
                match[p] = g[_TP_INDEX]
    errors = np.full((len(pred), len(TP_ERRORS)), np.nan)
    rows = np.flatnonzero(match >= 0)
    if len(rows):
        a, b = pred[rows], gt[match[rows]]
        errors[rows, 0] = np.linalg.norm(a[:, :2] - b[:, :2], axis=-1)
        errors[rows, 1] = 1.0 - aligned_iou(a[:, 3:5], b[:, 3:5])
        errors[rows, 2] = np.abs(wrap_angle(a[:, 2] - b[:, 2]))
        errors[rows, 3] = np.linalg.norm(a[:, 5:7] - b[:, 5:7], axis=-1)
    num_gt = np.array([(gt_lab == c).sum() for c in known], dtype=np.int64)
    return DetectionAccumulation(labels, scores.astype(np.float64), tp, errors, num_gt, 1)


def _cummean(x: np.ndarray) -> np.ndarray:
    """NaN-aware cumulative mean (nuScenes ``cummean``): all NaN -> ones."""
    if np.isnan(x).all():
        return np.ones(len(x))
    sums = np.nancumsum(x)
    counts = np.cumsum(~np.isnan(x))
    return np.divide(sums, counts, out=np.zeros_like(sums), where=counts != 0)


def _curve(scores: np.ndarray, tp: np.ndarray, npos: int, errors: np.ndarray | None):
    """(precision, confidence, errors) at the 101 recall points (nuScenes ``accumulate``)."""
    order = score_order(scores)
    tp, conf = tp[order], scores[order]
    if not tp.any():  # nuScenes' DetectionMetricData.no_predictions()
        return np.zeros(RECALL_POINTS), np.zeros(RECALL_POINTS), np.ones((RECALL_POINTS, len(TP_ERRORS)))
    tps, fps = np.cumsum(tp).astype(float), np.cumsum(~tp).astype(float)
    prec, rec = tps / (tps + fps), tps / float(npos)
    rec_points = np.linspace(0.0, 1.0, RECALL_POINTS)
    prec_i = np.interp(rec_points, rec, prec, right=0)
    conf_i = np.interp(rec_points, rec, conf, right=0)
    err_i = np.ones((RECALL_POINTS, len(TP_ERRORS)))
    if errors is not None:
        matched = errors[order][tp]  # (m, 4) in score order
        match_conf = conf[tp]
        for k in range(len(TP_ERRORS)):
            err_i[:, k] = np.interp(conf_i[::-1], match_conf[::-1], _cummean(matched[:, k])[::-1])[::-1]
    return prec_i, conf_i, err_i


def calc_ap(precision: np.ndarray, min_recall: float = MIN_RECALL, min_precision: float = MIN_PRECISION) -> float:
    """nuScenes ``calc_ap``: (101,) interpolated precision -> AP with low recall and precision clipped."""
    prec = np.array(precision, dtype=np.float64)[round(100 * min_recall) + 1:]  # drop recall <= min_recall
    prec = np.maximum(prec - min_precision, 0.0)
    return float(np.mean(prec)) / (1.0 - min_precision)


def calc_tp(errors: np.ndarray, confidence: np.ndarray, min_recall: float = MIN_RECALL) -> np.ndarray:
    """nuScenes ``calc_tp``: (101, 4) interpolated errors, (101,) confidence -> (4,) TP errors."""
    first = round(100 * min_recall) + 1  # the error at min_recall itself is excluded
    nonzero = np.flatnonzero(confidence)
    last = int(nonzero[-1]) if len(nonzero) else 0  # the largest recall reached
    if last < first:
        return np.ones(errors.shape[1])
    return errors[first:last + 1].mean(axis=0)


def compute_detection(accumulation: DetectionAccumulation | Iterable[DetectionAccumulation]) -> DetectionResult:
    """nuScenes detection metrics of one accumulation, or of several pooled (module docstring)."""
    acc = accumulation if isinstance(accumulation, DetectionAccumulation) else \
        DetectionAccumulation.concatenate(accumulation)
    ap, ap_class, tp_err, n_gt, n_pred = {}, {}, {}, {}, {}
    for ci, c in enumerate(DETECTION_CLASSES):
        name = class_name(c)
        mine = acc.labels == int(c)
        n_gt[name], n_pred[name] = int(acc.num_gt[ci]), int(mine.sum())
        if acc.num_gt[ci] == 0:  # a class absent from the ground truth is not evaluated
            continue
        ap[name] = {}
        for di, th in enumerate(DETECTION_THRESHOLDS_M):
            errors = acc.tp_errors[mine] if di == _TP_INDEX else None
            prec, conf, err = _curve(acc.scores[mine], acc.tp[mine, di], int(acc.num_gt[ci]), errors)
            ap[name][th] = calc_ap(prec)
            if di == _TP_INDEX:
                tp_err[name] = dict(zip(TP_ERRORS, (float(v) for v in calc_tp(err, conf))))
        ap_class[name] = float(np.mean(list(ap[name].values())))
    if not ap:
        nan = math.nan
        return DetectionResult(nan, nan, nan, nan, nan, nan, {}, {}, {}, n_gt, n_pred, acc.frames)
    mean_ap = float(np.mean([v for per in ap.values() for v in per.values()]))
    m_err = {e: float(np.mean([tp_err[n][e] for n in tp_err])) for e in TP_ERRORS}
    nds = (NDS_MAP_WEIGHT * mean_ap + sum(1.0 - min(1.0, m_err[e]) for e in TP_ERRORS)) / (
        NDS_MAP_WEIGHT + len(TP_ERRORS))
    return DetectionResult(mean_ap, float(nds), m_err["ate_m"], m_err["ase"], m_err["aoe_rad"], m_err["ave_mps"],
                           ap, ap_class, tp_err, n_gt, n_pred, acc.frames)
