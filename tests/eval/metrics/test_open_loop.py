"""Open-loop planning metrics (METRICS.md, "Open-loop planning"): hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from envs.geometry import boxes_overlap
from envs.scene import Command
from eval.metrics.open_loop import (
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    command_from_future,
    l2_errors,
    occupancy_collision_flags,
    occupancy_collisions,
    plan_headings,
    rasterise_boxes,
    sparse_collision_flags,
    sparse_collisions,
)

FAR_BOX = [40.0, 40.0, 0.0, 1.0, 1.0]  # an agent nowhere near the ego


def _agents_at(step_boxes: dict[int, list[float]], steps: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """One agent, present only at the given steps -> (1, 6, 1, 5) boxes, (1, 6, 1) mask."""
    boxes = np.tile(np.array(FAR_BOX), (1, steps, 1, 1))
    valid = np.zeros((1, steps, 1), dtype=bool)
    for t, box in step_boxes.items():
        boxes[0, t, 0] = box
        valid[0, t, 0] = True
    return boxes, valid


def _straight(y_m: float = 0.0) -> np.ndarray:
    return np.stack([np.arange(1, 7) * 2.0, np.full(6, y_m)], -1)[None]  # (1, 6, 2)


# ---- L2 ----------------------------------------------------------------------------------


def test_l2_conventions_differ_on_linearly_growing_error():
    gt = np.zeros((1, 6, 2))
    plan = np.stack([np.zeros(6), np.arange(1, 7, dtype=float)], -1)[None]  # error k+1 m at waypoint k
    out = l2_errors(plan, gt)
    # per step: waypoints 1, 3, 5 -> 2, 4, 6 m
    assert out["per_step"] == pytest.approx({"l2_1s": 2.0, "l2_2s": 4.0, "l2_3s": 6.0, "l2_avg": 4.0})
    # running mean: mean(1,2), mean(1..4), mean(1..6)
    assert out["running_mean"] == pytest.approx({"l2_1s": 1.5, "l2_2s": 2.5, "l2_3s": 3.5, "l2_avg": 2.5})


def test_l2_masks_invalid_ground_truth_and_averages_batch():
    gt = np.zeros((2, 6, 2))
    plan = np.zeros((2, 6, 2))
    plan[0, :, 0] = 1.0  # sample 0: 1 m everywhere
    plan[1, :, 0] = 3.0  # sample 1: 3 m everywhere, but its waypoint 5 is invalid
    valid = np.ones((2, 6), dtype=bool)
    valid[1, 5] = False
    out = l2_errors(plan, gt, valid)
    assert out["per_step"]["l2_1s"] == pytest.approx(2.0)
    assert out["per_step"]["l2_3s"] == pytest.approx(1.0)  # only sample 0 at 3 s
    assert out["running_mean"]["l2_3s"] == pytest.approx((5 * 2.0 + 1.0) / 6)


# ---- occupancy ---------------------------------------------------------------------------


def test_rasterise_counts_cell_centres_inside_box_edges_included():
    # 1 m box from -0.25 to 0.75 on both axes: cell centres -0.25, 0.25, 0.75 -> 3 x 3 cells.
    occ = rasterise_boxes(np.array([[0.25, 0.25, 0.0, 1.0, 1.0]]))
    assert occ.shape == (200, 200)
    assert occ.sum() == 9
    assert occ[99:102, 99:102].all()  # cell 100 has centre 0.25


def test_occupancy_agent_under_waypoint_gives_obj_col():
    plan = _straight()
    plan[0, 1] = [10.1, 0.1]
    gt = _straight(y_m=-20.0)  # the logged trajectory is elsewhere: no mask
    boxes, valid = _agents_at({1: [10.1, 0.1, 0.0, 1.0, 1.0]})
    obj_col, obj_box_col = occupancy_collision_flags(plan, boxes, valid)
    assert obj_col[0].tolist() == [False, True, False, False, False, False]
    assert obj_box_col[0].tolist() == [False, True, False, False, False, False]
    out = occupancy_collisions(plan, gt, boxes, valid)
    assert out["obj_col"]["per_step"] == pytest.approx(
        {"obj_col_1s": 1.0, "obj_col_2s": 0.0, "obj_col_3s": 0.0, "obj_col_avg": 1.0 / 3}
    )
    assert out["obj_col"]["running_mean"] == pytest.approx(
        {"obj_col_1s": 0.5, "obj_col_2s": 0.25, "obj_col_3s": 1.0 / 6, "obj_col_avg": (0.5 + 0.25 + 1.0 / 6) / 3}
    )
    assert out["gt_obj_col"]["per_step"]["obj_col_1s"] == 0.0


def test_occupancy_agent_beside_ego_box_gives_box_col_only():
    plan = _straight()
    plan[0, 5] = [10.0, 0.0]  # ego box centre (10.5, 0): y in [-0.925, 0.925]; waypoint cell centre (10.25, 0.25)
    boxes, valid = _agents_at({5: [10.5, 1.2, 0.0, 2.0, 1.0]})  # y in [0.7, 1.7]: covers cell centre y = 0.75
    obj_col, obj_box_col = occupancy_collision_flags(plan, boxes, valid)
    assert not obj_col.any()
    assert obj_box_col[0].tolist() == [False] * 5 + [True]
    out = occupancy_collisions(plan, _straight(-20.0), boxes, valid)
    assert out["obj_box_col"]["per_step"]["obj_box_col_3s"] == 1.0
    assert out["obj_col"]["per_step"]["obj_col_3s"] == 0.0
    # Moving the agent just out of reach of every ego-box cell centre clears it (centres at 0.75 m; box from 0.76 m).
    boxes[0, 5, 0] = [10.5, 1.26, 0.0, 2.0, 1.0]
    assert not occupancy_collision_flags(plan, boxes, valid)[1].any()


def test_occupancy_ego_box_is_not_rotated_and_sits_ahead_of_waypoint():
    # Ego heading +y (moving left); an agent just behind the waypoint along x is still hit by the
    # unrotated 4.084 m box centred 0.5 m ahead: x in [-1.542, 2.542].
    plan = np.stack([np.zeros(6), np.arange(1, 7, dtype=float)], -1)[None]
    boxes, valid = _agents_at({2: [2.25, 3.0, 0.0, 0.5, 0.5]})  # x in [2.0, 2.5], covers cell centre 2.25
    assert occupancy_collision_flags(plan, boxes, valid)[1][0, 2]
    boxes[0, 2, 0, 0] = -1.75  # behind: x in [-2.0, -1.5]; cell centres -1.75 < -1.542 -> free
    assert not occupancy_collision_flags(plan, boxes, valid)[1][0, 2]


def test_occupancy_excludes_steps_where_ground_truth_collides():
    plans = np.concatenate([_straight(), _straight()], axis=0)  # (2, 6, 2)
    plans[0, 5] = [10.0, 0.0]  # sample 0: plan collides at 3 s ...
    gts = np.concatenate([_straight(-20.0), _straight(-20.0)], axis=0)
    gts[0, 5] = [10.0, 0.3]  # ... and so does its ground truth: the step is excluded
    gts[1, 5] = [10.0, 0.3]  # sample 1: only the ground truth collides; plan is clear
    plans[1, 5] = [10.0, -20.0]
    boxes = np.tile(np.array(FAR_BOX), (2, 6, 1, 1))
    valid = np.zeros((2, 6, 1), dtype=bool)
    boxes[:, 5, 0] = [10.5, 0.0, 0.0, 2.0, 1.0]
    valid[:, 5, 0] = True
    out = occupancy_collisions(plans, gts, boxes, valid)
    # Both samples' steps 5 are excluded (ground truth collides): no valid sample remains.
    assert np.isnan(out["obj_box_col"]["per_step"]["obj_box_col_3s"])
    # Running mean skips the empty step: steps 0..4 have no collision.
    assert out["obj_box_col"]["running_mean"]["obj_box_col_3s"] == 0.0
    # The ground-truth audit sees both collisions.
    assert out["gt_obj_box_col"]["per_step"]["obj_box_col_3s"] == 1.0
    # Only sample 0's ground truth collides: sample 1 stays, and its plan is clear -> 0 / 1.
    gts[1, 5] = [10.0, -20.0]
    out = occupancy_collisions(plans, gts, boxes, valid)
    assert out["obj_box_col"]["per_step"]["obj_box_col_3s"] == 0.0
    unmasked = occupancy_collision_flags(plans, boxes, valid)[1][:, 5].mean()
    assert unmasked == 0.5  # without the mask the rate would be 0.5


# ---- sparse ------------------------------------------------------------------------------


def _turning_left() -> np.ndarray:
    return np.stack([np.zeros(6), np.arange(1, 7, dtype=float)], -1)[None]  # heading +y from step 0


def test_sparse_rotated_box_misses_what_unrotated_box_hits():
    plan = _turning_left()  # step 2 at (0, 3), heading pi/2: box x in [-0.925, 0.925], y in [0.958, 5.042]
    agent = [1.8, 3.0, 0.0, 0.5, 0.5]  # x in [1.55, 2.05]: inside the unrotated x range [-2.042, 2.042]
    boxes, valid = _agents_at({2: agent})
    unrotated = np.array([0.0, 3.0, 0.0, EGO_LENGTH_M, EGO_WIDTH_M])
    assert boxes_overlap(unrotated, np.array(agent))
    assert not sparse_collision_flags(plan, boxes, valid).any()
    # The occupancy metric, unrotated, does call it a collision.
    assert occupancy_collision_flags(plan, boxes, valid)[1][0, 2]


def test_sparse_rotated_box_hits_what_unrotated_box_misses():
    plan = _turning_left()
    agent = [0.0, 4.8, 0.0, 0.5, 0.5]  # y in [4.55, 5.05]: beyond the unrotated y range [2.075, 3.925]
    boxes, valid = _agents_at({2: agent})
    unrotated = np.array([0.0, 3.0, 0.0, EGO_LENGTH_M, EGO_WIDTH_M])
    assert not boxes_overlap(unrotated, np.array(agent))
    flags = sparse_collision_flags(plan, boxes, valid)
    assert flags[0].tolist() == [False, False, True, False, False, False]
    out = sparse_collisions(plan, _straight(-20.0), boxes, valid)
    assert out["unmasked"]["per_step"]["col_2s"] == 0.0
    assert out["unmasked"]["running_mean"]["col_2s"] == pytest.approx(0.25)  # 1 of waypoints 0..3


def test_sparse_small_displacement_keeps_previous_heading():
    plan = np.array([[[0.2, 0.3], [0.2, 1.3], [0.5, 1.3], [0.5, 2.3], [0.5, 3.3], [0.5, 4.3]]])
    # step 0: 0.36 m from the origin -> initial heading 0; step 1: +1 m in y -> pi/2;
    # step 2: 0.3 m in x -> keeps pi/2 (its own direction would be 0).
    headings = plan_headings(plan)
    assert headings[0] == pytest.approx([0.0, np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2])
    # At step 2, (0.5, 1.3): with heading pi/2 x in [-0.425, 1.425]; with heading 0 x up to 2.542.
    agent = [2.2, 1.3, 0.0, 0.4, 0.4]  # x in [2.0, 2.4]
    boxes, valid = _agents_at({2: agent})
    assert boxes_overlap(np.array([0.5, 1.3, 0.0, EGO_LENGTH_M, EGO_WIDTH_M]), np.array(agent))
    assert not sparse_collision_flags(plan, boxes, valid).any()


def test_sparse_gt_mask_excludes_steps_where_ground_truth_collides():
    plan = _straight()  # step 2 at (6, 0)
    gt = _straight()
    gt[0, 3:] += [0.0, 20.0]  # gt equals plan up to step 2, then goes elsewhere
    boxes, valid = _agents_at({2: [6.0, 0.0, 0.0, 1.0, 1.0], 3: [8.0, 0.0, 0.0, 1.0, 1.0]})
    out = sparse_collisions(plan, gt, boxes, valid)
    assert out["unmasked"]["running_mean"]["col_2s"] == pytest.approx(0.5)  # steps 2 and 3 of 0..3
    assert out["gt"]["running_mean"]["col_2s"] == pytest.approx(0.25)  # gt hits at step 2 only
    # Step 2 excluded: step 3 collides, steps 0, 1 do not -> per-step means (0, 0, NaN, 1) -> 1/3.
    assert out["gt_masked"]["running_mean"]["col_2s"] == pytest.approx(1.0 / 3)
    assert out["gt_masked"]["per_step"]["col_2s"] == 1.0


def test_sparse_ego_size_parameter():
    plan = _straight()
    boxes, valid = _agents_at({0: [2.0, 1.5, 0.0, 1.0, 1.0]})  # y in [1.0, 2.0]
    assert not sparse_collision_flags(plan, boxes, valid).any()  # default half width 0.925
    assert sparse_collision_flags(plan, boxes, valid, ego_width_m=2.2)[0, 0]


def test_empty_scene_has_no_collisions():
    plan = _straight()
    gt = _straight()
    empty = np.zeros((1, 6, 0, 5))
    empty_valid = np.zeros((1, 6, 0), dtype=bool)
    occ = occupancy_collisions(plan, gt, empty, empty_valid)
    sparse = sparse_collisions(plan, gt, empty, empty_valid)
    for result in (occ["obj_col"], occ["obj_box_col"], sparse["unmasked"], sparse["gt_masked"]):
        for conv in ("per_step", "running_mean"):
            assert all(v == 0.0 for v in result[conv].values())
    # Agents present but all invalid are ignored too.
    boxes, valid = _agents_at({})
    boxes[0, :, 0] = [2.0, 0.0, 0.0, 4.0, 2.0]
    assert not occupancy_collision_flags(plan, boxes, valid)[1].any()
    assert not sparse_collision_flags(plan, boxes, valid).any()
    assert occupancy_collision_flags(plan, boxes, np.ones_like(valid))[1][0, 0]  # sanity: would hit if valid


# ---- command ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "final_y_m, expected",
    [(1.99, Command.STRAIGHT), (2.0, Command.LEFT), (-2.0, Command.RIGHT), (-1.99, Command.STRAIGHT), (0.0, Command.STRAIGHT)],
)
def test_command_thresholds(final_y_m, expected):
    future = np.array([[2.0, 0.0], [4.0, 5.0], [6.0, final_y_m]])  # only the final offset counts
    assert command_from_future(future) == int(expected)


def test_command_batched():
    futures = np.zeros((3, 6, 2))
    futures[:, -1, 1] = [2.0, -2.0, 1.99]
    assert command_from_future(futures).tolist() == [Command.LEFT, Command.RIGHT, Command.STRAIGHT]


# ---- input checks and the raster shortcut --------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_waypoints_are_refused_naming_the_argument(bad):
    # Before the check, a NaN plan passed every separating-axis test: a "collision" with a box 50 m away.
    plan = _straight()
    plan[0, 2, 1] = bad
    gt = _straight()
    boxes, valid = _agents_at({2: [50.0, 50.0, 0.0, 1.0, 1.0]})
    for fn in (lambda p, g: l2_errors(p, g), lambda p, g: occupancy_collisions(p, g, boxes, valid),
               lambda p, g: sparse_collisions(p, g, boxes, valid)):
        with pytest.raises(ValueError, match=r"^plans has 1 non-finite .* sample 0, waypoint 2"):
            fn(plan, gt)
        with pytest.raises(ValueError, match=r"^gt_plans has 1 non-finite"):
            fn(gt, plan)
    with pytest.raises(ValueError, match="plans"):
        sparse_collision_flags(plan, boxes, valid)
    boxes[0, 2, 0, 0] = np.nan  # a valid agent box with NaN is refused too; an invalid one is ignored
    with pytest.raises(ValueError, match="agent_boxes"):
        sparse_collision_flags(gt, boxes, valid)
    assert not sparse_collision_flags(gt, boxes, np.zeros_like(valid)).any()


@pytest.mark.parametrize("raster", ["cell_centre_in_box", "polygon_fill"])
def test_collision_flags_equal_a_lookup_in_the_full_raster(raster):
    """The vectorised test evaluates only the cells the ego can touch; a full 200 x 200 raster gives the same."""
    from eval.metrics.open_loop import BevGrid, OccupancyEgo

    rng = np.random.default_rng(7)
    b, n = 4, 6
    plans = np.stack([rng.uniform(0, 12, (b, 6)), rng.uniform(-4, 4, (b, 6))], -1)
    boxes = np.stack([rng.uniform(-2, 16, (b, 6, n)), rng.uniform(-5, 5, (b, 6, n)), rng.uniform(-3, 3, (b, 6, n)),
                      rng.uniform(0.2, 5.0, (b, 6, n)), rng.uniform(0.2, 2.5, (b, 6, n))], -1)
    valid = rng.random((b, 6, n)) < 0.8
    grid, ego = BevGrid(), OccupancyEgo()
    obj_col, obj_box_col = occupancy_collision_flags(plans, boxes, valid, raster=raster)
    centres = grid.cell_centre(np.arange(grid.num_cells))
    cx, cy = np.meshgrid(centres, centres, indexing="ij")
    for i in range(b):
        for t in range(6):
            occ = rasterise_boxes(boxes[i, t], valid[i, t], raster=raster)
            x, y = plans[i, t]
            assert obj_col[i, t] == occ[grid.cell_index(x), grid.cell_index(y)]
            under = (np.abs(cx - x - ego.centre_ahead_m) <= ego.length_m / 2 + 1e-9) & (
                np.abs(cy - y) <= ego.width_m / 2 + 1e-9)
            assert obj_box_col[i, t] == (occ & under).any()
    assert obj_box_col.any() and not obj_box_col.all()  # the case exercises both outcomes
