"""The planning queries' geometric ego-map cue (`plan_map_geometry`): where each plan anchor's waypoints lie
from SparseAD's own decoded centerlines and road boundaries, hand-computed; zero-initialised, so
switching it on leaves the plans as they were until it is trained; loading a checkpoint without it."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from envs.scene import MapElementType
from sparsead.checkpoint import CheckpointMismatchError, load_into, save_checkpoint
from sparsead.config import get_config
from sparsead.model import SparseAD
from sparsead.motion_planner import MAP_GEOMETRY_FEATURES, anchor_map_geometry
from sparsead.policy import SparseADPolicy
from tests.sparsead.conftest import build_model
from tests.sparsead.synth import random_observation

CENTERLINE, BOUNDARY = int(MapElementType.CENTERLINE), int(MapElementType.BOUNDARY)
REACH_M = 10.0


def line(start, direction_rad: float, n: int = 6, spacing_m: float = 2.0) -> torch.Tensor:
    """(n, 2) points from `start` along `direction_rad`."""
    s = spacing_m * torch.arange(n, dtype=torch.float32)
    return torch.tensor(start, dtype=torch.float32) + s[:, None] * torch.tensor(
        [math.cos(direction_rad), math.sin(direction_rad)], dtype=torch.float32)


def geometry(waypoints, curves, labels, usable=None):
    pts = torch.stack(curves)[None]  # (1, No, S, 2)
    lab = torch.tensor([labels])
    ok = torch.ones_like(lab, dtype=torch.bool) if usable is None else torch.tensor([usable])
    return anchor_map_geometry(torch.tensor(waypoints, dtype=torch.float32)[None], pts, lab, ok, REACH_M)[0, 0]


def test_a_waypoint_right_of_a_straight_centerline_and_left_of_a_boundary():
    # centerline along x at y = +1, boundary at y = -3; the waypoint (4, 0) is on the centerline's
    # sample point (4, 1)'s normal: 1 m right of it (across -1 m), 3 m left of the boundary (+3 m); in 2 m units
    f = geometry([[4.0, 0.0]], [line((0.0, 1.0), 0.0), line((0.0, -3.0), 0.0)], [CENTERLINE, BOUNDARY])
    centerline, boundary = f[0, :MAP_GEOMETRY_FEATURES], f[0, MAP_GEOMETRY_FEATURES:]
    torch.testing.assert_close(centerline, torch.tensor([-0.5, 0.0, 1.0, 0.0, 1.0]))
    torch.testing.assert_close(boundary, torch.tensor([1.5, 0.0, 1.0, 0.0, 1.0]))


def test_a_rotated_centerline_gives_the_offset_across_and_along_it():
    # centerline through the origin at 45 degrees, sampled every 2 m; the waypoint (3, 1):
    # nearest sample (2 cos45, 2 sin45) = (1.414, 1.414); relative (1.586, -0.414):
    # across = cos45 * (-0.414) - sin45 * 1.586 = -1.414, along = cos45 * (1.586 - 0.414) = 0.828
    f = geometry([[3.0, 1.0]], [line((0.0, 0.0), math.pi / 4)], [CENTERLINE])
    c = math.sqrt(0.5)
    torch.testing.assert_close(f[0, :MAP_GEOMETRY_FEATURES], torch.tensor([-0.70711, 0.41421, c, c, 1.0]), atol=1e-4,
                               rtol=0)
    assert torch.all(f[0, MAP_GEOMETRY_FEATURES:] == 0)  # no boundary in the scene


def test_nothing_is_read_beyond_the_reach_or_from_unusable_curves_or_an_empty_map():
    far = geometry([[40.0, 0.0]], [line((0.0, 1.0), 0.0)], [CENTERLINE])
    assert torch.all(far == 0)  # the nearest point (10, 1) is 30 m away
    just = geometry([[0.0, 1.0 + REACH_M + 0.01]], [line((0.0, 1.0), 0.0)], [CENTERLINE])
    assert torch.all(just == 0)  # 1 cm beyond the reach
    unusable = geometry([[4.0, 0.0]], [line((0.0, 1.0), 0.0)], [CENTERLINE], usable=[False])
    assert torch.all(unusable == 0)
    divider = geometry([[4.0, 0.0]], [line((0.0, 1.0), 0.0)], [int(MapElementType.DIVIDER)])
    assert torch.all(divider == 0)  # dividers are not read
    empty = anchor_map_geometry(torch.zeros(3, 6, 2), torch.zeros(2, 0, 5, 2), torch.zeros(2, 0, dtype=torch.long),
                                torch.zeros(2, 0, dtype=torch.bool), REACH_M)
    assert empty.shape == (2, 3, 6, 2 * MAP_GEOMETRY_FEATURES) and torch.all(empty == 0)


def test_switching_it_on_for_a_fine_tune_starts_from_the_checkpoints_plans(tmp_path, rng):
    path = tmp_path / "base.safetensors"
    base = build_model("tiny")
    save_checkpoint(base, path)
    with_cue = SparseAD(dataclasses.replace(get_config("tiny"), plan_map_geometry=True))
    with pytest.raises(CheckpointMismatchError, match="plan_map_geometry"):
        load_into(with_cue, path)  # only as a named addition
    load_into(with_cue, path, frozenset({"plan_map_geometry"}))
    obs = random_observation(rng)
    a, b = SparseADPolicy(base), SparseADPolicy(with_cue.eval())
    a.reset(0)
    b.reset(0)
    for _ in range(2):
        assert (a.act(obs).waypoints_xy_m == b.act(obs).waypoints_xy_m).all()
    # a checkpoint trained with it loads as the config it names, and its encoder is trained by the plan loss
    tuned = tmp_path / "tuned.safetensors"
    save_checkpoint(with_cue, tuned)
    loaded = SparseADPolicy.from_checkpoint(tuned, expected_config="tiny")
    assert loaded.config.plan_map_geometry is True
    assert hasattr(loaded.model.motion_planner, "plan_map_encoder")
