"""Multi-object tracking in BEV, the nuScenes tracking protocol: AMOTA, AMOTP, ID switches.

Definitions follow nuscenes-devkit's ``nuscenes/eval/tracking/algo.py``
(``TrackingEvaluation.compute_thresholds`` / ``accumulate`` / ``accumulate_threshold``), its
``mot.py`` (``motar``) and the py-motmetrics ``MOTAccumulator.update`` it relies on, as we
understand that code; differences are named in `eval.metrics.perception.PERCEPTION_CHOICES`.

Per class (vehicle, pedestrian, cyclist), over sequences (one episode is one sequence):

- Frame by frame (CLEAR MOT): a ground-truth object keeps the track it was matched to last time
  if that track is present and closer than 2 m (BEV centre distance, strict); the remaining
  objects and tracks are assigned by the Hungarian method on centre distance, pairs at 2 m or
  more forbidden. A match to a track other than the object's previous one is an ID switch.
  Unmatched objects are misses (FN), unmatched tracks false positives (FP).
- Recall thresholds: the scores of the matches of an unthresholded pass, sorted, give the score
  thresholds at recall r = linspace(0.1, 1, 40) (np.interp; unreachable recalls give no
  threshold). At each threshold, only track boxes with score >= threshold are kept, the CLEAR MOT
  pass is redone and MOTAR = max(0, 1 - (IDS + FP + FN - (1 - r) GT) / (r GT)), r = matches / GT
  (the measured recall; motmetrics' matches exclude the ID switches, so, as we read the code, the
  switches cancel out of MOTAR, which is then 1 - FP / matches, and only lower the recall reached),
  MOTP = mean centre distance of the matched pairs, switches included (m).
- AMOTA = the mean MOTAR over the 40 thresholds, 0 where the recall is not reached; AMOTP = the
  mean MOTP, 2 m where not reached. ID switches: at the threshold with the best MOTA
  (1 - (FN + FP + IDS) / GT). Over classes: AMOTA / AMOTP the mean over the classes present in
  the ground truth, ID switches the sum.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Iterable

import numpy as np

from eval.metrics.perception.common import (
    PERCEPTION_RANGE_M,
    TRACKING_CLASSES,
    as_array,
    check_finite,
    check_same_length,
    class_name,
    in_range,
)

TRACKING_DISTANCE_M = 2.0  # nuScenes dist_th_tp: match when the centre distance is strictly below
RECALL_THRESHOLDS = 40  # nuScenes num_thresholds
MIN_RECALL = 0.1  # nuScenes min_recall
AMOTA_WORST = 0.0  # MOTAR where a recall threshold is not reached (nuScenes metric_worst)
AMOTP_WORST_M = TRACKING_DISTANCE_M  # MOTP where a recall threshold is not reached
UNTRACKED_ID = 0  # a prediction with this track id is not part of any track
_FORBIDDEN = 1e9  # assignment cost of a pair at or beyond the match distance


@dataclass(frozen=True, eq=False)
class TrackingSequence:
    """The frames of one sequence, flattened in frame order (`tracking_frame`, `TrackingSequence.of`).

    gt_frame, gt_id, gt_label (G,) and gt_xy (G, 2); pred_frame, pred_id, pred_label (P,),
    pred_xy (P, 2), pred_score (P,); frames: the sequence length.
    """

    gt_frame: np.ndarray
    gt_id: np.ndarray
    gt_label: np.ndarray
    gt_xy: np.ndarray
    pred_frame: np.ndarray
    pred_id: np.ndarray
    pred_label: np.ndarray
    pred_xy: np.ndarray
    pred_score: np.ndarray
    frames: int = 0

    @classmethod
    def empty(cls) -> "TrackingSequence":
        i, f = np.zeros(0, np.int64), np.zeros(0)
        return cls(i, i, i, np.zeros((0, 2)), i, i, i, np.zeros((0, 2)), f, 0)

    @classmethod
    def of(cls, frames: Iterable["TrackingSequence"]) -> "TrackingSequence":
        """Join consecutive frames (or sequences) into one sequence, their frame indices offset."""
        frames = list(frames)
        if not frames:
            return cls.empty()
        offsets = np.cumsum([0] + [f.frames for f in frames])
        return cls(np.concatenate([f.gt_frame + o for f, o in zip(frames, offsets)]),
                   *(np.concatenate([getattr(f, k) for f in frames]) for k in ("gt_id", "gt_label", "gt_xy")),
                   np.concatenate([f.pred_frame + o for f, o in zip(frames, offsets)]),
                   *(np.concatenate([getattr(f, k) for f in frames])
                     for k in ("pred_id", "pred_label", "pred_xy", "pred_score")),
                   int(offsets[-1]))


@dataclass(frozen=True)
class TrackingResult:
    amota: float
    amotp_m: float
    id_switches: float
    per_class: dict = field(default_factory=dict)  # class name -> {amota, amotp_m, id_switches, num_gt}
    sequences: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


def tracking_frame(
    pred_boxes: np.ndarray,
    pred_scores: np.ndarray,
    pred_labels: np.ndarray,
    pred_track_ids: np.ndarray,
    gt_boxes: np.ndarray,
    gt_labels: np.ndarray,
    gt_ids: np.ndarray,
    range_m: float = PERCEPTION_RANGE_M,
) -> TrackingSequence:
    """One frame as a one-frame `TrackingSequence` (join frames with `TrackingSequence.of`).

    pred_boxes (n, >= 2) (only x, y are used), pred_scores (n,), pred_labels (n,) AgentClass,
    pred_track_ids (n,) int (UNTRACKED_ID = 0: not tracked, left out; an id repeated in the frame
    keeps its highest-scoring box); gt_boxes (g, >= 2), gt_labels (g,), gt_ids (g,) int. Boxes
    outside the square range and labels outside TRACKING_CLASSES are left out.
    """
    pred = as_array(pred_boxes, "pred_boxes", (None,)) if np.size(pred_boxes) else np.zeros((0, 2))
    scores = as_array(pred_scores, "pred_scores")
    labels = as_array(pred_labels, "pred_labels", dtype=np.int64)
    ids = as_array(pred_track_ids, "pred_track_ids", dtype=np.int64)
    gt = as_array(gt_boxes, "gt_boxes", (None,)) if np.size(gt_boxes) else np.zeros((0, 2))
    gt_lab = as_array(gt_labels, "gt_labels", dtype=np.int64)
    gt_ids = as_array(gt_ids, "gt_ids", dtype=np.int64)
    for a, an, b, bn in ((pred, "pred_boxes", scores, "pred_scores"), (pred, "pred_boxes", labels, "pred_labels"),
                         (pred, "pred_boxes", ids, "pred_track_ids"), (gt, "gt_boxes", gt_lab, "gt_labels"),
                         (gt, "gt_boxes", gt_ids, "gt_ids")):
        check_same_length(an, a, bn, b)
    check_finite(pred[:, :2], "pred_boxes")
    check_finite(scores, "pred_scores")
    check_finite(gt[:, :2], "gt_boxes")
    known = [int(c) for c in TRACKING_CLASSES]
    keep = (ids != UNTRACKED_ID) & np.isin(labels, known) & in_range(pred[:, :2], range_m)
    order = np.flatnonzero(keep)
    order = order[np.argsort(-scores[order], kind="stable")]
    _, first = np.unique(ids[order], return_index=True)  # the best-scoring box of each id
    sel = np.sort(order[first])
    keep_gt = np.isin(gt_lab, known) & in_range(gt[:, :2], range_m)
    if len(np.unique(gt_ids[keep_gt])) != keep_gt.sum():
        raise ValueError("gt_ids must be unique within a frame")
    return TrackingSequence(np.zeros(int(keep_gt.sum()), np.int64), gt_ids[keep_gt], gt_lab[keep_gt],
                            gt[keep_gt, :2].astype(np.float64), np.zeros(len(sel), np.int64), ids[sel], labels[sel],
                            pred[sel, :2].astype(np.float64), scores[sel].astype(np.float64), 1)


@dataclass
class _Counts:
    objects: int = 0
    matches: int = 0
    switches: int = 0
    misses: int = 0
    false_positives: int = 0
    distance_sum_m: float = 0.0

    def add(self, other: "_Counts") -> None:
        for k in ("objects", "matches", "switches", "misses", "false_positives", "distance_sum_m"):
            setattr(self, k, getattr(self, k) + getattr(other, k))


def _clear_mot(seq: TrackingSequence, label: int, threshold: float | None) -> tuple[_Counts, list[float]]:
    """One CLEAR MOT pass over a sequence for one class -> counts and the scores of MATCH events."""
    from scipy.optimize import linear_sum_assignment

    counts, match_scores = _Counts(), []
    g_sel = seq.gt_label == label
    p_sel = seq.pred_label == label
    if threshold is not None:
        p_sel &= seq.pred_score >= threshold
    g_frame, g_id, g_xy = seq.gt_frame[g_sel], seq.gt_id[g_sel], seq.gt_xy[g_sel]
    p_frame, p_id, p_xy, p_score = seq.pred_frame[p_sel], seq.pred_id[p_sel], seq.pred_xy[p_sel], seq.pred_score[p_sel]
    g_bounds = np.searchsorted(g_frame, np.arange(seq.frames + 1))
    p_bounds = np.searchsorted(p_frame, np.arange(seq.frames + 1))
    last_track: dict[int, int] = {}  # object id -> the track it was last matched to
    for f in range(seq.frames):
        gs, ps = slice(g_bounds[f], g_bounds[f + 1]), slice(p_bounds[f], p_bounds[f + 1])
        oid, oxy = g_id[gs], g_xy[gs]
        hid, hxy, hscore = p_id[ps], p_xy[ps], p_score[ps]
        counts.objects += len(oid)
        if len(oid) == 0 or len(hid) == 0:
            counts.misses += len(oid)
            counts.false_positives += len(hid)
            continue
        dist = np.linalg.norm(oxy[:, None, :] - hxy[None, :, :], axis=-1)  # (o, h)
        allowed = dist < TRACKING_DISTANCE_M
        o_used, h_used = np.zeros(len(oid), bool), np.zeros(len(hid), bool)
        column = {int(h): j for j, h in enumerate(hid)}
        for i, o in enumerate(oid):  # keep last time's correspondences that still hold
            j = column.get(last_track.get(int(o), UNTRACKED_ID))
            if j is not None and allowed[i, j] and not h_used[j]:
                o_used[i] = h_used[j] = True
                counts.matches += 1
                counts.distance_sum_m += float(dist[i, j])
                match_scores.append(float(hscore[j]))
        oi, hj = np.flatnonzero(~o_used), np.flatnonzero(~h_used)
        if len(oi) and len(hj):
            sub = allowed[np.ix_(oi, hj)]
            rows, cols = linear_sum_assignment(np.where(sub, dist[np.ix_(oi, hj)], _FORBIDDEN))
            for r, c in zip(rows, cols):
                if not sub[r, c]:
                    continue
                i, j = oi[r], hj[c]
                o, h = int(oid[i]), int(hid[j])
                o_used[i] = h_used[j] = True
                counts.distance_sum_m += float(dist[i, j])
                if o in last_track and last_track[o] != h:
                    counts.switches += 1
                else:
                    counts.matches += 1
                    match_scores.append(float(hscore[j]))
                last_track[o] = h
        counts.misses += int((~o_used).sum())
        counts.false_positives += int((~h_used).sum())
    return counts, match_scores


def recall_thresholds(match_scores: np.ndarray, num_gt: int) -> tuple[np.ndarray, np.ndarray]:
    """nuScenes ``compute_thresholds``: the score threshold of each of the 40 recall points (NaN: not reached)."""
    rec_points = np.linspace(MIN_RECALL, 1.0, RECALL_THRESHOLDS).round(12)
    scores = np.sort(np.asarray(match_scores, dtype=np.float64))[::-1]
    if len(scores) == 0 or num_gt == 0:
        return np.full(RECALL_THRESHOLDS, np.nan), rec_points
    rec = np.arange(1, len(scores) + 1) / float(num_gt)
    thresholds = np.interp(rec_points, rec, scores, right=0)
    thresholds[rec_points > rec.max()] = np.nan
    return thresholds, rec_points


def _motar(c: _Counts) -> float:
    """nuScenes ``motar`` with the measured recall (matches / objects)."""
    if c.objects == 0:
        return math.nan
    recall = c.matches / c.objects
    denominator = recall * c.objects
    if denominator == 0:
        return math.nan
    return max(0.0, 1.0 - ((c.misses + c.switches + c.false_positives) - (1.0 - recall) * c.objects) / denominator)


def compute_tracking(sequences: TrackingSequence | Iterable[TrackingSequence]) -> TrackingResult:
    """nuScenes tracking metrics over one or more sequences (module docstring)."""
    seqs = [sequences] if isinstance(sequences, TrackingSequence) else list(sequences)
    per_class: dict[str, dict] = {}
    for c in TRACKING_CLASSES:
        label = int(c)
        num_gt = int(sum((s.gt_label == label).sum() for s in seqs))
        if num_gt == 0:
            continue
        scores = [v for s in seqs for v in _clear_mot(s, label, None)[1]]
        thresholds, _ = recall_thresholds(np.asarray(scores), num_gt)
        cache: dict[float, _Counts] = {}
        motar, motp, mota, ids = (np.full(RECALL_THRESHOLDS, np.nan) for _ in range(4))
        for t, th in enumerate(thresholds):
            if np.isnan(th):
                continue
            if th not in cache:
                total = _Counts()
                for s in seqs:
                    total.add(_clear_mot(s, label, float(th))[0])
                cache[th] = total
            k = cache[th]
            motar[t] = _motar(k)
            n_corr = k.matches + k.switches
            motp[t] = k.distance_sum_m / n_corr if n_corr else np.nan
            mota[t] = 1.0 - (k.misses + k.false_positives + k.switches) / k.objects
            ids[t] = k.switches
        best = int(np.nanargmax(mota)) if not np.isnan(mota).all() else None
        per_class[class_name(c)] = {
            "amota": float(np.mean(np.where(np.isnan(motar), AMOTA_WORST, motar))),
            "amotp_m": float(np.mean(np.where(np.isnan(motp), AMOTP_WORST_M, motp))),
            "id_switches": float(ids[best]) if best is not None else math.nan,
            "num_gt": num_gt,
        }
    if not per_class:
        return TrackingResult(math.nan, math.nan, math.nan, {}, len(seqs))
    switches = [v["id_switches"] for v in per_class.values() if not math.isnan(v["id_switches"])]
    return TrackingResult(float(np.mean([v["amota"] for v in per_class.values()])),
                          float(np.mean([v["amotp_m"] for v in per_class.values()])),
                          float(sum(switches)) if switches else math.nan, per_class, len(seqs))
