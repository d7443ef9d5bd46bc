"""Each loss is zero (or minimal) where prediction == target, and positive where it should be."""

import numpy as np
import torch

from sparsead.batch import stack_observations
from sparsead.config import get_config
from sparsead.losses import (
    IGNORE,
    SparseADLoss,
    collision_loss,
    detection_loss,
    ear_loss,
    kinematic_loss,
    map_boundary_loss,
    map_direction_loss,
    map_loss,
    match_detections,
    match_map,
    motion_loss,
    multimodal_regression_loss,
    planning_loss,
    sigmoid_focal_loss,
)
from sparsead.targets import box_regression_targets
from tests.sparsead.conftest import build_model
from tests.sparsead.synth import road_scene, sample_targets

CFG = get_config("tiny")
BIG = 30.0


def test_focal_is_minimal_for_confident_correct_logits():
    t = torch.tensor([1.0, 0.0, 1.0])
    good = sigmoid_focal_loss(torch.tensor([BIG, -BIG, BIG]), t, 0.25, 2.0).sum()
    bad = sigmoid_focal_loss(torch.tensor([-BIG, BIG, 0.0]), t, 0.25, 2.0).sum()
    assert good < 1e-8 and bad > 1.0


def test_detection_loss_zero_for_perfect_predictions():
    g, q = 3, 7
    gt_boxes = torch.tensor([[[10.0, 2.0, 0.3, 4.5, 1.9, 3.0, 0.0], [-5.0, 8.0, -1.0, 0.8, 0.6, 0.0, 1.0], [30.0, -4.0, 3.0, 4.0, 1.8, -2.0, 0.5]]])
    gt_reg = box_regression_targets(gt_boxes)
    gt_cls = torch.tensor([[0, 1, 0]])
    reg = torch.randn(1, q, 8) * 20
    logits = torch.full((1, q, 4), -BIG)
    where = [5, 1, 3]
    for j, qi in enumerate(where):
        reg[0, qi] = gt_reg[0, j]
        logits[0, qi, gt_cls[0, j]] = BIG
    pad = torch.zeros(1, q, dtype=torch.bool)
    matches = match_detections(logits, reg, pad, gt_cls, gt_reg, torch.ones(1, g, dtype=torch.bool), CFG)
    assert sorted(zip(matches[0][1].tolist(), matches[0][0].tolist())) == [(0, 5), (1, 1), (2, 3)]
    cls, box = detection_loss(logits, reg, pad, gt_cls, gt_reg, matches, CFG)
    assert cls < 1e-6 and box == 0.0


def test_map_loss_zero_for_perfect_points_either_direction_for_dividers():
    s = CFG.map_sample_points
    line = torch.stack([torch.linspace(0, 20, s), torch.linspace(0, 5, s)], -1)
    gt_pts = torch.stack([line, line + 3.0])[None]  # (1, 2, S, 2)
    gt_types = torch.tensor([[0, 1]])  # centerline (directed), divider (undirected)
    pred = torch.randn(1, 4, s, 2) * 10
    pred[0, 2] = gt_pts[0, 0]
    pred[0, 0] = gt_pts[0, 1].flip(0)  # divider predicted in the other direction: still perfect
    logits = torch.full((1, 4, 4), -BIG)
    logits[0, 2, 0] = BIG
    logits[0, 0, 1] = BIG
    pad = torch.zeros(1, 4, dtype=torch.bool)
    matches = match_map(logits, pred, pad, gt_types, gt_pts, torch.ones(1, 2, dtype=torch.bool), CFG)
    cls, pts = map_loss(logits, pred, pad, gt_types, gt_pts, matches, CFG)
    assert cls < 1e-6 and pts < 1e-6
    # a reversed centerline is wrong
    pred[0, 2] = gt_pts[0, 0].flip(0)
    matches = match_map(logits, pred, pad, gt_types, gt_pts, torch.ones(1, 2, dtype=torch.bool), CFG)
    assert map_loss(logits, pred, pad, gt_types, gt_pts, matches, CFG)[1] > 1.0


def test_motion_and_planning_losses_zero_when_a_mode_matches():
    k, t = 6, 12
    gt = torch.cumsum(torch.rand(1, 2, t, 2), 2)
    trajs = torch.randn(1, 3, k, t, 2) * 5
    trajs[0, 1, 4] = gt[0, 0]
    trajs[0, 2, 0] = gt[0, 1]
    logits = torch.full((1, 3, k), -BIG)
    logits[0, 1, 4] = BIG
    logits[0, 2, 0] = BIG
    pairs = [(np.array([1, 2]), np.array([0, 1]))]
    reg, cls = motion_loss(trajs, logits, gt, torch.ones(1, 2, t, dtype=torch.bool), pairs)
    assert reg == 0.0 and cls < 1e-6

    p = 6
    plans = torch.randn(2, 3, k, p, 2)
    plan_logits = torch.full((2, 3, k), -BIG)
    gt_plan = torch.cumsum(torch.rand(2, p, 2), 1)
    command = torch.tensor([0, 2])
    plans[0, 0, 3] = gt_plan[0]
    plans[1, 2, 5] = gt_plan[1]
    plan_logits[0, 0, 3] = BIG
    plan_logits[1, 2, 5] = BIG
    reg, cls = planning_loss(plans, plan_logits, command, gt_plan, torch.ones(2, p, dtype=torch.bool))
    assert reg == 0.0 and cls < 1e-6
    # the other commands' modes are not supervised
    plans[:, 1] = 1e3
    assert planning_loss(plans, plan_logits, command, gt_plan, torch.ones(2, p, dtype=torch.bool))[0] == 0.0


def test_the_lateral_weight_scales_only_the_lateral_l1():
    # one mode, 2 steps: errors (1, 0) and (0, 2) m -> L1 (1 + 0 + 0 + 2) / 4 = 0.75; lateral x3 -> (1 + 6) / 4
    pred = torch.tensor([[[[1.0, 0.0], [2.0, 2.0]]]])
    gt = torch.tensor([[[0.0, 0.0], [2.0, 0.0]]])
    valid = torch.ones(1, 2, dtype=torch.bool)
    logits = torch.zeros(1, 1)
    assert torch.isclose(multimodal_regression_loss(pred, logits, gt, valid)[0], torch.tensor(0.75))
    assert torch.isclose(multimodal_regression_loss(pred, logits, gt, valid, lateral_weight=3.0)[0], torch.tensor(1.75))


def test_ear_and_kinematic_losses():
    labels = torch.tensor([[0, 2], [1, 0], [IGNORE, IGNORE]])
    logits = torch.full((3, 2, 3), -BIG)
    for i in range(2):
        for d in range(2):
            logits[i, d, labels[i, d]] = BIG
    assert ear_loss(logits, labels, 0.25, 2.0) < 1e-8
    assert ear_loss(-logits, labels, 0.25, 2.0) > 1.0
    x = torch.tensor([[5.0, 0.2, 0.01]])
    assert kinematic_loss(x, x) == 0.0
    assert kinematic_loss(x, x + 1.0) == 1.0


def test_constraint_losses():
    p = 6
    t = torch.arange(1, p + 1) * 0.5
    plan = torch.stack([8.0 * t, torch.zeros(p)], -1)[None, None]  # (1, 1, P, 2) straight at 8 m/s
    far = torch.stack([8.0 * t, torch.full((p,), 10.0)], -1)[None, None]  # agent in a lane 10 m away
    valid = torch.ones(1, 1, p, dtype=torch.bool)
    assert collision_loss(plan, far, valid, 1.5, 3.0) == 0.0
    on_top = plan[:, :, :, :] + torch.tensor([1.0, 0.5])
    assert collision_loss(plan, on_top, valid, 1.5, 3.0) > 0.5
    assert collision_loss(plan, on_top, torch.zeros_like(valid), 1.5, 3.0) == 0.0

    x = torch.linspace(-10, 60, 20)
    boundary = torch.stack([x, torch.full_like(x, 5.0)], -1)[None, None]
    one = torch.ones(1, 1, dtype=torch.bool)
    assert map_boundary_loss(plan, boundary, one, 1.0) == 0.0
    on_boundary = plan + torch.tensor([0.0, 4.8])
    assert map_boundary_loss(on_boundary, boundary, one, 1.0) > 0.5

    centre = torch.stack([x, torch.zeros_like(x)], -1)[None, None]
    assert map_direction_loss(plan, centre, one, 2.0) < 1e-6
    assert abs(float(map_direction_loss(plan, centre.flip(2), one, 2.0)) - 2.0) < 1e-5  # wrong way


def test_sparsead_loss_end_to_end_and_gradients(rng):
    model = build_model("tiny").train()
    samples = [road_scene(rng) for _ in range(2)]
    batch = stack_observations([s.obs for s in samples])
    tgt = sample_targets(samples, batch, model.config)
    out = model(batch, update_memory=False)
    terms = SparseADLoss(model.config)(out, tgt)
    expected = {"det_cls", "det_box", "map_cls", "map_pts", "motion_reg", "motion_cls", "ego_motion_reg",
                "ego_motion_cls", "plan_reg", "plan_cls", "ear", "kinematic", "collision", "map_boundary",
                "map_direction", "total"}
    assert expected <= set(terms)
    for k, v in terms.items():
        assert torch.isfinite(v), k
    total = sum(v for k, v in terms.items() if k != "total")
    torch.testing.assert_close(terms["total"], total)
    terms["total"].backward()
    for part in (model.token_source, model.obstacles, model.map_perception, model.motion_planner):
        grads = [p.grad for p in part.parameters() if p.grad is not None]
        assert grads and any(g.abs().sum() > 0 for g in grads), type(part).__name__
