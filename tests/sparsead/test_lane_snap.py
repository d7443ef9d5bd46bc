"""The plan anchors' lane snap (`plan_lane_snap`, `sparsead.lane_snap`): hand-computed moves onto decoded
centerlines (straight, rotated 45 degrees, past a line's end, out of reach by 1 cm, the opposite
direction, a standing anchor, an empty map), and in the model: the plans move by exactly the snap of
their anchors, from a checkpoint without it."""

from __future__ import annotations

import dataclasses
import math

import torch

from envs.scene import MapElementType
from sparsead.checkpoint import load_into, save_checkpoint
from sparsead.config import get_config
from sparsead.lane_snap import LaneSnapConfig, snap_waypoints
from sparsead.model import SparseAD
from sparsead.policy import observation_to_batch
from tests.sparsead.conftest import build_model
from tests.sparsead.synth import random_observation

CENTERLINE = int(MapElementType.CENTERLINE)
CONFIG = LaneSnapConfig(reach_m=2.5, min_cos=0.5, full_snap_m=10.0, beyond_end_m=20.0)


def line(start, direction_rad: float, n: int = 26, spacing_m: float = 2.0) -> torch.Tensor:
    s = spacing_m * torch.arange(n, dtype=torch.float32)
    return torch.tensor(start, dtype=torch.float32) + s[:, None] * torch.tensor(
        [math.cos(direction_rad), math.sin(direction_rad)], dtype=torch.float32)


def snap(waypoints, curves, labels=None, usable=None):
    pts = torch.stack(curves)[None]  # (1, No, S, 2)
    lab = torch.tensor([labels or [CENTERLINE] * len(curves)])
    ok = torch.ones_like(lab, dtype=torch.bool) if usable is None else torch.tensor([usable])
    return snap_waypoints(torch.tensor(waypoints, dtype=torch.float32)[None], pts, lab, ok, CONFIG)[0, 0]


STRAIGHT_4M = [[4.0 * i, 0.0] for i in range(1, 7)]  # 4 m apart along the ego's heading


def test_a_straight_anchor_moves_onto_a_centerline_one_metre_left_rising_with_its_path_length():
    # the line y = 1 from x = -10; weights 4/10, 8/10, then 1: y = 0.4, 0.8, 1, 1, 1, 1
    out = snap(STRAIGHT_4M, [line((-10.0, 1.0), 0.0)])
    torch.testing.assert_close(out, torch.tensor([[4.0, 0.4], [8.0, 0.8], [12.0, 1.0], [16.0, 1.0], [20.0, 1.0],
                                                  [24.0, 1.0]]))


def test_a_rotated_lane_moves_the_waypoints_along_its_normal():
    # anchor along 45 degrees, points at 4, 8, ... m of path; the line through (-sqrt(0.5), sqrt(0.5)) at 45
    # degrees lies 1 m to its left: each waypoint moves by weight * (-sqrt(0.5), sqrt(0.5))
    c = math.sqrt(0.5)
    wp = [[4.0 * i * c, 4.0 * i * c] for i in range(1, 7)]
    out = snap(wp, [line((-c - 10.0 * c, c - 10.0 * c), math.pi / 4)])
    w = torch.tensor([0.4, 0.8, 1.0, 1.0, 1.0, 1.0])
    expected = torch.tensor(wp) + w[:, None] * torch.tensor([-c, c])
    torch.testing.assert_close(out, expected, atol=1e-4, rtol=0)


def test_past_the_lines_end_the_waypoints_follow_its_tangent_up_to_beyond_end():
    # the line y = 1 ends at x = 10 (6 points, 2 m apart); waypoints 14 m and 29 m past the end
    out = snap([[24.0, 0.0], [39.0, 0.0]], [line((0.0, 1.0), 0.0, n=6)])
    torch.testing.assert_close(out, torch.tensor([[24.0, 1.0], [39.0, 0.0]]))  # the second: 29 m > 2.5 + 20


def test_out_of_reach_by_one_centimetre_stays_and_within_it_moves():
    far = snap(STRAIGHT_4M, [line((-10.0, 2.51), 0.0)])
    torch.testing.assert_close(far, torch.tensor(STRAIGHT_4M))
    near = snap(STRAIGHT_4M, [line((-10.0, 2.49), 0.0)])
    torch.testing.assert_close(near[-1], torch.tensor([24.0, 2.49]))


def test_a_nearer_lane_running_the_other_way_and_other_classes_are_not_read():
    own = line((-10.0, 1.0), 0.0)
    oncoming = line((40.0, -0.5), math.pi)  # 0.5 m right, driving towards the ego
    out = snap(STRAIGHT_4M, [own, oncoming])
    torch.testing.assert_close(out[2:, 1], torch.ones(4))  # onto the own lane, not the nearer oncoming one
    boundary = snap(STRAIGHT_4M, [own], labels=[int(MapElementType.BOUNDARY)])
    unusable = snap(STRAIGHT_4M, [own], usable=[False])
    torch.testing.assert_close(boundary, torch.tensor(STRAIGHT_4M))
    torch.testing.assert_close(unusable, torch.tensor(STRAIGHT_4M))


def test_a_standing_anchor_and_an_empty_map_leave_the_waypoints_where_they_are():
    standing = snap([[0.0, 0.0]] * 6, [line((-10.0, 1.0), 0.0)])
    assert torch.all(standing == 0)
    empty = snap_waypoints(torch.ones(3, 6, 2), torch.zeros(2, 0, 5, 2), torch.zeros(2, 0, dtype=torch.long),
                           torch.zeros(2, 0, dtype=torch.bool), CONFIG)
    assert empty.shape == (2, 3, 6, 2) and torch.all(empty == 1)


def test_switched_on_from_a_checkpoint_the_plans_move_by_the_snap_of_their_anchors(tmp_path, rng):
    path = tmp_path / "base.safetensors"
    base = build_model("tiny")
    save_checkpoint(base, path)
    # every decoded element read (an untrained model scores them all low)
    snapped = SparseAD(dataclasses.replace(get_config("tiny"), plan_lane_snap=True, plan_map_min_score=-1.0)).eval()
    load_into(snapped, path, frozenset({"plan_lane_snap", "plan_map_min_score"}))  # no tensor is added
    batch = observation_to_batch(random_observation(rng), torch.device("cpu"))
    with torch.inference_mode():
        a, b = base(batch), snapped(batch)
    mp = a.map
    cfg = snapped.config
    usable = ~mp.padding & (mp.scores > cfg.plan_map_min_score)
    pa = base.motion_planner.plan_anchors  # (3, Kp, P, 2)
    moved = snap_waypoints(pa.reshape(-1, *pa.shape[2:]), mp.points, mp.labels, usable,
                           snapped.motion_planner.lane_snap).view(1, *pa.shape) - pa
    torch.testing.assert_close(b.plans - a.plans, moved, atol=1e-5, rtol=0)
    assert bool(moved.abs().sum() > 1.0)  # the random scene's decoded centerlines do move some anchors


def test_the_policys_snap_reach_replaces_the_checkpoints_and_reaches_further(tmp_path, rng):
    import pytest

    from sparsead.policy import SparseADPolicy

    path = tmp_path / "snapping.safetensors"
    cfg = dataclasses.replace(get_config("tiny"), plan_lane_snap=True, plan_map_min_score=-1.0)
    SparseADPolicy.untrained(cfg, seed=0).save(path)  # every decoded element read, as above
    default = SparseADPolicy.from_checkpoint(path, plan_selection="learned")
    wide = SparseADPolicy.from_checkpoint(path, plan_selection="learned", lane_snap_reach_m=6.0)
    assert default.model.motion_planner.lane_snap.reach_m == cfg.plan_lane_snap_reach_m == 2.5
    assert wide.model.motion_planner.lane_snap.reach_m == wide.config.plan_lane_snap_reach_m == 6.0
    obs = random_observation(rng)
    a, b = default.act(obs).waypoints_xy_m, wide.act(obs).waypoints_xy_m
    plans_a, plans_b = default.last_output.plans, wide.last_output.plans
    assert plans_a.shape == plans_b.shape and not torch.equal(plans_a, plans_b)  # anchors 2.5-6 m off now move
    assert a.shape == b.shape == (6, 2)
    # a planner that does not snap is left as it is; a reach that is not positive is refused
    plain = tmp_path / "plain.safetensors"
    save_checkpoint(SparseAD(get_config("tiny")), plain)
    assert SparseADPolicy.from_checkpoint(plain, lane_snap_reach_m=6.0).config.plan_lane_snap_reach_m == 2.5
    with pytest.raises(ValueError, match="lane_snap_reach_m"):
        SparseADPolicy.from_checkpoint(path, lane_snap_reach_m=0.0)
