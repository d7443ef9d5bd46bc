"""Imitation training on real collected episodes: streams, anchors, determinism, outputs, loading."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from eval.collect import CollectTask, collect_episode
from eval.policies import make_policy
from sparsead.checkpoint import read_metadata
from sparsead.dataset import load_episodes, write_manifest
from sparsead.training.anchors_fit import agent_frame_futures, fit_anchors
from sparsead.training.data import EpisodeStreams, FrameTable
from sparsead.training.train import TrainConfig, cosine_lr, save_training_outputs, train


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("train-data")
    for seed, split in ((11, "train"), (12, "train"), (13, "val")):
        assert collect_episode(CollectTask("merge", seed, split, "expert", str(root)))["status"] == "ok"
    write_manifest(root)
    return root


def tiny_config(root, seed: int = 0) -> TrainConfig:
    return TrainConfig(model="tiny", data_root=str(root), sources=("expert",), seed=seed, streams=2, steps=6,
                       warmup_steps=2, val_every_steps=3, log_every_steps=1, threads=1)


def test_streams_walk_each_episode_in_order_and_flag_its_first_frame(data_root):
    table = FrameTable.from_episodes(load_episodes(data_root, ["train"]))
    streams = EpisodeStreams(table, 2, seed=0)
    first_rows, fresh = streams.next_rows()
    assert fresh.all() and set(first_rows) <= set(table.starts)
    second, fresh = streams.next_rows()
    np.testing.assert_array_equal(second, first_rows + 1)
    assert not fresh.any()
    seen = [first_rows, second] + [streams.next_rows()[0] for _ in range(int(table.lengths.max()))]
    assert np.isin(table.starts, np.concatenate(seen)).all()  # every episode starts within an epoch


def test_anchors_are_fitted_in_the_agent_frame_and_per_command(data_root):
    table = FrameTable.from_episodes(load_episodes(data_root, ["train"]))
    local, classes = agent_frame_futures(table)
    # highway traffic drives forward along its own heading: x grows, y stays small
    assert np.median(local[:, -1, 0]) > 20.0 and np.median(np.abs(local[:, -1, 1])) < 3.0
    anchors = fit_anchors(table, 6, 6, seed=0)
    assert anchors["agent_anchors"].shape == (6, 12, 2)
    assert anchors["plan_anchors"].shape == (3, 6, 6, 2)
    assert sum(anchors["classes_seen"].values()) == len(classes)


def test_cosine_schedule_warms_up_then_decays():
    cfg = TrainConfig(steps=100, warmup_steps=10, lr=1e-3, min_lr_ratio=0.1)
    assert cosine_lr(0, cfg) == pytest.approx(1e-4)
    assert cosine_lr(9, cfg) == pytest.approx(1e-3)
    assert cosine_lr(10, cfg) == pytest.approx(1e-3)
    assert cosine_lr(99, cfg) == pytest.approx(1e-4, rel=1e-2)


def test_training_is_deterministic_and_writes_a_loadable_checkpoint(data_root, tmp_path):
    a = train(tiny_config(data_root))
    b = train(tiny_config(data_root))
    assert a.validation == b.validation
    for (ka, va), (kb, vb) in zip(a.model.state_dict().items(), b.model.state_dict().items()):
        assert ka == kb and torch.equal(va, vb), ka
    c = train(tiny_config(data_root, seed=1))
    assert c.validation != a.validation
    terms = {k for row in a.history for k in row}
    assert {"plan_reg", "det_cls", "map_pts", "motion_reg", "ear", "kinematic", "total"} <= terms
    assert [v["step"] for v in a.validation] == [3, 6]
    assert all(np.isfinite(v["l2_avg__running_mean"]) and v["frames"] == 30 for v in a.validation)
    # the fitted anchors are what the model holds
    torch.testing.assert_close(a.model.motion_planner.plan_anchors, a.anchors["plan_anchors"])

    ckpt = tmp_path / "tiny.safetensors"
    record = save_training_outputs(a, tiny_config(data_root), tmp_path / "out", ckpt)
    assert (tmp_path / "out" / "training_curve.png").stat().st_size > 10_000
    assert record["data"]["episodes_by_split"] == {"train": 2, "val": 1, "test": 0}
    assert "training" in read_metadata(ckpt)
    policy = make_policy("sparsead", checkpoint=str(ckpt))
    torch.testing.assert_close(policy.model.motion_planner.plan_anchors, a.anchors["plan_anchors"])


def test_planner_stage_freezes_perception(data_root):
    cfg = TrainConfig(**{**tiny_config(data_root).__dict__, "steps": 4, "planner_fraction": 0.5, "val_every_steps": 100})
    before = train(TrainConfig(**{**cfg.__dict__, "steps": 2, "planner_fraction": 0.0}))
    after = train(cfg)
    # same seed and data: the first 2 steps are identical, the last 2 only move the planner
    for name, value in after.model.obstacles.state_dict().items():
        if value.dtype.is_floating_point:
            torch.testing.assert_close(value, before.model.obstacles.state_dict()[name], msg=name)
    moved = [n for n, v in after.model.motion_planner.state_dict().items()
             if v.dtype.is_floating_point and not torch.equal(v, before.model.motion_planner.state_dict()[n])]
    assert moved


def test_a_partial_rebuild_reproduces_the_full_runs_first_validation(data_root):
    full = train(tiny_config(data_root))
    partial = train(TrainConfig(**{**tiny_config(data_root).__dict__, "stop_after_steps": 3}))
    assert partial.validation == full.validation[:1]
    assert [h["step"] for h in partial.history] == [0, 1, 2]
