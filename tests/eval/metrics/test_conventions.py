"""The published code's metric conventions beside ours (METRICS.md): hand-computed cases.

Each published-code variant's expected value is worked out by hand from that code's definition
as we understand it (cited per test); ours follows METRICS.md. The code is not reproduced here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from eval.metrics.open_loop import (
    EGO_LENGTH_M,
    MOTION_OURS,
    MOTION_PUBLISHED,
    OURS,
    PUBLISHED,
    MotionConvention,
    PlanningConvention,
    aggregate_motion,
    l2_errors,
    motion_frame_metrics,
    occupancy_collision_flags,
    occupancy_collisions,
    plan_headings,
    rasterise_boxes,
    sparse_collision_flags,
    sparse_collisions,
)
from eval.metrics.open_loop.conventions import (
    BOX_TEST,
    CENTRAL_DIFFERENCE,
    CONVENTION_CHOICES,
    COUNT_MASKED_AS_NO_COLLISION,
    POLYGON_FILL,
    SKIP_INCOMPLETE_SAMPLE,
    AHEAD_ALONG_HEADING,
)
from eval.metrics.open_loop.motion import (
    DROP_INVALID_LAST,
    HUNGARIAN,
    MISS_MIN_FDE,
    MOTION_CONVENTION_CHOICES,
    MOTION_MODES,
    MOTION_STEPS,
)

FAR_BOX = [40.0, 40.0, 0.0, 1.0, 1.0]


def _agents(batch: int, step_boxes: dict[tuple[int, int], list[float]]) -> tuple[np.ndarray, np.ndarray]:
    """One agent per sample, present at the given (sample, step) -> (B, 6, 1, 5), (B, 6, 1)."""
    boxes = np.tile(np.array(FAR_BOX), (batch, 6, 1, 1))
    valid = np.zeros((batch, 6, 1), dtype=bool)
    for (b, t), box in step_boxes.items():
        boxes[b, t, 0] = box
        valid[b, t, 0] = True
    return boxes, valid


def _straight(y_m: float = 0.0, batch: int = 1) -> np.ndarray:
    return np.tile(np.stack([np.arange(1, 7) * 2.0, np.full(6, y_m)], -1), (batch, 1, 1))  # (B, 6, 2)


# ---- the presets -------------------------------------------------------------------------------


def test_every_choice_is_named_with_both_values_and_its_code():
    for name, choice in {**CONVENTION_CHOICES, **MOTION_CONVENTION_CHOICES}.items():
        assert set(choice) >= {"alternatives", "ours", "published", "published_code", "metrics"}, name
        assert choice["ours"] != choice["published"], name
        assert {str(choice["ours"]), str(choice["published"])} <= set(map(str, choice["alternatives"])), name
        assert choice["published_code"], name
    for field, value in OURS.choices().items():
        assert CONVENTION_CHOICES[field]["ours"] == value
        assert CONVENTION_CHOICES[field]["published"] == PUBLISHED.choices()[field]
    with pytest.raises(ValueError, match="partial_future"):
        PlanningConvention(partial_future="sometimes")
    with pytest.raises(ValueError, match="matching"):
        MotionConvention(matching="random")


# ---- GT mask and denominator -------------------------------------------------------------------


def _two_samples_both_colliding_at_3s():
    """Sample 0: the plan collides at 3 s, its logged trajectory does not; sample 1: both do."""
    plans = _straight(batch=2)
    plans[:, 5] = [10.0, 0.0]
    gts = _straight(-20.0, batch=2)
    gts[1, 5] = [10.0, 0.3]
    boxes, valid = _agents(2, {(0, 5): [10.5, 0.0, 0.0, 2.0, 1.0], (1, 5): [10.5, 0.0, 0.0, 2.0, 1.0]})
    return plans, gts, boxes, valid


def test_gt_masked_steps_count_as_non_collisions_in_the_published_code():
    """ST-P3 planning_metrics.py PlanningMetric.evaluate_coll / compute (and UniAD, VAD planning_metric.py,
    SparseDrive planning_eval.py PlanningMetric): a step where the ground truth collides adds 0 to the
    collision sum, and the rate divides by all samples. Two samples, both plans collide at 3 s, the second's
    ground truth too: theirs (1 + 0) / 2 = 0.5; ours drops the masked step: 1 / 1 = 1.0."""
    plans, gts, boxes, valid = _two_samples_both_colliding_at_3s()
    keep = PlanningConvention(gt_mask_denominator=COUNT_MASKED_AS_NO_COLLISION)
    for convention, expected in ((OURS, 1.0), (keep, 0.5), (PUBLISHED, 0.5)):
        occ = occupancy_collisions(plans, gts, boxes, valid, convention=convention)
        assert occ["obj_box_col"]["per_step"]["obj_box_col_3s"] == expected, convention.name
        assert occ["obj_col"]["per_step"]["obj_col_3s"] == expected, convention.name
        sparse = sparse_collisions(plans, gts, boxes, valid, convention=convention)
        assert sparse["gt_masked"]["per_step"]["col_3s"] == expected, convention.name
        assert sparse["unmasked"]["per_step"]["col_3s"] == 1.0  # no mask: both collide
    # Running mean to 3 s: waypoints 0..4 are clear in both samples; ours (0 x 5 + 1) / 6, theirs (0 x 5 + 0.5) / 6.
    assert occupancy_collisions(plans, gts, boxes, valid)["obj_box_col"]["running_mean"]["obj_box_col_3s"] == \
        pytest.approx(1.0 / 6)
    assert occupancy_collisions(plans, gts, boxes, valid, convention=PUBLISHED)["obj_box_col"]["running_mean"][
        "obj_box_col_3s"] == pytest.approx(0.5 / 6)


# ---- obj_col masked by the box test ------------------------------------------------------------


def test_obj_col_is_masked_by_the_box_test_in_the_published_code():
    """ST-P3 planning_metrics.py PlanningMetric.evaluate_coll (UniAD and VAD alike): obj_col's mask is the
    ground truth's box collision (gt_box_coll), not its point test. Here the logged waypoint's cell is free
    but its ego box covers the agent, and the plan's waypoint cell is occupied: ours counts obj_col 1 / 1;
    masked by the box test the step is excluded (ours' denominator) or counted as 0 / 1 (published)."""
    plans = _straight()
    plans[0, 5] = [10.0, 0.0]  # waypoint cell centre (10.25, 0.25)
    gts = _straight()
    gts[0, 5] = [9.0, 0.0]  # its cell centre (9.25, 0.25) is free; its box, x in [7.458, 11.542], covers the agent
    boxes, valid = _agents(1, {(0, 5): [10.25, 0.25, 0.0, 0.4, 0.4]})  # covers the one cell centre (10.25, 0.25)
    gt_point, gt_box = occupancy_collision_flags(gts, boxes, valid)
    assert not gt_point[0, 5] and gt_box[0, 5]
    assert occupancy_collision_flags(plans, boxes, valid)[0][0, 5]
    assert occupancy_collisions(plans, gts, boxes, valid)["obj_col"]["per_step"]["obj_col_3s"] == 1.0
    box_mask = PlanningConvention(obj_col_gt_mask=BOX_TEST)
    assert math.isnan(occupancy_collisions(plans, gts, boxes, valid, convention=box_mask)["obj_col"]["per_step"][
        "obj_col_3s"])
    assert occupancy_collisions(plans, gts, boxes, valid, convention=PUBLISHED)["obj_col"]["per_step"][
        "obj_col_3s"] == 0.0


# ---- L2 with partial futures -------------------------------------------------------------------


def test_samples_with_incomplete_futures_are_skipped_by_vad_and_sparsedrive():
    """VAD compute_planner_metric_stp3 (fut_valid_flag) and SparseDrive planning_eval.py planning_eval
    (incomplete ground truth skipped): a sample whose future lacks any waypoint is left out entirely.
    Sample 0: 1 m off everywhere, complete; sample 1: 3 m off, waypoints 4 and 5 missing. Ours, per
    waypoint: 2 m at waypoints 0..3, 1 m at 4, 5; theirs: sample 0 only, 1 m everywhere."""
    gt = np.zeros((2, 6, 2))
    plans = np.zeros((2, 6, 2))
    plans[0, :, 1], plans[1, :, 1] = 1.0, 3.0
    valid = np.ones((2, 6), dtype=bool)
    valid[1, 4:] = False
    ours = l2_errors(plans, gt, valid)
    assert ours["per_step"] == pytest.approx({"l2_1s": 2.0, "l2_2s": 2.0, "l2_3s": 1.0, "l2_avg": 5.0 / 3})
    assert ours["running_mean"]["l2_3s"] == pytest.approx((4 * 2.0 + 2 * 1.0) / 6)
    for convention in (PlanningConvention(partial_future=SKIP_INCOMPLETE_SAMPLE), PUBLISHED):
        theirs = l2_errors(plans, gt, valid, convention=convention)
        assert theirs["per_step"] == pytest.approx({"l2_1s": 1.0, "l2_2s": 1.0, "l2_3s": 1.0, "l2_avg": 1.0})
        assert theirs["running_mean"]["l2_avg"] == pytest.approx(1.0)


# ---- sparse collision against SparseDrive's planning_eval.py ------------------------------------


def test_sparsedrive_box_centre_is_half_a_metre_ahead_along_the_heading():
    """SparseDrive planning_eval.py check_collision: the ego box centre is moved 0.5 m along its heading
    before the overlap test. Straight ahead, at (6, 0) the 4.084 m box's front is at 8.042 m; an agent
    starting 0.3 m beyond it is clear for us and hit by the box pushed to 8.542 m."""
    plans = _straight()
    front_m = 6.0 + EGO_LENGTH_M / 2.0
    boxes, valid = _agents(1, {(0, 2): [front_m + 0.3 + 0.25, 0.0, 0.0, 0.5, 0.5]})
    assert not sparse_collision_flags(plans, boxes, valid).any()
    ahead = PlanningConvention(sparse_box_centre=AHEAD_ALONG_HEADING)
    assert sparse_collision_flags(plans, boxes, valid, convention=ahead)[0].tolist() == [False, False, True] + [False] * 3
    assert sparse_collision_flags(plans, boxes, valid, convention=PUBLISHED)[0, 2]
    # A centimetre short of the pushed front still misses.
    boxes[0, 2, 0, 0] = front_m + 0.5 + 0.01 + 0.25
    assert not sparse_collision_flags(plans, boxes, valid, convention=ahead).any()


def test_sparsedrive_headings_are_central_differences():
    """SparseDrive planning_eval.py get_yaw: the heading at waypoint k is the direction of waypoint k+1 minus
    waypoint k-1 (the origin before the first), the last a backward difference. For (1,0), (2,0), (2,1),
    (2,2), (2,3), (2,4): theirs 0, atan2(1, 1), pi/2, pi/2, pi/2, pi/2; ours (backward) 0, 0, pi/2, ..."""
    plans = np.array([[[1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [2.0, 2.0], [2.0, 3.0], [2.0, 4.0]]])
    half = np.pi / 2
    assert plan_headings(plans, method=CENTRAL_DIFFERENCE)[0] == pytest.approx([0.0, np.pi / 4] + [half] * 4)
    assert plan_headings(plans)[0] == pytest.approx([0.0, 0.0] + [half] * 4)
    # At waypoint 1, (2, 0): an agent at (2.7, 1.9) is inside the box turned to 45 deg (local 1.84 m ahead,
    # 0.85 m left: within 2.042 x 0.925) and 0.875 m beyond the unturned box's side.
    boxes, valid = _agents(1, {(0, 1): [2.7, 1.9, 0.0, 0.2, 0.2]})
    assert not sparse_collision_flags(plans, boxes, valid).any()
    central = PlanningConvention(sparse_heading=CENTRAL_DIFFERENCE)
    assert sparse_collision_flags(plans, boxes, valid, convention=central)[0].tolist() == [False, True] + [False] * 4


def test_sparsedrive_holds_the_heading_only_when_the_whole_trajectory_is_short():
    """SparseDrive planning_eval.py get_yaw: the heading is held (straight ahead) for every step only when the
    first and last waypoints are less than 0.5 m apart; otherwise every step uses its central difference,
    however short. Ours holds per step below 0.5 m (METRICS.md)."""
    creeping = np.array([[[0.0, 0.6], [0.1, 0.6], [0.2, 0.6], [0.3, 0.6], [0.35, 0.6], [0.4, 0.6]]])
    # Ours: 0.6 m from the origin to waypoint 0 sets pi/2, every later step (< 0.5 m) keeps it.
    assert plan_headings(creeping)[0] == pytest.approx([np.pi / 2] * 6)
    # Theirs: 0.4 m first to last -> straight ahead (0 in our frame) throughout.
    assert plan_headings(creeping, method=CENTRAL_DIFFERENCE)[0] == pytest.approx([0.0] * 6)
    diagonal = np.array([[[0.2 * k, 0.2 * k] for k in range(1, 7)]])  # 0.28 m steps, 1.41 m in all
    assert plan_headings(diagonal)[0] == pytest.approx([0.0] * 6)  # every step short: the initial heading
    # Theirs: 1.41 m first to last, so no hold: waypoint 0 takes (0.4, 0.4) - origin, the rest likewise pi/4.
    assert plan_headings(diagonal, method=CENTRAL_DIFFERENCE)[0] == pytest.approx([np.pi / 4] * 6)


# ---- the occupancy raster ---------------------------------------------------------------------


def test_polygon_fill_always_marks_a_cell_where_cell_centres_miss():
    """ST-P3's label rasterisation and UniAD / VAD planning_metric.py get_birds_eye_view_label /
    _get_poly_region_in_image: box corners rounded to pixels, then cv2.fillPoly, which marks at least the
    pixel of a box that rounds to a point. Cell i has its centre at -50 + 0.5 (i + 0.5) m."""
    # 0.4 m pedestrian centred on a cell corner (0, 0): the nearest centres are 0.25 m away -> no cell here.
    # Its corners +-0.2 m -> cell coordinates 99.5 +- 0.4 -> rounded 99 and 100 -> a 2 x 2 square.
    ped = np.array([[0.0, 0.0, 0.0, 0.4, 0.4]])
    assert rasterise_boxes(ped).sum() == 0
    filled = rasterise_boxes(ped, raster=POLYGON_FILL)
    assert filled.sum() == 4 and filled[99:101, 99:101].all()
    # 0.3 m box at (0, 0.25): x corners round to 99 and 100, y corners (99.7, 100.3) both to 100 -> 2 cells.
    thin = rasterise_boxes(np.array([[0.0, 0.25, 0.0, 0.3, 0.3]]), raster=POLYGON_FILL)
    assert thin.sum() == 2 and thin[99, 100] and thin[100, 100]
    # 0.3 m box on a cell centre (0.25, 0.25): one cell under both rules.
    on_centre = np.array([[0.25, 0.25, 0.0, 0.3, 0.3]])
    assert rasterise_boxes(on_centre).sum() == rasterise_boxes(on_centre, raster=POLYGON_FILL).sum() == 1


def test_a_pedestrian_between_cell_centres_collides_only_under_polygon_fill():
    """The same rule in the collision test (ST-P3 / UniAD / VAD): a 0.3 m pedestrian at (10, 0) under the ego
    box (centre (10.5, 0)) covers no cell centre (9.75, 10.25; -0.25, 0.25), so ours sees no collision; its
    corners round to cells 119..120 x 99..100, all under the ego box, so the polygon fill does."""
    plans = _straight()
    plans[0, 5] = [10.0, 0.0]
    boxes, valid = _agents(1, {(0, 5): [10.0, 0.0, 0.0, 0.3, 0.3]})
    assert not occupancy_collision_flags(plans, boxes, valid)[1].any()
    assert occupancy_collision_flags(plans, boxes, valid, raster=POLYGON_FILL)[1][0].tolist() == [False] * 5 + [True]
    out = occupancy_collisions(plans, _straight(-20.0), boxes, valid, convention=PlanningConvention(
        occupancy_raster=POLYGON_FILL))
    assert out["obj_box_col"]["per_step"]["obj_box_col_3s"] == 1.0
    assert occupancy_collisions(plans, _straight(-20.0), boxes, valid)["obj_box_col"]["per_step"][
        "obj_box_col_3s"] == 0.0


# ---- motion metrics against ViP3D's script ----------------------------------------------------

K, T = MOTION_MODES, MOTION_STEPS
TIMES = np.arange(1, T + 1) * 0.5


def _line(y: float = 0.0) -> np.ndarray:
    return np.stack([4.0 * TIMES, np.full(T, y)], -1)  # (T, 2)


def _frame(preds, gts, pred_xy, gt_xy, conf=None, gt_valid=None, convention=MOTION_OURS):
    trajs = np.stack([np.repeat(p[None], K, axis=0) for p in preds]) if preds else np.zeros((0, K, T, 2))
    scores = np.full((len(preds), K), 1.0 / K)
    return motion_frame_metrics(trajs, scores, np.asarray(pred_xy, float).reshape(-1, 2), np.stack(gts),
                                gt_valid, np.asarray(gt_xy, float).reshape(-1, 2),
                                pred_confidence=None if conf is None else np.asarray(conf, float),
                                convention=convention)


def test_hungarian_matching_against_greedy():
    """ViP3D's prediction metrics, as we understand them, assign predictions to ground truth with the
    Hungarian method. A (confidence 0.9) is 0.5 m from G1 and 1.2 m from G2, B (0.5) 1.0 m from G1 and 2.7 m
    from G2. Greedy (ours): A takes G1, B has nothing within 2 m (a false positive). Hungarian: A-G2 and B-G1.
    A predicts G2's future and B G1's exactly: greedy minADE 20 m and EPA (0 - 0.5) / 2 = -0.25; Hungarian
    minADE 0 and EPA 2 / 2 = 1."""
    g1, g2 = _line(0.0), _line(20.0)
    args = ([g2, g1], [g1, g2], [[0.0, 0.0], [1.5, 0.0]], [[0.5, 0.0], [-1.2, 0.0]], [0.9, 0.5])
    greedy = _frame(*args)
    assert greedy.matched_pairs == ((0, 0),) and greedy.num_false_positives == 1
    assert aggregate_motion([greedy]) == pytest.approx({"min_ade_m": 20.0, "min_fde_m": 20.0, "miss_rate": 1.0,
                                                        "epa": -0.25})
    hungarian = _frame(*args, convention=MotionConvention(matching=HUNGARIAN))
    assert sorted(hungarian.matched_pairs) == [(0, 1), (1, 0)] and hungarian.num_false_positives == 0
    assert aggregate_motion([hungarian]) == pytest.approx({"min_ade_m": 0.0, "min_fde_m": 0.0, "miss_rate": 0.0,
                                                           "epa": 1.0})


def test_epa_is_clipped_at_zero_in_vip3d():
    """ViP3D's EPA, as we understand it, is max(0, (hits - 0.5 FP) / GT). One ground truth, three predictions
    none within 2 m: ours (0 - 1.5) / 1 = -1.5, ViP3D 0."""
    g = _line()
    preds, pred_xy = [g, g, g], [[10.0, 0.0], [20.0, 0.0], [30.0, 0.0]]
    assert aggregate_motion([_frame(preds, [g], pred_xy, [[0.0, 0.0]])])["epa"] == pytest.approx(-1.5)
    clipped = _frame(preds, [g], pred_xy, [[0.0, 0.0]], convention=MOTION_PUBLISHED)
    assert aggregate_motion([clipped])["epa"] == 0.0


def test_a_miss_is_defined_by_min_fde_in_vip3d():
    """ViP3D's miss rate, as we understand it: a miss when minFDE > 2 m. Every mode is 3 m off until the last
    step and exact there: ours (every mode's largest error > 2 m) a miss, ViP3D's not."""
    g = _line()
    pred = g + np.array([0.0, 3.0])
    pred[-1] = g[-1]
    ours = aggregate_motion([_frame([pred], [g], [[0.0, 0.0]], [[0.0, 0.0]])])
    assert ours["miss_rate"] == 1.0 and ours["min_fde_m"] == 0.0
    theirs = aggregate_motion([_frame([pred], [g], [[0.0, 0.0]], [[0.0, 0.0]],
                                      convention=MotionConvention(miss=MISS_MIN_FDE))])
    assert theirs["miss_rate"] == 0.0


def test_agents_with_an_invalid_last_step_are_dropped_by_vip3d():
    """ViP3D's script, as we understand it, evaluates only ground-truth agents valid at the last future step.
    G1 is complete, G2 misses its last two steps; each is predicted exactly. Ours: 2 hits of 2, EPA 1;
    ViP3D's: G2 is dropped before matching, its prediction is a false positive: EPA (1 - 0.5) / 1 = 0.5."""
    g1, g2 = _line(0.0), _line(10.0)
    valid = np.ones((2, T), dtype=bool)
    valid[1, -2:] = False
    args = ([g1, g2], [g1, g2], [[0.0, 0.0], [0.0, 10.0]], [[0.0, 0.0], [0.0, 10.0]])
    ours = _frame(*args, gt_valid=valid)
    assert (ours.num_gt, ours.num_hits, ours.num_false_positives) == (2, 2, 0)
    assert aggregate_motion([ours])["epa"] == 1.0
    dropped = _frame(*args, gt_valid=valid, convention=MotionConvention(invalid_last_step=DROP_INVALID_LAST))
    assert (dropped.num_gt, dropped.num_hits, dropped.num_false_positives) == (1, 1, 1)
    assert aggregate_motion([dropped])["epa"] == 0.5


def test_results_of_different_conventions_are_not_aggregated_together():
    g = _line()
    a = _frame([g], [g], [[0.0, 0.0]], [[0.0, 0.0]])
    b = _frame([g], [g], [[0.0, 0.0]], [[0.0, 0.0]], convention=MOTION_PUBLISHED)
    assert b.convention == "published" and b.matching == HUNGARIAN
    with pytest.raises(ValueError, match="conventions"):
        aggregate_motion([a, b])
