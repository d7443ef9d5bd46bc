"""Imitation training on real collected episodes: clips, anchors, identities, determinism, outputs, loading."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from eval.collect import CollectTask, collect_episode
from eval.policies import make_policy
from sparsead.checkpoint import read_metadata
from envs.shards import load_episodes, write_manifest
from sparsead.training.anchors_fit import agent_frame_futures, fit_anchors
from sparsead.training.data import ClipSampler, FrameTable, add_ear_labels, drive_off_frames
from sparsead.training.track_identity import next_identities, track_gt_index
from eval.metrics.open_loop import l2_errors
from sparsead.config import get_config
from sparsead.model import SparseAD
from sparsead.training.train import TrainConfig, _param_groups, cosine_lr, save_training_outputs, train


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("train-data")
    for seed, split in ((11, "train"), (12, "train"), (13, "val")):
        assert collect_episode(CollectTask("merge", seed, split, "expert", str(root)))["status"] == "ok"
    write_manifest(root)
    return root


def tiny_config(root, seed: int = 0) -> TrainConfig:
    return TrainConfig(model="tiny", data_root=str(root), sources=("expert",), seed=seed, clips=2, steps=6,
                       warmup_steps=2, val_every_steps=3, log_every_steps=1, threads=1)


def test_clips_are_consecutive_frames_of_one_episode_with_the_burn_in_clipped_at_its_start(data_root):
    table = FrameTable.from_episodes(load_episodes(data_root, ["train"]))
    episode = table.episode_of_row
    sampler = ClipSampler(table, batch=64, burn_in=3, train_frames=2, seed=0)
    clips = sampler.sample()
    assert clips.rows.shape == (64, 5)
    for rows, fresh, active in zip(clips.rows, clips.fresh, clips.active):
        assert len(set(episode[rows])) == 1  # never across episodes
        real = rows[active]
        np.testing.assert_array_equal(np.diff(real), 1)  # consecutive
        assert active[3:].all()  # the trained frames always belong to the clip
        # the memory is cleared exactly where the clip begins, and only there if that is the episode start
        assert fresh.sum() == (real[0] in set(table.starts)) and (not fresh.any() or fresh[np.argmax(active)])
    starts = np.flatnonzero(np.isin(clips.rows[:, 3], table.starts))
    assert len(starts) == 0 or not clips.active[starts, :3].any()  # nothing before an episode's first frame
    again = ClipSampler(table, batch=64, burn_in=3, train_frames=2, seed=0).sample()
    np.testing.assert_array_equal(again.rows, clips.rows)  # seeded


def test_memoryless_clips_start_their_memory_at_the_first_trained_frame(data_root):
    table = FrameTable.from_episodes(load_episodes(data_root, ["train"]))
    plain = ClipSampler(table, batch=64, burn_in=3, train_frames=2, seed=0).sample()
    every = ClipSampler(table, batch=64, burn_in=3, train_frames=2, seed=0, memoryless_fraction=1.0).sample()
    np.testing.assert_array_equal(every.rows[:, 3:], plain.rows[:, 3:])  # the same trained frames
    assert not every.active[:, :3].any() and every.active[:, 3:].all()  # no burn-in at all
    assert every.fresh[:, 3].all() and every.fresh.sum() == 64  # cleared once, at the first trained frame
    half = ClipSampler(table, batch=400, burn_in=3, train_frames=2, seed=1, memoryless_fraction=0.5).sample()
    memoryless = ~half.active[:, 0] & ~np.isin(half.rows[:, 3], table.starts)  # not explained by a start
    assert 0.35 < memoryless.mean() < 0.65
    # none of it drawn at 0: the random stream, so a rebuild, stays as it was
    zero = ClipSampler(table, batch=64, burn_in=3, train_frames=2, seed=0, memoryless_fraction=0.0)
    np.testing.assert_array_equal(zero.sample().rows, plain.rows)
    with pytest.raises(ValueError, match="memoryless_fraction"):
        ClipSampler(table, batch=4, burn_in=3, train_frames=2, seed=0, memoryless_fraction=1.5)


def _standing_table(speeds_mps, label_end_x_m, label_valid=None, history_valid=None) -> FrameTable:
    """One episode, a frame per entry: the latest past speed and the label's 3 s waypoint (x, 0)."""
    n = len(speeds_mps)
    history = np.zeros((n, 5, 4), np.float32)
    history[:, -1, 3] = speeds_mps
    mask = np.ones((n, 5), np.float32)
    if history_valid is not None:
        mask[:, -1] = history_valid
    target = np.zeros((n, 6, 2), np.float32)
    target[:, -1, 0] = label_end_x_m
    valid = np.ones((n, 6), bool)
    if label_valid is not None:
        valid[:, -1] = label_valid
    return FrameTable({"ego_history": history, "ego_history_mask": mask},
                      {"plan_target_xy_m": target, "plan_target_valid": valid},
                      np.array([0]), np.array([n]), ("hand",))


def test_drive_off_frames_stand_below_0_3_mps_and_end_more_than_2_m_away():
    table = _standing_table(
        speeds_mps=[0.0, 0.29, 0.31, 0.0, 0.0, -0.1, 0.0, 0.0],
        label_end_x_m=[2.01, 5.0, 5.0, 1.99, -2.5, 3.0, 3.0, 3.0],
        label_valid=[1, 1, 1, 1, 1, 1, 0, 1], history_valid=[1, 1, 1, 1, 1, 1, 1, 0])
    # just over 2 m; standing at 0.29; 0.31 moves; 1.99 m stays; backwards 2.5 m drives off too; reversing
    # slowly stands; an invalid label or a padded past frame says nothing
    np.testing.assert_array_equal(drive_off_frames(table), [1, 1, 0, 0, 1, 1, 0, 0])


def test_drive_off_clips_are_drawn_by_their_weight():
    off = np.zeros(100, bool)
    off[[10, 50]] = True  # with 2 trained frames, clips starting at 9, 10, 49, 50 hold one: 4 of 99
    table = _standing_table(np.zeros(100), np.where(off, 5.0, 0.0))
    plain = ClipSampler(table, batch=64, burn_in=1, train_frames=2, seed=0)
    unit = ClipSampler(table, batch=64, burn_in=1, train_frames=2, seed=0, drive_off_weight=1.0)
    np.testing.assert_array_equal(unit.sample().rows, plain.sample().rows)  # weight 1: the stream as before
    assert plain.drive_off_clip_share == 0.0
    weighted = ClipSampler(table, batch=4000, burn_in=1, train_frames=2, seed=0, drive_off_weight=9.0)
    assert weighted.drive_off_clip_share == pytest.approx(4 * 9 / (4 * 9 + 95))  # 0.275
    drawn = np.isin(weighted.sample().rows[:, 1], [9, 10, 49, 50]).mean()
    assert abs(drawn - 0.275) < 0.03  # 4000 draws: the binomial sd is 0.007
    with pytest.raises(ValueError, match="drive_off_weight"):
        ClipSampler(table, batch=4, burn_in=1, train_frames=2, seed=0, drive_off_weight=0.0)


def test_ego_past_dropout_drops_trained_frames_at_its_rate_without_changing_the_clips(data_root):
    table = FrameTable.from_episodes(load_episodes(data_root, ["train"]))
    plain = ClipSampler(table, batch=500, burn_in=2, train_frames=3, seed=0).sample()
    assert not plain.drop_ego_past.any()  # off by default
    half = ClipSampler(table, batch=500, burn_in=2, train_frames=3, seed=0, ego_past_dropout=0.5).sample()
    np.testing.assert_array_equal(half.rows, plain.rows)  # a stream of its own: the same clips as without it
    assert not half.drop_ego_past[:, :2].any()  # burn-in frames keep their past
    assert abs(half.drop_ego_past[:, 2:].mean() - 0.5) < 0.05  # 1500 draws: the binomial sd is 0.013
    every = ClipSampler(table, batch=8, burn_in=2, train_frames=3, seed=0, ego_past_dropout=1.0).sample()
    assert every.drop_ego_past[:, 2:].all()
    with pytest.raises(ValueError, match="ego_past_dropout"):
        ClipSampler(table, batch=4, burn_in=2, train_frames=3, seed=0, ego_past_dropout=-0.1)


def test_training_with_ego_past_dropout_changes_the_model_and_stays_finite(data_root):
    base = tiny_config(data_root)
    cfg = dataclasses.replace(base, steps=3, val_every_steps=100)
    plain = train(cfg, plan_metric=l2_errors)
    dropped = train(dataclasses.replace(cfg, ego_past_dropout=1.0), plan_metric=l2_errors)
    assert all(np.isfinite(row["total"]) for row in dropped.history)
    assert dropped.history[0]["total"] != plain.history[0]["total"]  # the first step already sees no past
    assert np.isfinite(dropped.validation[-1]["l2_avg__running_mean"])


def test_ear_labels_of_the_table_match_per_frame_labels(data_root):
    from sparsead.config import get_config
    from sparsead.targets import ear_targets

    table = FrameTable.from_episodes(load_episodes(data_root, ["train"]))
    config = get_config("tiny")
    add_ear_labels(table, config)
    rows = np.arange(0, table.num_frames, 7)
    obs, labels = table.batch(rows)
    valid = labels["agent_futures_valid"] & (obs["agents_mask"] > 0.5)[..., None]
    for i in range(len(rows)):  # one frame at a time, the unbatched way
        one = ear_targets(labels["plan_target_xy_m"][i:i + 1], labels["agent_futures_xy_m"][i:i + 1], valid[i:i + 1],
                          labels["plan_target_valid"][i:i + 1], config)
        assert torch.equal(one[0], labels["ear"][i])


def test_track_identities_follow_the_agent_a_track_was_born_on():
    # slot 0 follows agent id 7, slot 1 agent id 9 (gone this frame), slot 2 is free
    identities = torch.tensor([[7, 9, -1]])
    agent_ids = torch.tensor([[3.0, 7.0, 0.0]])
    agents_valid = torch.tensor([[True, True, False]])
    assert track_gt_index(identities, agent_ids, agents_valid).tolist() == [[1, -1, -1]]
    # after the frame: slot 1 died, slot 2 was born from query 4, which was matched to agent slot 0 (id 3)
    alive = torch.tensor([[True, False, True]])
    born_from = torch.tensor([[-1, -1, 4]])
    matches = [(np.array([4, 5]), np.array([0, 1]))]
    after = next_identities(identities, alive, born_from, matches, agent_ids, num_queries=8)
    assert after.tolist() == [[7, -1, 3]]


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
    a = train(tiny_config(data_root), plan_metric=l2_errors)
    b = train(tiny_config(data_root), plan_metric=l2_errors)
    assert a.validation == b.validation
    for (ka, va), (kb, vb) in zip(a.model.state_dict().items(), b.model.state_dict().items()):
        assert ka == kb and torch.equal(va, vb), ka
    c = train(tiny_config(data_root, seed=1), plan_metric=l2_errors)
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
    before = train(TrainConfig(**{**cfg.__dict__, "steps": 2, "planner_fraction": 0.0}), plan_metric=l2_errors)
    after = train(cfg, plan_metric=l2_errors)
    # same seed and data: the first 2 steps are identical, the last 2 only move the planner (the sensor
    # token encoder stays frozen too, as the paper's stage 3 keeps the backbone)
    for module in ("token_source", "obstacles", "map_perception"):
        frozen = getattr(before.model, module).state_dict()
        for name, value in getattr(after.model, module).state_dict().items():
            if value.dtype.is_floating_point:
                torch.testing.assert_close(value, frozen[name], msg=f"{module}.{name}")
    moved = [n for n, v in after.model.motion_planner.state_dict().items()
             if v.dtype.is_floating_point and not torch.equal(v, before.model.motion_planner.state_dict()[n])]
    assert moved


def test_a_partial_rebuild_reproduces_the_full_runs_first_validation(data_root):
    full = train(tiny_config(data_root), plan_metric=l2_errors)
    partial = train(TrainConfig(**{**tiny_config(data_root).__dict__, "stop_after_steps": 3}), plan_metric=l2_errors)
    assert partial.validation == full.validation[:1]
    assert [h["step"] for h in partial.history] == [0, 1, 2]


def test_a_fine_tune_starts_from_the_checkpoint_and_keeps_its_config_and_anchors(data_root, tmp_path):
    base = train(tiny_config(data_root), plan_metric=l2_errors)
    ckpt = tmp_path / "base.safetensors"
    save_training_outputs(base, tiny_config(data_root), tmp_path / "base", ckpt)
    cfg = TrainConfig(**{**tiny_config(data_root).__dict__, "steps": 2, "planner_fraction": 1.0, "lr": 1e-4,
                         "val_every_steps": 100, "init_checkpoint": str(ckpt)})
    tuned = train(cfg, plan_metric=l2_errors)
    assert tuned.model.config == base.model.config
    torch.testing.assert_close(tuned.model.motion_planner.plan_anchors, base.model.motion_planner.plan_anchors)
    # planner only: perception keeps the checkpoint's weights exactly, the planner moves a little
    for name, value in tuned.model.map_perception.state_dict().items():
        torch.testing.assert_close(value, base.model.map_perception.state_dict()[name], msg=name)
    planner = [(n, v, base.model.motion_planner.state_dict()[n]) for n, v in tuned.model.motion_planner.state_dict().items()
               if v.dtype.is_floating_point]
    assert any(not torch.equal(v, b) for _, v, b in planner)
    assert max(float((v - b).abs().max()) for _, v, b in planner) < 0.05  # 2 steps at lr 1e-4 from it, not from scratch
    record = save_training_outputs(tuned, cfg, tmp_path / "tuned", tmp_path / "tuned.safetensors")
    assert record["init_checkpoint_sha256"] and record["anchors"]["plan_frames_per_command"] is not None
    with pytest.raises(ValueError, match="keeps the checkpoint's config"):
        train(TrainConfig(**{**cfg.__dict__, "model_overrides": {"ego_history_query": False}}), plan_metric=l2_errors)
    # a loss weight may change: the weights load, and the new checkpoint records the weight it was tuned with
    reweighted = train(TrainConfig(**{**cfg.__dict__, "model_overrides": {"plan_lateral_weight": 4.0}}), plan_metric=l2_errors)
    assert reweighted.model.config == dataclasses.replace(base.model.config, plan_lateral_weight=4.0)
    # an additive field may be switched on: the checkpoint's weights load and its encoder trains from zero
    cued = train(TrainConfig(**{**cfg.__dict__, "model_overrides": {"plan_map_geometry": True}}), plan_metric=l2_errors)
    assert cued.model.config == dataclasses.replace(base.model.config, plan_map_geometry=True)
    assert float(cued.model.motion_planner.plan_map_encoder.net[-1].weight.abs().max()) > 0.0
    # the skip's weights move only where a decoded curve is read (the tiny model decodes none above the
    # score threshold); its bias moves with the plan loss
    assert float(cued.model.motion_planner.plan_map_skip.bias.abs().max()) > 0.0


def test_the_tensors_an_additive_field_adds_train_at_the_scaled_rate():
    model = SparseAD(get_config("tiny", plan_map_geometry=True))
    cfg = TrainConfig(added_lr_scale=10.0)
    base, added = _param_groups(model, cfg, {"plan_map_geometry": True})
    names = {id(p): n for n, p in model.named_parameters()}
    assert {names[id(p)].split(".")[1] for p in added["params"]} == {"plan_map_encoder", "plan_map_skip"}
    assert added["lr_scale"] == 10.0 and base["lr_scale"] == 1.0
    assert len(base["params"]) + len(added["params"]) == len(list(model.parameters()))
    assert len(_param_groups(model, cfg, {})) == 1  # training from scratch: one rate


def test_a_raster_model_trains_on_rasters_drawn_from_its_shards(data_root):
    from sparsead.training.rasters import rasterizer_for

    episodes = load_episodes(data_root, ["train"], ("expert",), with_log=True)
    table = dataclasses.replace(FrameTable.from_episodes(episodes), rasterize=rasterizer_for(episodes))
    obs, _ = table.batch(np.array([0, 5, table.num_frames - 1]))
    assert obs["bev_raster"].shape == (3, 9, 128, 128) and obs["bev_raster"].dtype == torch.uint8
    assert obs["bev_raster"][:, 7].any()  # the drivable area, from the scenario's static map at the ego's pose
    with pytest.raises(ValueError, match="episode log"):
        rasterizer_for(load_episodes(data_root, ["train"], ("expert",)))
    cfg = dataclasses.replace(tiny_config(data_root), steps=2, val_every_steps=2,
                              model_overrides={"token_source": "raster"})
    result = train(cfg, plan_metric=l2_errors)
    assert result.model.config.token_source == "raster" and all(np.isfinite(r["total"]) for r in result.history)
    assert np.isfinite(result.validation[-1]["l2_avg__running_mean"])


def test_a_raster_model_warm_starts_from_a_token_model_with_its_source_fresh(data_root, tmp_path):
    base = train(tiny_config(data_root), plan_metric=l2_errors)
    ckpt = tmp_path / "token.safetensors"
    save_training_outputs(base, tiny_config(data_root), tmp_path / "token", ckpt)
    cfg = dataclasses.replace(tiny_config(data_root), steps=1, lr=0.0, val_every_steps=100, warm_start_checkpoint=str(ckpt),
                              model_overrides={"token_source": "raster"})
    result = train(cfg, plan_metric=l2_errors)
    assert result.model.config == dataclasses.replace(base.model.config, token_source="raster")
    # at lr 0 every shared tensor is the token model's; the CNN and the decoders' sampling start fresh
    shared = base.model.state_dict()
    for name, value in result.model.state_dict().items():
        if name not in result.warm_start_fresh:
            torch.testing.assert_close(value, shared[name], msg=name)
    fresh_modules = {".".join(n.split(".")[:2]) for n in result.warm_start_fresh}
    assert fresh_modules == {"token_source.backbone", "obstacles.decoder", "map_perception.decoder"}
    assert all("sampling" in n for n in result.warm_start_fresh if not n.startswith("token_source"))
    record = save_training_outputs(result, cfg, tmp_path / "raster", tmp_path / "raster.safetensors")
    assert record["warm_start"]["fresh_tensors"] == list(result.warm_start_fresh)
    groups = _param_groups(result.model, cfg, {}, frozenset(n for n, _ in result.model.named_parameters()
                                                             if n not in result.warm_start_fresh))
    assert [g["lr_scale"] for g in groups] == [cfg.warm_lr_scale, 1.0]
    with pytest.raises(ValueError, match="not both"):
        train(dataclasses.replace(cfg, init_checkpoint=str(ckpt)), plan_metric=l2_errors)
