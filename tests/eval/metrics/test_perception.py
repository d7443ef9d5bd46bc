"""Perception metrics (METRICS.md, "Perception"): hand-computed cases for detection, tracking and map.

Expected values are worked out by hand from the definitions of nuscenes-devkit (detection
accumulate / calc_ap / calc_tp; tracking compute_thresholds / motar) and MapTR (tpfp, Chamfer,
VOC 'area' AP), as we understand them (see each module's docstring).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.scene import AgentClass, MapElementType
from eval.metrics.perception import (
    PERCEPTION_CHOICES,
    PERCEPTION_COLUMNS,
    DetectionAccumulation,
    MapAccumulation,
    PerceptionAccumulation,
    TrackingSequence,
    aligned_iou,
    average_precision_area,
    calc_ap,
    chamfer_distance,
    compute_detection,
    compute_map,
    compute_tracking,
    detection_frame,
    map_frame,
    perception_metrics,
    recall_thresholds,
    resample_polylines,
    tracking_frame,
)

VEH, PED, STATIC = int(AgentClass.VEHICLE), int(AgentClass.PEDESTRIAN), int(AgentClass.STATIC)
CAR = [10.0, 0.0, 0.0, 4.0, 2.0, 5.0, 0.0]  # x, y, yaw, length, width, vx, vy


def box(x=10.0, y=0.0, yaw=0.0, length=4.0, width=2.0, vx=5.0, vy=0.0) -> list[float]:
    return [x, y, yaw, length, width, vx, vy]


def det(preds, scores, labels, gts, gt_labels):
    return detection_frame(np.array(preds, float).reshape(-1, 7), scores, labels,
                           np.array(gts, float).reshape(-1, 7), gt_labels)


def aps(result, name="vehicle"):
    return [result.ap[name][th] for th in (0.5, 1.0, 2.0, 4.0)]


# ---- detection -------------------------------------------------------------------------------


def test_a_perfect_detection_scores_one():
    r = compute_detection(det([CAR], [0.9], [VEH], [CAR], [VEH]))
    assert aps(r) == pytest.approx([1.0] * 4)
    assert (r.mean_ap, r.mate_m, r.mase, r.maoe_rad, r.mave_mps) == pytest.approx((1.0, 0.0, 0.0, 0.0, 0.0))
    assert r.nds == pytest.approx(1.0)  # (5 * 1 + 4 * (1 - 0)) / 9


def test_centre_distance_just_inside_and_exactly_at_a_threshold():
    # 1.99 m off: a TP at 2 and 4 m, a FP at 0.5 and 1 m -> APs 0, 0, 1, 1.
    near = compute_detection(det([box(x=11.99)], [0.9], [VEH], [CAR], [VEH]))
    assert aps(near) == pytest.approx([0.0, 0.0, 1.0, 1.0]) and near.mean_ap == pytest.approx(0.5)
    assert near.mate_m == pytest.approx(1.99)  # the TP errors are measured at 2 m
    # Exactly 2 m: the match is strict (distance < threshold), so only the 4 m threshold matches.
    at = compute_detection(det([box(x=12.0)], [0.9], [VEH], [CAR], [VEH]))
    assert aps(at) == pytest.approx([0.0, 0.0, 0.0, 1.0]) and at.mean_ap == pytest.approx(0.25)
    assert at.mate_m == 1.0 and at.nds == pytest.approx(5 * 0.25 / 9)  # no TP at 2 m: every error is 1


def test_ap_with_half_the_ground_truth_found():
    # rec = [0.5], prec = [1]: interpolated precision 1 up to recall 0.5, 0 beyond. Recall points 0.11 .. 1.00
    # (90): 40 at precision 1 -> (40 * (1 - 0.1)) / 90 / 0.9 = 40 / 90.
    r = compute_detection(det([CAR], [0.9], [VEH], [CAR, box(y=20.0)], [VEH, VEH]))
    assert aps(r) == pytest.approx([40.0 / 90] * 4)


def test_ap_when_a_false_positive_outranks_the_true_positive():
    # Order: FP (0.9), TP (0.8); one ground truth: rec = [0, 1], prec = [0, 0.5] -> precision 0.5 r on the
    # recall points; sum over r = 0.21 .. 1.00 of (0.5 r - 0.1) = 0.005 * 4840 - 8 = 16.2 -> 16.2 / 90 / 0.9 = 0.2.
    r = compute_detection(det([box(x=30.0), CAR], [0.9, 0.8], [VEH, VEH], [CAR], [VEH]))
    assert aps(r) == pytest.approx([0.2] * 4)


def test_ap_when_a_false_positive_follows_the_true_positive():
    # Order: TP (0.8), FP (0.7): rec = [1, 1], prec = [1, 0.5]; np.interp gives 1 below recall 1 and the last
    # value, 0.5, at recall 1: (89 * 0.9 + 0.4) / 90 / 0.9 = 80.5 / 81.
    r = compute_detection(det([box(x=30.0), CAR], [0.7, 0.8], [VEH, VEH], [CAR], [VEH]))
    assert aps(r) == pytest.approx([80.5 / 81] * 4)


def test_true_positive_errors_and_nds():
    # 0.3 m off; 5 x 2 m against 4 x 2 m: IoU 8 / 10 -> ASE 0.2; yaw 0.2 rad; velocity (8, 4) against (5, 0): 5 m/s.
    r = compute_detection(det([box(x=10.3, yaw=0.2, length=5.0, vx=8.0, vy=4.0)], [0.9], [VEH], [CAR], [VEH]))
    assert (r.mate_m, r.mase, r.maoe_rad, r.mave_mps) == pytest.approx((0.3, 0.2, 0.2, 5.0))
    assert r.nds == pytest.approx((5 * 1.0 + 0.7 + 0.8 + 0.8 + 0.0) / 9)  # mAVE 5 -> 1 - min(1, 5) = 0
    assert aligned_iou(np.array([4.0, 2.0]), np.array([2.0, 1.0])) == pytest.approx(2.0 / 8.0)


def test_rotated_boxes_orientation_error_wraps_around_pi():
    r = compute_detection(det([box(yaw=-3.1)], [0.9], [VEH], [box(yaw=3.1)], [VEH]))
    assert r.maoe_rad == pytest.approx(2 * math.pi - 6.2)
    # A box turned by 90 degrees (4 x 2 against 2 x 4 after aligning yaw, nuScenes' scale error compares sizes
    # only): IoU 4 / 12.
    turned = compute_detection(det([box(yaw=math.pi / 2, length=2.0, width=4.0)], [0.9], [VEH], [CAR], [VEH]))
    assert turned.maoe_rad == pytest.approx(math.pi / 2) and turned.mase == pytest.approx(1 - 4.0 / 12.0)


def test_greedy_matching_by_score_takes_the_nearest_untaken_ground_truth():
    # G1 at x = 10, G2 at x = 11.5; P1 (0.9) at 10.6, P2 (0.8) at 10.4. Each threshold matches on its own:
    # at 0.5 m P1's nearest (G1, 0.6 m) is too far and stays free, so P2 takes it (0.4 m); at 1 m P1 takes G1
    # and P2's nearest free one, G2, is 1.1 m away (FP); at 2 and 4 m P1 takes G1 and P2 G2.
    acc = det([box(x=10.6), box(x=10.4)], [0.9, 0.8], [VEH, VEH], [CAR, box(x=11.5)], [VEH, VEH])
    assert acc.tp.tolist() == [[False, True, True, True], [True, False, True, True]]
    assert acc.tp_errors[:, 0] == pytest.approx([0.6, 1.1])  # errors at 2 m
    # Same scores: nuScenes visits the later prediction first (sorted((score, index))[::-1]).
    tied = det([box(x=10.6), box(x=10.4)], [0.9, 0.9], [VEH, VEH], [CAR], [VEH])
    assert tied.tp[:, 3].tolist() == [False, True]


def test_matching_is_within_a_class_and_the_mean_over_classes_present():
    # A pedestrian prediction on a vehicle: a pedestrian FP, the vehicle missed. Static has no ground truth
    # and is not in the mean; vehicle AP 0 and pedestrian absent from the ground truth -> mAP 0.
    r = compute_detection(det([CAR], [0.9], [PED], [CAR], [VEH]))
    assert set(r.ap) == {"vehicle"} and r.mean_ap == 0.0 and r.num_pred["pedestrian"] == 1
    both = compute_detection(det([CAR, box(y=10.0, length=0.5, width=0.5)], [0.9, 0.9], [VEH, PED],
                                 [CAR, box(y=10.0, length=0.5, width=0.5)], [VEH, PED]))
    assert both.ap_per_class == pytest.approx({"vehicle": 1.0, "pedestrian": 1.0})
    assert both.mean_ap == pytest.approx(1.0)


def test_no_predictions_no_ground_truth_and_an_empty_scene():
    none = compute_detection(det([], [], [], [CAR], [VEH]))
    assert none.mean_ap == 0.0 and (none.mate_m, none.mase, none.maoe_rad, none.mave_mps) == (1.0, 1.0, 1.0, 1.0)
    assert none.nds == 0.0
    for r in (compute_detection(det([CAR], [0.9], [VEH], [], [])), compute_detection(det([], [], [], [], [])),
              compute_detection([])):
        assert math.isnan(r.mean_ap) and math.isnan(r.nds) and r.ap == {}


def test_the_range_is_the_observation_square():
    # Centres beyond |x| or |y| = 51.2 m are left out, ground truth and predictions alike.
    acc = det([box(x=51.3)], [0.9], [VEH], [box(x=51.3), box(y=-51.2)], [VEH, VEH])
    assert len(acc.scores) == 0 and acc.num_gt.tolist() == [1, 0, 0, 0]


def test_detection_pools_episodes_exactly():
    # Frame 1: a TP (0.9); frame 2: a FP (0.95) and a missed box. Pooled: FP, TP of 2 ground truths:
    # rec [0, 0.5], prec [0, 0.5] -> precision r up to recall 0.5: sum_{k=11}^{50} (k/100 - 0.1) = 8.2 -> 8.2 / 81.
    f1 = det([CAR], [0.9], [VEH], [CAR], [VEH])
    f2 = det([box(x=30.0)], [0.95], [VEH], [CAR], [VEH])
    assert compute_detection([f1, f2]).ap["vehicle"][2.0] == pytest.approx(8.2 / 81)
    assert compute_detection(f1).mean_ap == pytest.approx(1.0) and compute_detection(f2).mean_ap == 0.0
    assert DetectionAccumulation.concatenate([f1, f2]).frames == 2


def test_bad_inputs_are_refused_by_name():
    with pytest.raises(ValueError, match="pred_boxes must be"):
        detection_frame(np.zeros((1, 5)), [0.5], [0], np.zeros((0, 7)), [])
    with pytest.raises(ValueError, match="pred_scores has non-finite"):
        detection_frame([CAR], [np.nan], [0], [CAR], [0])
    with pytest.raises(ValueError, match="pred_labels"):
        detection_frame([CAR], [0.5], [0, 1], [CAR], [0])


# ---- tracking ---------------------------------------------------------------------------------


def track(frames, preds, gts):
    """preds / gts: per frame a list of (x, y, id[, score, label]) -> a TrackingSequence."""
    out = []
    for f in range(frames):
        p = preds[f] if f < len(preds) else []
        g = gts[f] if f < len(gts) else []
        out.append(tracking_frame(np.array([q[:2] for q in p], float).reshape(-1, 2), [q[3] if len(q) > 3 else 0.9
                                  for q in p], [q[4] if len(q) > 4 else VEH for q in p], [q[2] for q in p],
                                  np.array([q[:2] for q in g], float).reshape(-1, 2), [VEH] * len(g),
                                  [q[2] for q in g]))
    return TrackingSequence.of(out)


def test_a_perfect_track():
    seq = track(5, [[(f, 0.1, 7)] for f in range(5)], [[(f, 0.0, 3)] for f in range(5)])
    r = compute_tracking(seq)
    assert (r.amota, r.amotp_m, r.id_switches) == pytest.approx((1.0, 0.1, 0.0))


def test_an_id_switch_is_counted_and_caps_the_recall():
    # Frames 0-1 track 7, frames 2-3 track 8 on the same object: MATCH, MATCH, SWITCH, MATCH -> IDS 1.
    # nuScenes' thresholds come from the MATCH scores only and its MOTAR takes r = matches / GT with
    # motmetrics' matches (switches excluded): r reaches 3 / 4, and there 1 - (0 + 1 + 0 - (1 - 3/4) 4) / (3/4 4)
    # = 1 (as we read the code, the switch cancels out of MOTAR). Of the 40 recall points, the 29 <= 0.75 score
    # MOTAR 1 and MOTP 0, the other 11 the worst, 0 and 2 m.
    seq = track(4, [[(f, 0.0, 7 if f < 2 else 8)] for f in range(4)], [[(f, 0.0, 3)] for f in range(4)])
    r = compute_tracking(seq)
    assert r.id_switches == 1.0 and r.amota == pytest.approx(29 / 40) and r.amotp_m == pytest.approx(11 * 2.0 / 40)


def test_false_positive_tracks_lower_motar():
    # A true track (score 0.9) on the object for 4 frames, a ghost track (0.95) in 2 of them. Match scores
    # [0.9] * 4 -> every recall threshold is 0.9, both tracks pass: MOTAR = 1 - 2 FP / 4 matches = 0.5.
    preds = [[(f, 0.0, 7, 0.9)] + ([(f, 30.0, 9, 0.95)] if f < 2 else []) for f in range(4)]
    r = compute_tracking(track(4, preds, [[(f, 0.0, 3)] for f in range(4)]))
    assert r.amota == pytest.approx(0.5) and r.amotp_m == pytest.approx(0.0)


def test_unreached_recall_thresholds_score_the_worst_values():
    # Two objects, only one tracked (0.2 m off): recall reaches 0.5; of the 40 recall points
    # linspace(0.1, 1, 40), 18 are <= 0.5 (MOTAR 1, MOTP 0.2), the other 22 score 0 and 2 m.
    gts = [[(f, 0.0, 3), (f, 10.0, 4)] for f in range(4)]
    r = compute_tracking(track(4, [[(f, 0.2, 7)] for f in range(4)], gts))
    assert r.amota == pytest.approx(18 / 40) and r.amotp_m == pytest.approx((18 * 0.2 + 22 * 2.0) / 40)
    thresholds, recalls = recall_thresholds(np.full(4, 0.9), 8)
    assert np.isnan(thresholds).sum() == 22 and recalls[0] == 0.1 and recalls[-1] == 1.0


def test_no_tracks_untracked_boxes_and_repeated_ids():
    gts = [[(f, 0.0, 3)] for f in range(3)]
    # Untracked (id 0) boxes are not tracks: AMOTA 0, AMOTP 2 m (our choice for a class with no match).
    r = compute_tracking(track(3, [[(f, 0.0, 0)] for f in range(3)], gts))
    assert (r.amota, r.amotp_m) == (0.0, 2.0) and math.isnan(r.id_switches)
    # An id repeated within a frame keeps its best-scoring box (here the one on the object).
    frame = tracking_frame(np.array([[0.0, 0.0], [20.0, 0.0]]), [0.9, 0.5], [VEH, VEH], [7, 7],
                           np.array([[0.0, 0.0]]), [VEH], [3])
    assert frame.pred_xy.tolist() == [[0.0, 0.0]]
    # A track of another class does not match; no ground truth at all: NaN.
    assert compute_tracking(track(3, [[(f, 0.0, 7, 0.9, PED)] for f in range(3)], gts)).amota == 0.0
    assert math.isnan(compute_tracking(track(2, [[(0.0, 0.0, 7)]], [])).amota)


def test_tracking_pools_sequences():
    perfect = track(4, [[(f, 0.0, 7)] for f in range(4)], [[(f, 0.0, 3)] for f in range(4)])
    missed = track(4, [], [[(f, 0.0, 3)] for f in range(4)])
    # 8 objects, 4 matches (recall 0.5): 18 of 40 recall points reached with MOTAR 1.
    assert compute_tracking([perfect, missed]).amota == pytest.approx(18 / 40)
    assert compute_tracking([perfect, missed]).sequences == 2


# ---- map --------------------------------------------------------------------------------------

LINE = np.stack([np.linspace(0.0, 10.0, 11), np.zeros(11)], -1)  # 10 m along x


def mp(preds, scores, labels, gts, gt_labels):
    return map_frame(np.array(preds, float).reshape(len(preds), -1, 2) if len(preds) else np.zeros((0, 2, 2)),
                     scores, labels, np.array(gts, float).reshape(len(gts), -1, 2) if len(gts) else
                     np.zeros((0, 2, 2)), gt_labels)


DIV = int(MapElementType.DIVIDER)


def test_resampling_and_chamfer_distance():
    corner = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]])  # two 1 m segments
    assert resample_polylines(corner, 5)[0] == pytest.approx(np.array([[0, 0], [0.5, 0], [1, 0], [1, 0.5], [1, 1]]))
    assert resample_polylines(np.array([[[2.0, 3.0], [2.0, 3.0]]]), 3)[0].tolist() == [[2.0, 3.0]] * 3
    a = resample_polylines(LINE[None])
    assert chamfer_distance(a, a + [0.0, 0.3])[:, 0] == pytest.approx([0.3])
    # A = (0, 0), (1, 0); B = (0, 0), (3, 0): A to B nearest 0 and 1 (mean 0.5), B to A 0 and 2 (mean 1) -> 0.75.
    pa, pb = np.array([[[0.0, 0.0], [1.0, 0.0]]]), np.array([[[0.0, 0.0], [3.0, 0.0]]])
    assert chamfer_distance(pa, pb)[0, 0] == pytest.approx(0.75) and chamfer_distance(pb, pa)[0, 0] == pytest.approx(0.75)


def test_map_thresholds_miss_by_a_centimetre():
    for offset, expected in ((0.49, [1.0, 1.0, 1.0]), (0.51, [0.0, 1.0, 1.0]), (0.5, [0.0, 1.0, 1.0]),
                             (1.6, [0.0, 0.0, 0.0])):
        r = compute_map(mp([LINE + [0.0, offset]], [0.9], [DIV], [LINE], [DIV]))
        assert [r.ap["divider"][th] for th in (0.5, 1.0, 1.5)] == pytest.approx(expected), offset
    r = compute_map(mp([LINE + [0.0, 0.6]], [0.9], [DIV], [LINE], [DIV]))
    assert r.mean_ap == pytest.approx(2.0 / 3) and r.ap_per_threshold == pytest.approx({0.5: 0.0, 1.0: 1.0, 1.5: 1.0})


def test_each_prediction_is_compared_with_its_nearest_ground_truth_only():
    # MapTR: P1 (0.9) 0.1 m from A takes A; P2 (0.8) 0.4 m from A, 0.8 m from B: its nearest, A, is taken, so
    # it is a FP at 1.0 m although B is within 1.0 m. tp [1, 0] of 2: recall [0.5, 0.5], precision [1, 0.5]:
    # the area under the envelope is 0.5 * 1.
    r = compute_map(mp([LINE + [0, 0.1], LINE + [0, 0.4]], [0.9, 0.8], [DIV, DIV], [LINE, LINE + [0, 1.2]],
                       [DIV, DIV]))
    assert r.ap["divider"][1.0] == pytest.approx(0.5)
    assert average_precision_area(np.array([0.5, 0.5, 1.0]), np.array([1.0, 0.5, 2 / 3])) == pytest.approx(
        0.5 + 0.5 * 2 / 3)


def test_map_classes_empty_scenes_and_range():
    # A crossing prediction on a divider: matching is within a class.
    assert compute_map(mp([LINE], [0.9], [int(MapElementType.CROSSING)], [LINE], [DIV])).mean_ap == 0.0
    assert compute_map(mp([], [], [], [LINE], [DIV])).ap["divider"] == {0.5: 0.0, 1.0: 0.0, 1.5: 0.0}
    assert math.isnan(compute_map(mp([LINE], [0.9], [DIV], [], [])).mean_ap)
    assert math.isnan(compute_map(mp([], [], [], [], [])).mean_ap)
    far = mp([LINE + [60.0, 0.0]], [0.9], [DIV], [LINE + [60.0, 0.0]], [DIV])  # every point beyond 51.2 m
    assert len(far.scores) == 0 and far.num_gt.sum() == 0
    centre = compute_map(mp([LINE], [0.9], [int(MapElementType.CENTERLINE)], [LINE],
                            [int(MapElementType.CENTERLINE)]))
    assert centre.ap_per_class == {"centerline": 1.0}
    assert calc_ap(np.ones(101)) == pytest.approx(1.0)


# ---- an episode's accumulation ------------------------------------------------------------------


def test_episode_accumulation_round_trips_and_pools():
    d1 = det([CAR], [0.9], [VEH], [CAR], [VEH])
    d2 = det([box(x=30.0)], [0.95], [VEH], [CAR], [VEH])
    m1 = mp([LINE], [0.8], [DIV], [LINE], [DIV])
    t1 = track(2, [[(0.0, 0.0, 7)], [(1.0, 0.0, 7)]], [[(0.0, 0.0, 3)], [(1.0, 0.0, 3)]])
    a = PerceptionAccumulation.of_frames([d1], [m1], [t1])
    b = PerceptionAccumulation.of_frames([d2], [MapAccumulation.empty()], [TrackingSequence.empty()])
    for acc in (a, b):
        back = PerceptionAccumulation.decode(acc.encode())
        assert perception_metrics(back) == pytest.approx(perception_metrics(acc), nan_ok=True)
    pooled = perception_metrics([PerceptionAccumulation.decode(a.encode()), PerceptionAccumulation.decode(b.encode())])
    assert set(pooled) == set(PERCEPTION_COLUMNS)
    assert pooled["det_ap_vehicle"] == pytest.approx(8.2 / 81) and pooled["map_ap_divider"] == 1.0
    assert pooled["trk_amota"] == pytest.approx(1.0)
    assert perception_metrics(a)["det_map"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="prefix"):
        PerceptionAccumulation.decode("garbage")
    assert "NDS" in PERCEPTION_CHOICES["nds"] and "fifth" in PERCEPTION_CHOICES["nds"]
    assert "51.2" in PERCEPTION_CHOICES["range"] and "20" in PERCEPTION_CHOICES["map_resample_points"]
