"""Motion-prediction metrics (METRICS.md, section "Motion prediction"): minADE, minFDE, miss rate, EPA.

Plain numpy in, for ONE frame; a frozen `MotionFrameResult` of sums and counts out, so that many
frames aggregate exactly (`aggregate_motion` divides the totals, it never averages per-frame
means). All positions in the ego frame at the current time, metres.

Inputs of `motion_frame_metrics`:

- ``pred_trajs`` (N, K, T, 2): K = 6 modes, T = 12 future steps at 0.5 s, per predicted agent.
- ``pred_scores`` (N, K): mode confidences. The agent's confidence is the max over its modes
  unless ``pred_confidence`` (N,) is given.
- ``pred_current_xy`` (N, 2): the predicted agent's centre at the current time (used for matching).
- ``gt_trajs`` (G, T, 2), ``gt_valid`` (G, T) bool, ``gt_current_xy`` (G, 2).

Choices (named here and returned in every result as ``MotionFrameResult.matching`` and
``MotionFrameResult.min_over_modes``):

- Matching (``MOTION_MATCHING = "greedy_by_confidence"``): predictions are visited in decreasing agent
  confidence (ties: lower index first); each takes the nearest still-unmatched ground-truth agent
  whose current centre is strictly closer than ``MATCH_DISTANCE_M`` = 2 m, if any. Not Hungarian.
  A prediction whose confidence or current centre is not finite is never matched.
- minADE and minFDE are minimised over the modes independently (``MOTION_MIN_OVER_MODES =
  "independent"``, the nuScenes convention; Argoverse instead reports the ADE of the best-FDE mode).
- The per-step validity mask: ADE is the mean over the valid steps, FDE is the error at the last
  valid step, the miss test looks at the valid steps only. A ground-truth agent with no valid
  future step is still matchable (its prediction is not a false positive) but is not evaluable:
  it is left out of minADE / minFDE / miss rate and of the EPA denominator.
- Non-finite predicted points count as infinitely far (such a mode never wins the min; a matched
  agent whose every mode is non-finite gives an infinite minADE / minFDE, which shows in the totals).
- Thresholds are strict: a miss when, for every mode, the largest distance is > ``MISS_THRESHOLD_M``;
  a hit when the matched agent's minFDE is < ``HIT_THRESHOLD_M``.
- EPA (ViP3D) = (hits - 0.5 * false positives) / evaluable ground-truth agents, false positives
  being the predicted agents left unmatched. Empty denominators give NaN, never an error.

Conventions (``MotionConvention``; ``MOTION_OURS`` is the default, ``MOTION_PUBLISHED`` is ViP3D's
evaluation script as we understand it; `MOTION_CONVENTION_CHOICES` names every field):

- ``matching``: ``greedy_by_confidence`` (above) or ``hungarian`` (the assignment of predictions
  to ground truth that maximises the number of pairs closer than 2 m, then minimises their total
  centre distance; scipy's linear_sum_assignment).
- ``epa_clip``: ours reports EPA as is (it can be negative); ViP3D clips it at 0.
- ``miss``: ours, a miss when every mode's largest pointwise error exceeds 2 m (METRICS.md);
  ViP3D's, a miss when minFDE > 2 m.
- ``invalid_last_step``: ours keeps a ground-truth agent with at least one valid future step
  (FDE at its last valid step); ViP3D's drops ground-truth agents whose last future step is
  invalid before matching (a prediction of such an agent is then unmatched, a false positive).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from eval.metrics.open_loop.common import PUBLISHED_SUFFIX
from eval.metrics.spec import Column, MetricSpec

MOTION_MODES = 6  # modes per agent
MOTION_STEPS = 12  # future steps per mode
MOTION_DT_S = 0.5  # step spacing, s (6 s horizon)
MATCH_DISTANCE_M = 2.0  # centre distance at the current time below which a prediction may match
MISS_THRESHOLD_M = 2.0  # a mode misses when its largest pointwise error exceeds this
HIT_THRESHOLD_M = 2.0  # EPA: a matched agent is a hit when its minFDE is below this
EPA_FALSE_POSITIVE_WEIGHT = 0.5
MOTION_MATCHING = "greedy_by_confidence"
MOTION_MIN_OVER_MODES = "independent"
GREEDY, HUNGARIAN = "greedy_by_confidence", "hungarian"
MISS_ALL_MODES_MAX, MISS_MIN_FDE = "every_mode_max_pointwise_error", "min_fde"
KEEP_PARTIAL, DROP_INVALID_LAST = "keep_if_any_valid_step", "drop_if_last_step_invalid"
_UNMATCHABLE_COST = 1e9  # Hungarian cost of a pair at or beyond the match distance (never kept)


@dataclass(frozen=True)
class MotionConvention:
    """The motion-metric choices where ours (METRICS.md) and ViP3D's script differ (module docstring)."""

    name: str = "custom"
    matching: str = GREEDY
    epa_clip: bool = False
    miss: str = MISS_ALL_MODES_MAX
    invalid_last_step: str = KEEP_PARTIAL

    def __post_init__(self) -> None:
        for field_name, allowed in (("matching", (GREEDY, HUNGARIAN)), ("miss", (MISS_ALL_MODES_MAX, MISS_MIN_FDE)),
                                    ("invalid_last_step", (KEEP_PARTIAL, DROP_INVALID_LAST))):
            if getattr(self, field_name) not in allowed:
                raise ValueError(f"MotionConvention.{field_name} must be one of {allowed}, "
                                 f"got {getattr(self, field_name)!r}")


MOTION_OURS = MotionConvention(name="ours")
MOTION_PUBLISHED = MotionConvention(name="published", matching=HUNGARIAN, epa_clip=True, miss=MISS_MIN_FDE,
                                    invalid_last_step=DROP_INVALID_LAST)
MOTION_CONVENTIONS = {MOTION_OURS.name: MOTION_OURS, MOTION_PUBLISHED.name: MOTION_PUBLISHED}
_VIP3D = "ViP3D prediction metrics script (EPA, minADE / minFDE / MR), as we understand it"
MOTION_CONVENTION_CHOICES: dict[str, dict] = {
    "motion_matching": {
        "alternatives": {GREEDY: "predictions in decreasing confidence each take the nearest unmatched ground "
                                 "truth closer than 2 m",
                         HUNGARIAN: "the assignment with the most pairs closer than 2 m, then the least total "
                                    "centre distance"},
        "ours": GREEDY, "published": HUNGARIAN, "published_code": [_VIP3D],
        "metrics": ["min_ade_m", "min_fde_m", "miss_rate", "epa"]},
    "epa_clip": {
        "alternatives": {"none": "EPA as computed, may be negative", "clip_at_0": "max(0, EPA)"},
        "ours": "none", "published": "clip_at_0", "published_code": [_VIP3D], "metrics": ["epa"]},
    "miss": {
        "alternatives": {MISS_ALL_MODES_MAX: "a miss when every mode's largest pointwise error exceeds 2 m "
                                             "(METRICS.md)",
                         MISS_MIN_FDE: "a miss when minFDE exceeds 2 m"},
        "ours": MISS_ALL_MODES_MAX, "published": MISS_MIN_FDE, "published_code": [_VIP3D],
        "metrics": ["miss_rate"]},
    "invalid_last_step": {
        "alternatives": {KEEP_PARTIAL: "a ground-truth agent with any valid future step is evaluated, FDE at its "
                                       "last valid step",
                         DROP_INVALID_LAST: "ground-truth agents whose last future step is invalid are dropped "
                                            "before matching"},
        "ours": KEEP_PARTIAL, "published": DROP_INVALID_LAST, "published_code": [_VIP3D],
        "metrics": ["min_ade_m", "min_fde_m", "miss_rate", "epa"]},
}


@dataclass(frozen=True)
class MotionFrameResult:
    """Sums and counts of one frame; add many with `aggregate_motion`.

    ``num_matched`` counts the matched pairs whose ground truth has at least one valid step (the
    agents minADE / minFDE / miss rate are taken over); ``matched_pairs`` lists every match
    (prediction index, ground-truth index) in matching order, evaluable or not.
    """

    sum_min_ade_m: float
    sum_min_fde_m: float
    num_matched: int
    num_misses: int
    num_hits: int
    num_false_positives: int
    num_gt: int  # evaluable ground-truth agents (at least one valid future step)
    num_pred: int
    matched_pairs: tuple[tuple[int, int], ...] = ()
    matching: str = MOTION_MATCHING
    min_over_modes: str = MOTION_MIN_OVER_MODES
    convention: str = "ours"  # the MotionConvention's name
    epa_clip: bool = False  # the convention's EPA clip, applied to the aggregate


def _as_float(x: np.ndarray, name: str, shape_tail: tuple[int, ...], ndim: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != ndim or (shape_tail and a.shape[-len(shape_tail) :] != shape_tail):
        raise ValueError(f"{name} must have {ndim} dims ending in {shape_tail}, got {a.shape}")
    return a


def match_greedy_by_confidence(
    pred_current_xy: np.ndarray,
    confidence: np.ndarray,
    gt_current_xy: np.ndarray,
    max_distance_m: float = MATCH_DISTANCE_M,
) -> list[tuple[int, int]]:
    """Greedy matching by decreasing confidence -> [(pred index, gt index), ...] in matching order.

    Each prediction takes the nearest unmatched ground truth strictly within `max_distance_m`.
    """
    pred_xy = np.asarray(pred_current_xy, dtype=np.float64).reshape(-1, 2)
    gt_xy = np.asarray(gt_current_xy, dtype=np.float64).reshape(-1, 2)
    conf = np.asarray(confidence, dtype=np.float64).reshape(-1)
    if len(conf) != len(pred_xy):
        raise ValueError(f"confidence {conf.shape} does not fit pred_current_xy {pred_xy.shape}")
    if len(pred_xy) == 0 or len(gt_xy) == 0:
        return []
    dist = np.linalg.norm(pred_xy[:, None, :] - gt_xy[None, :, :], axis=-1)  # (N, G)
    dist = np.where(np.isfinite(dist), dist, np.inf)
    order = np.argsort(-np.where(np.isfinite(conf), conf, -np.inf), kind="stable")
    taken = np.zeros(len(gt_xy), dtype=bool)
    pairs: list[tuple[int, int]] = []
    for p in order:
        if not np.isfinite(conf[p]):
            continue
        d = np.where(taken, np.inf, dist[p])
        g = int(np.argmin(d))
        if d[g] < max_distance_m:
            taken[g] = True
            pairs.append((int(p), g))
    return pairs


def match_hungarian(
    pred_current_xy: np.ndarray,
    confidence: np.ndarray,
    gt_current_xy: np.ndarray,
    max_distance_m: float = MATCH_DISTANCE_M,
) -> list[tuple[int, int]]:
    """Hungarian matching -> [(pred index, gt index), ...] in decreasing confidence of the prediction.

    Maximises the number of pairs strictly closer than `max_distance_m`, then minimises their total
    centre distance. Predictions with a non-finite confidence or centre are never matched.
    """
    from scipy.optimize import linear_sum_assignment

    pred_xy = np.asarray(pred_current_xy, dtype=np.float64).reshape(-1, 2)
    gt_xy = np.asarray(gt_current_xy, dtype=np.float64).reshape(-1, 2)
    conf = np.asarray(confidence, dtype=np.float64).reshape(-1)
    if len(conf) != len(pred_xy):
        raise ValueError(f"confidence {conf.shape} does not fit pred_current_xy {pred_xy.shape}")
    if len(pred_xy) == 0 or len(gt_xy) == 0:
        return []
    dist = np.linalg.norm(pred_xy[:, None, :] - gt_xy[None, :, :], axis=-1)  # (N, G)
    ok = np.isfinite(dist) & (dist < max_distance_m) & np.isfinite(conf)[:, None]
    rows, cols = linear_sum_assignment(np.where(ok, dist, _UNMATCHABLE_COST))
    pairs = [(int(p), int(g)) for p, g in zip(rows, cols) if ok[p, g]]
    return sorted(pairs, key=lambda pg: (-conf[pg[0]], pg[0]))


def motion_frame_metrics(
    pred_trajs: np.ndarray,
    pred_scores: np.ndarray,
    pred_current_xy: np.ndarray,
    gt_trajs: np.ndarray,
    gt_valid: np.ndarray | None,
    gt_current_xy: np.ndarray,
    pred_confidence: np.ndarray | None = None,
    num_modes: int | None = MOTION_MODES,
    num_steps: int | None = MOTION_STEPS,
    convention: MotionConvention = MOTION_OURS,
) -> MotionFrameResult:
    """One frame's motion-prediction sums and counts (see the module docstring for every choice).

    `num_modes` / `num_steps` are the shapes the protocol demands (6, 12); pass None to accept
    others (for experiments; numbers are then not comparable with published ones).
    """
    k_empty = num_modes or MOTION_MODES
    t_empty = num_steps or MOTION_STEPS
    if np.size(pred_trajs) == 0:  # no predictions, in whatever empty shape
        pred_trajs = np.zeros((0, k_empty, t_empty, 2))
        pred_scores = np.zeros((0, k_empty))
        pred_current_xy = np.zeros((0, 2))
        pred_confidence = None if pred_confidence is None else np.zeros(0)
    if np.size(gt_trajs) == 0:  # no ground truth
        gt_trajs = np.zeros((0, t_empty, 2))
        gt_valid = None
        gt_current_xy = np.zeros((0, 2))
    pred_trajs = _as_float(pred_trajs, "pred_trajs", (2,), 4)
    n, k, t = pred_trajs.shape[:3]
    gt_trajs = _as_float(gt_trajs, "gt_trajs", (2,), 3)
    g = gt_trajs.shape[0]
    if num_modes is not None and k != num_modes and n > 0:
        raise ValueError(f"pred_trajs has {k} modes, the protocol uses {num_modes}")
    if num_steps is not None and t != num_steps and n > 0:
        raise ValueError(f"pred_trajs has {t} steps, the protocol uses {num_steps}")
    if num_steps is not None and gt_trajs.shape[1] != num_steps and g > 0:
        raise ValueError(f"gt_trajs has {gt_trajs.shape[1]} steps, the protocol uses {num_steps}")
    if n > 0 and g > 0 and gt_trajs.shape[1] != t:
        raise ValueError(f"pred_trajs has {t} steps but gt_trajs {gt_trajs.shape[1]}")
    t_gt = gt_trajs.shape[1]
    scores = np.asarray(pred_scores, dtype=np.float64)
    if scores.shape != (n, k):
        raise ValueError(f"pred_scores must be ({n}, {k}), got {np.shape(pred_scores)}")
    if pred_confidence is None:
        conf = scores.max(axis=1) if k else np.full(n, -np.inf)
    else:
        conf = np.asarray(pred_confidence, dtype=np.float64).reshape(-1)
        if conf.shape != (n,):
            raise ValueError(f"pred_confidence must be ({n},), got {conf.shape}")
    pred_xy = np.asarray(pred_current_xy, dtype=np.float64).reshape(-1, 2)
    if len(pred_xy) != n:
        raise ValueError(f"pred_current_xy must be ({n}, 2), got {np.shape(pred_current_xy)}")
    gt_xy = np.asarray(gt_current_xy, dtype=np.float64).reshape(-1, 2)
    if len(gt_xy) != g:
        raise ValueError(f"gt_current_xy must be ({g}, 2), got {np.shape(gt_current_xy)}")
    valid = np.ones((g, t_gt), dtype=bool) if gt_valid is None else np.asarray(gt_valid, dtype=bool)
    if valid.shape != (g, t_gt):
        raise ValueError(f"gt_valid must be ({g}, {t_gt}), got {valid.shape}")

    evaluable = valid.any(axis=1)  # (G,)
    kept = np.arange(g)  # ground-truth agents that take part in the matching
    if convention.invalid_last_step == DROP_INVALID_LAST:
        kept = np.flatnonzero(valid[:, -1]) if t_gt else kept[:0]
    match = match_hungarian if convention.matching == HUNGARIAN else match_greedy_by_confidence
    pairs = [(p, int(kept[gi])) for p, gi in match(pred_xy, conf, gt_xy[kept])]
    sum_ade = sum_fde = 0.0
    matched = misses = hits = 0
    for p, gi in pairs:
        if not evaluable[gi]:
            continue
        m = valid[gi]  # (T,)
        err = np.linalg.norm(pred_trajs[p] - gt_trajs[gi][None], axis=-1)  # (K, T)
        err = np.where(np.isfinite(err), err, np.inf)[:, m]  # (K, valid T)
        min_ade = float(np.min(err.mean(axis=1)))
        min_fde = float(np.min(err[:, -1]))
        matched += 1
        sum_ade += min_ade
        sum_fde += min_fde
        if convention.miss == MISS_MIN_FDE:
            misses += int(min_fde > MISS_THRESHOLD_M)
        else:
            misses += int(bool(np.all(err.max(axis=1) > MISS_THRESHOLD_M)))
        hits += int(min_fde < HIT_THRESHOLD_M)
    return MotionFrameResult(
        sum_min_ade_m=sum_ade,
        sum_min_fde_m=sum_fde,
        num_matched=matched,
        num_misses=misses,
        num_hits=hits,
        num_false_positives=n - len(pairs),
        num_gt=int(evaluable[kept].sum()),
        num_pred=n,
        matched_pairs=tuple(pairs),
        matching=convention.matching,
        convention=convention.name,
        epa_clip=convention.epa_clip,
    )


def _ratio(num: float, den: float) -> float:
    return float(num) / den if den > 0 else math.nan


MOTION_TOTALS = ("sum_min_ade_m", "sum_min_fde_m", "num_matched", "num_misses", "num_hits",
                 "num_false_positives", "num_gt")


def motion_totals(results: Iterable[MotionFrameResult]) -> dict[str, float]:
    """The sums of the MOTION_TOTALS fields over frames (JSON-ready; add them across episodes)."""
    results = list(results)
    return {k: float(sum(getattr(r, k) for r in results)) for k in MOTION_TOTALS}


def motion_from_totals(totals: dict[str, float], convention: MotionConvention = MOTION_OURS) -> dict[str, float]:
    """MOTION_TOTALS sums -> {"min_ade_m", "min_fde_m", "miss_rate", "epa"} (NaN where undefined)."""
    epa = _ratio(totals["num_hits"] - EPA_FALSE_POSITIVE_WEIGHT * totals["num_false_positives"], totals["num_gt"])
    return {
        "min_ade_m": _ratio(totals["sum_min_ade_m"], totals["num_matched"]),
        "min_fde_m": _ratio(totals["sum_min_fde_m"], totals["num_matched"]),
        "miss_rate": _ratio(totals["num_misses"], totals["num_matched"]),
        "epa": max(0.0, epa) if convention.epa_clip and not math.isnan(epa) else epa,
    }


def aggregate_motion(results: Iterable[MotionFrameResult]) -> dict[str, float]:
    """Totals over frames -> {"min_ade_m", "min_fde_m", "miss_rate", "epa"} (NaN where undefined).

    Every result must come from the same convention (its ``epa_clip`` applies to the total).

    minADE / minFDE / miss rate are over all matched evaluable agents of all frames; EPA is
    (total hits - 0.5 * total false positives) / total evaluable ground-truth agents.
    """
    results = list(results)
    kinds = {(r.convention, r.matching, r.min_over_modes, r.epa_clip) for r in results}
    if len(kinds) > 1:
        raise ValueError(f"cannot aggregate results of different conventions {sorted(kinds)}; aggregate each apart")
    epa_clip = bool(results[0].epa_clip) if results else False
    return motion_from_totals(motion_totals(results), MotionConvention(epa_clip=epa_clip))


_MOTION_COLUMNS = (Column("min_ade_m", "minADE", unit="m"), Column("min_fde_m", "minFDE", unit="m"),
                   Column("miss_rate", "MR"), Column("epa", "EPA"))
SPEC = MetricSpec(
    name="motion",
    tier="open_loop",
    columns=(*_MOTION_COLUMNS, *(Column(c.key + PUBLISHED_SUFFIX, f"{c.title} (published)", unit=c.unit)
                                 for c in _MOTION_COLUMNS)),
    depends_on=("predictions", "agent_futures_xy_m", "agent_futures_valid", "agents_mask"),
)
