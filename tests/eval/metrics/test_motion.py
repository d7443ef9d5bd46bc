"""Motion-prediction metrics (METRICS.md, "Motion prediction"): hand-computed cases."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from eval.metrics.open_loop import (
    MOTION_MATCHING,
    MOTION_MODES,
    MOTION_STEPS,
    MotionFrameResult,
    aggregate_motion,
    match_greedy_by_confidence,
    motion_frame_metrics,
)

K, T = MOTION_MODES, MOTION_STEPS
TIMES = np.arange(1, T + 1) * 0.5


def straight(v: float = 4.0, y: float = 0.0, x0: float = 0.0) -> np.ndarray:
    """(T, 2): from (x0, y) at v m/s along +x."""
    return np.stack([x0 + v * TIMES, np.full(T, y)], -1)


def frame(preds, gt, scores=None, pred_xy=None, gt_xy=None, gt_valid=None, **kw) -> MotionFrameResult:
    """preds: list of (K, T, 2); gt: list of (T, 2). Current centres default to the origin row-wise."""
    pred_trajs = np.asarray(preds, dtype=float).reshape(-1, K, T, 2)
    gt_trajs = np.asarray(gt, dtype=float).reshape(-1, T, 2)
    n, g = len(pred_trajs), len(gt_trajs)
    scores = np.full((n, K), 1.0 / K) if scores is None else np.asarray(scores, dtype=float)
    pred_xy = np.zeros((n, 2)) if pred_xy is None else np.asarray(pred_xy, dtype=float)
    gt_xy = np.zeros((g, 2)) if gt_xy is None else np.asarray(gt_xy, dtype=float)
    return motion_frame_metrics(pred_trajs, scores, pred_xy, gt_trajs, gt_valid, gt_xy, **kw)


def modes(*trajs: np.ndarray) -> np.ndarray:
    """Up to K mode trajectories, padded with a far-away mode -> (K, T, 2)."""
    far = straight(y=50.0)
    return np.stack(list(trajs) + [far] * (K - len(trajs)))


def test_perfect_prediction():
    gt = straight()
    r = frame([modes(*[gt] * K)], [gt])
    assert (r.num_matched, r.num_misses, r.num_hits, r.num_false_positives, r.num_gt) == (1, 0, 1, 0, 1)
    assert r.matching == MOTION_MATCHING == "greedy_by_confidence"
    assert aggregate_motion([r]) == {"min_ade_m": 0.0, "min_fde_m": 0.0, "miss_rate": 0.0, "epa": 1.0}


def test_constant_one_metre_offset():
    gt = straight()
    r = frame([modes(*[gt + [0.0, 1.0]] * K)], [gt])
    out = aggregate_motion([r])
    assert out["min_ade_m"] == pytest.approx(1.0)
    assert out["min_fde_m"] == pytest.approx(1.0)
    assert out["miss_rate"] == 0.0  # 1 m < 2 m everywhere
    assert out["epa"] == 1.0


def test_min_over_modes_picks_the_good_mode():
    gt = straight()
    # mode 3 is 0.5 m off, the others 10 m off; the confidences do not matter for minADE
    bad = gt + [0.0, 10.0]
    m = np.stack([bad, bad, bad, gt + [0.0, 0.5], bad, bad])
    r = frame([m], [gt], scores=[[0.9, 0.05, 0.05, 0.0, 0.0, 0.0]])
    out = aggregate_motion([r])
    assert out["min_ade_m"] == pytest.approx(0.5)
    assert out["min_fde_m"] == pytest.approx(0.5)
    assert out["miss_rate"] == 0.0 and out["epa"] == 1.0


def test_min_ade_and_min_fde_are_minimised_independently():
    gt = straight()
    a = gt.copy()
    a[-1] += [0.0, 3.0]  # ADE 0.25, FDE 3
    b = gt + [0.0, 1.0]  # ADE 1, FDE 1
    r = frame([modes(a, b)], [gt])
    assert r.sum_min_ade_m == pytest.approx(3.0 / T)
    assert r.sum_min_fde_m == pytest.approx(1.0)
    assert r.min_over_modes == "independent"


@pytest.mark.parametrize("peak, missed", [(2.1, True), (1.9, False), (2.0, False)])
def test_miss_is_the_largest_pointwise_distance_over_two_metres(peak, missed):
    gt = straight()
    pred = gt.copy()
    pred[4] += [0.0, peak]  # one mid-horizon point off by `peak`, the end point exact
    r = frame([modes(*[pred] * K)], [gt])
    assert r.num_misses == int(missed)
    assert r.sum_min_fde_m == 0.0 and r.num_hits == 1  # FDE says nothing about the miss
    assert aggregate_motion([r])["miss_rate"] == float(missed)


def test_miss_needs_every_mode_to_miss():
    gt = straight()
    off = gt + [0.0, 2.1]
    assert frame([modes(off, off, off, off, off, off)], [gt]).num_misses == 1
    assert frame([modes(off, off, off, off, off, gt + [0.0, 1.9])], [gt]).num_misses == 0


def test_hit_threshold_on_min_fde():
    gt = straight()
    assert frame([modes(*[gt + [0.0, 1.99]] * K)], [gt]).num_hits == 1
    r = frame([modes(*[gt + [0.0, 2.0]] * K)], [gt])
    assert r.num_hits == 0 and r.num_matched == 1
    assert aggregate_motion([r])["epa"] == 0.0


def test_false_positive_lowers_epa_by_half_over_g():
    gts = [straight(), straight(y=10.0)]
    gt_xy = [[0.0, 0.0], [0.0, 10.0]]
    good = [modes(*[gts[0]] * K), modes(*[gts[1]] * K)]
    base = aggregate_motion([frame(good, gts, gt_xy=gt_xy, pred_xy=gt_xy)])
    assert base["epa"] == 1.0
    ghost = modes(*[straight(y=-20.0)] * K)
    r = frame(good + [ghost], gts, gt_xy=gt_xy, pred_xy=gt_xy + [[0.0, -20.0]])
    assert r.num_false_positives == 1 and r.num_pred == 3
    out = aggregate_motion([r])
    assert out["epa"] == pytest.approx(1.0 - 0.5 / 2)
    assert out["min_ade_m"] == 0.0  # the false positive is not in minADE


def test_unmatched_gt_counts_in_epa_only():
    gts = [straight(), straight(y=10.0)]
    r = frame([modes(*[gts[0]] * K)], gts, gt_xy=[[0.0, 0.0], [0.0, 10.0]])
    assert (r.num_matched, r.num_gt, r.num_hits) == (1, 2, 1)
    out = aggregate_motion([r])
    assert out["epa"] == 0.5 and out["min_ade_m"] == 0.0 and out["miss_rate"] == 0.0


def test_matching_requires_current_centre_within_two_metres():
    gt = straight()
    for dx, matched in [(1.9, True), (2.0, False), (2.5, False)]:
        r = frame([modes(*[gt] * K)], [gt], pred_xy=[[dx, 0.0]])
        assert r.num_matched == int(matched)
        assert r.num_false_positives == int(not matched)


def test_greedy_matching_by_confidence():
    gt = straight()
    good = modes(*[gt] * K)
    bad = modes(*[gt + [0.0, 5.0]] * K)
    # two predictions near one GT: the more confident one (index 1, the bad one) takes it
    r = frame([good, bad], [gt], scores=[[0.4] * K, [0.6] * K], pred_xy=[[0.1, 0.0], [0.5, 0.0]])
    assert r.matched_pairs == ((1, 0),)
    assert r.num_false_positives == 1 and r.num_hits == 0 and r.num_misses == 1
    assert aggregate_motion([r])["epa"] == pytest.approx(-0.5)
    # swap the confidences and put the good one farther from the GT centre: confidence beats distance
    r = frame([good, bad], [gt], scores=[[0.6] * K, [0.4] * K], pred_xy=[[1.5, 0.0], [0.1, 0.0]])
    assert r.matched_pairs == ((0, 0),)
    assert r.num_hits == 1 and r.num_false_positives == 1
    # pred_confidence overrides the max over the mode scores
    r = frame(
        [good, bad], [gt], scores=[[0.6] * K, [0.4] * K], pred_xy=[[1.5, 0.0], [0.1, 0.0]], pred_confidence=[0.1, 0.9]
    )
    assert r.matched_pairs == ((1, 0),)


def test_greedy_takes_the_nearest_unmatched_gt():
    # one prediction between two GTs, nearer the second; then a second prediction takes the first
    pairs = match_greedy_by_confidence(
        [[1.2, 0.0], [0.0, 0.0]], [0.9, 0.5], [[0.0, 0.0], [2.0, 0.0]]
    )
    assert pairs == [(0, 1), (1, 0)]
    # greedy, not optimal: the confident prediction takes the GT the other one needed
    pairs = match_greedy_by_confidence([[1.0, 0.0], [-0.5, 0.0]], [0.9, 0.5], [[0.0, 0.0], [2.5, 0.0]])
    assert pairs == [(0, 0)]


def test_validity_mask_ade_over_valid_steps_fde_at_last_valid():
    gt = straight()
    pred = gt + [0.0, 1.0]
    pred[8:] += [0.0, 100.0]  # garbage where the GT is missing
    valid = np.zeros((1, T), bool)
    valid[0, :8] = True
    pred[7] = gt[7] + [0.0, 1.5]  # the last valid step
    r = frame([modes(*[pred] * K)], [gt], gt_valid=valid)
    assert r.sum_min_ade_m == pytest.approx((7 * 1.0 + 1.5) / 8)
    assert r.sum_min_fde_m == pytest.approx(1.5)
    assert r.num_misses == 0 and r.num_hits == 1


def test_invalid_gt_values_are_ignored_and_gt_without_future_is_not_evaluable():
    gt = straight()
    gts = np.stack([gt, np.full((T, 2), np.nan)])
    valid = np.ones((2, T), bool)
    valid[1] = False
    r = frame([modes(*[gt] * K), modes(*[gt] * K)], gts, gt_xy=[[0.0, 0.0], [0.0, 5.0]],
              pred_xy=[[0.0, 0.0], [0.0, 5.0]], gt_valid=valid)
    assert r.num_gt == 1 and r.num_matched == 1 and r.num_false_positives == 0
    assert aggregate_motion([r]) == {"min_ade_m": 0.0, "min_fde_m": 0.0, "miss_rate": 0.0, "epa": 1.0}


def test_non_finite_predictions_never_win():
    gt = straight()
    nan_mode = np.full((T, 2), np.nan)
    r = frame([modes(nan_mode, gt + [0.0, 1.0])], [gt])
    assert r.sum_min_ade_m == pytest.approx(1.0)
    r = frame([modes(*[nan_mode] * K)], [gt])
    assert r.num_misses == 1 and r.num_hits == 0 and math.isinf(r.sum_min_ade_m)


def test_empty_inputs():
    no_pred = motion_frame_metrics(np.zeros((0, K, T, 2)), np.zeros((0, K)), np.zeros((0, 2)),
                                   np.zeros((0, T, 2)), np.zeros((0, T), bool), np.zeros((0, 2)))
    assert (no_pred.num_gt, no_pred.num_pred, no_pred.num_matched) == (0, 0, 0)
    out = aggregate_motion([no_pred])
    assert all(math.isnan(v) for v in out.values())
    assert all(math.isnan(v) for v in aggregate_motion([]).values())
    # GT but no predictions: every GT unmatched, EPA 0, minADE undefined
    r = motion_frame_metrics(np.zeros((0,)), np.zeros((0,)), np.zeros((0,)), straight()[None], None, np.zeros((1, 2)))
    out = aggregate_motion([r])
    assert r.num_gt == 1 and out["epa"] == 0.0 and math.isnan(out["min_ade_m"]) and math.isnan(out["miss_rate"])
    # predictions but no GT: all false positives, EPA undefined (no GT)
    r = motion_frame_metrics(np.zeros((2, K, T, 2)), np.ones((2, K)), np.zeros((2, 2)), np.zeros((0, T, 2)), None,
                             np.zeros((0, 2)))
    assert r.num_false_positives == 2 and math.isnan(aggregate_motion([r])["epa"])


def test_aggregation_divides_totals_not_frame_means():
    gt = straight()
    one = frame([modes(*[gt + [0.0, 1.0]] * K)], [gt])  # ADE 1 on one agent
    gts = [straight(), straight(y=10.0), straight(y=20.0)]
    xy = [[0.0, 0.0], [0.0, 10.0], [0.0, 20.0]]
    three = frame([modes(*[g] * K) for g in gts], gts, gt_xy=xy, pred_xy=xy)  # ADE 0 on three agents
    ghost = frame([modes(*[gt] * K)], [gt], pred_xy=[[30.0, 0.0]])  # a false positive, a missed GT
    out = aggregate_motion([one, three, ghost])
    assert out["min_ade_m"] == pytest.approx(1.0 / 4)
    assert out["epa"] == pytest.approx((4 - 0.5) / 5)


def test_result_is_frozen_and_shapes_checked():
    r = frame([modes(straight())], [straight()])
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.num_hits = 3  # type: ignore[misc]
    with pytest.raises(ValueError, match="modes"):
        motion_frame_metrics(np.zeros((1, 5, T, 2)), np.zeros((1, 5)), np.zeros((1, 2)), np.zeros((1, T, 2)), None,
                             np.zeros((1, 2)))
    with pytest.raises(ValueError, match="steps"):
        motion_frame_metrics(np.zeros((1, K, 6, 2)), np.zeros((1, K)), np.zeros((1, 2)), np.zeros((1, 6, 2)), None,
                             np.zeros((1, 2)))
    with pytest.raises(ValueError, match="gt_valid"):
        motion_frame_metrics(np.zeros((1, K, T, 2)), np.zeros((1, K)), np.zeros((1, 2)), np.zeros((1, T, 2)),
                             np.ones((1, 6), bool), np.zeros((1, 2)))
    # other shapes on request
    r = motion_frame_metrics(np.zeros((1, 2, 6, 2)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 6, 2)), None,
                             np.zeros((1, 2)), num_modes=None, num_steps=None)
    assert r.num_hits == 1
