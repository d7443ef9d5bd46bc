"""The ego-status-only MLP baseline: feature layout, overfitting, checkpoints, determinism, policy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from envs.policy import Policy
from envs.scene import HISTORY_FRAMES
from envs.trajectory import PlannedTrajectory
from sparsead.checkpoint import CheckpointMismatchError
from sparsead.ego_mlp import (
    EGO_FEATURE_DIM,
    EGO_FEATURE_KEYS,
    FEATURE_SLICES,
    EgoMLP,
    EgoMLPConfig,
    EgoMLPPolicy,
    ego_features,
    load_ego_mlp,
    save_ego_mlp,
    train_ego_mlp,
)
from sparsead.policy import SparseADPolicy
from tests.sparsead.synth import empty_observation, random_observation

SMALL = EgoMLPConfig(hidden_dim=32, num_layers=2)
T_PLAN = np.arange(1, 7) * 0.5


def straight_frames(speeds: np.ndarray, commands: np.ndarray | None = None) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Frames of straight driving at constant speed v: history x = v * t (t < 0), target x = v * t."""
    obs = [empty_observation() for _ in speeds]
    t_hist = np.arange(-HISTORY_FRAMES, 0) * 0.5
    for o, v, c in zip(obs, speeds, commands if commands is not None else np.ones(len(speeds), int)):
        o["ego_status"][:] = [v, 0.0, 0.0, 4.6, 1.9]
        o["ego_history"][:, 0] = v * t_hist
        o["ego_history"][:, 3] = v
        o["ego_history_mask"][:] = 1.0
        o["command"][c] = 1.0
    frames = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
    targets = np.stack([np.stack([v * T_PLAN, np.zeros(6)], -1) for v in speeds]).astype(np.float32)
    return frames, targets


def test_feature_layout(rng):
    o = random_observation(rng)
    o["ego_history_mask"][0] = 0.0  # the oldest frame missing: its values are zeroed
    o["ego_history"][0] = 123.0
    f = ego_features(o)
    assert f.shape == (1, EGO_FEATURE_DIM) == (1, 33) and f.dtype == np.float32
    np.testing.assert_array_equal(f[0, FEATURE_SLICES["ego_status"]], o["ego_status"])
    hist = f[0, FEATURE_SLICES["ego_history"]].reshape(HISTORY_FRAMES, 4)
    np.testing.assert_array_equal(hist[0], 0.0)
    np.testing.assert_array_equal(hist[1:], o["ego_history"][1:])
    np.testing.assert_array_equal(f[0, FEATURE_SLICES["ego_history_mask"]], [0, 1, 1, 1, 1])
    np.testing.assert_array_equal(f[0, FEATURE_SLICES["command"]], o["command"])
    # a dict of batched arrays and a list of observations give the same rows
    o2 = random_observation(rng)
    batched = {k: np.stack([o[k], o2[k]]) for k in o}
    np.testing.assert_array_equal(ego_features(batched), ego_features([o, o2]))
    np.testing.assert_array_equal(ego_features(batched)[0], f[0])


def test_reads_only_ego_keys(rng):
    policy = EgoMLPPolicy.untrained(SMALL, seed=0)
    o = random_observation(rng)
    ref = policy.act(o).waypoints_xy_m
    other = {k: v.copy() for k, v in random_observation(rng, n_agents=20, n_map=30).items()}
    for k in EGO_FEATURE_KEYS:
        other[k] = o[k].copy()
    other["speed_limit"][:] = 3.0
    np.testing.assert_array_equal(policy.act(other).waypoints_xy_m, ref)
    # only the allowed keys are needed at all
    np.testing.assert_array_equal(policy.act({k: o[k] for k in EGO_FEATURE_KEYS}).waypoints_xy_m, ref)
    # and each of them matters
    for k in EGO_FEATURE_KEYS:
        changed = {kk: v.copy() for kk, v in o.items()}
        if k == "ego_history_mask":
            changed[k][0] = 0.0  # the mask is binarised: drop a frame
        else:
            changed[k] = changed[k] + 0.5
        assert not np.array_equal(policy.act(changed).waypoints_xy_m, ref), k


def test_overfits_straight_driving_and_continues_the_speed():
    speeds = np.array([2.0, 5.0, 8.0, 11.0, 14.0, 17.0])
    frames, targets = straight_frames(speeds)
    model, history = train_ego_mlp(frames, targets, None, SMALL, epochs=300, lr=3e-3, seed=0, batch_size=8,
                                   val=(frames, targets, None))
    assert len(history["train_loss"]) == len(history["val_l2_m"]) == len(history["lr"]) == 300
    assert history["train_loss"][-1] < 0.05 * history["train_loss"][0]
    assert history["val_l2_m"][-1] < 0.15
    assert history["lr"][0] == pytest.approx(3e-3) and history["lr"][-1] < 1e-4  # cosine to ~0
    # an unseen speed inside the range: about v * t
    test_frames, test_targets = straight_frames(np.array([9.5]))
    pred = model.predict(test_frames)
    assert np.abs(pred - test_targets).max() < 0.5
    policy = EgoMLPPolicy(model)
    plan = policy.act({k: v[0] for k, v in test_frames.items()})
    np.testing.assert_allclose(plan.waypoints_xy_m, pred[0], atol=1e-5)


def test_invalid_waypoints_do_not_train():
    speeds = np.array([4.0, 8.0, 12.0])
    frames, targets = straight_frames(speeds)
    valid = np.ones((3, 6), bool)
    valid[:, 3:] = False
    poisoned = targets.copy()
    poisoned[:, 3:] = np.nan  # invalid waypoints may hold anything
    a, ha = train_ego_mlp(frames, poisoned, valid, SMALL, epochs=5, lr=1e-3, seed=1, batch_size=2)
    garbage = targets.copy()
    garbage[:, 3:] = 1e3
    b, hb = train_ego_mlp(frames, garbage, valid, SMALL, epochs=5, lr=1e-3, seed=1, batch_size=2)
    assert np.isfinite(ha["train_loss"]).all()
    assert ha["train_loss"] == hb["train_loss"]
    # what invalid waypoints hold changes nothing: neither the loss nor the fitted normalisation
    assert all(torch.equal(a.state_dict()[k], b.state_dict()[k]) for k in a.state_dict())


def test_training_is_deterministic_per_seed():
    frames, targets = straight_frames(np.array([3.0, 6.0, 9.0, 12.0]), np.array([0, 1, 2, 1]))
    before = torch.random.get_rng_state()
    a, ha = train_ego_mlp(frames, targets, None, SMALL, epochs=4, lr=1e-3, seed=7, batch_size=2)
    assert torch.equal(torch.random.get_rng_state(), before)  # the global RNG is untouched
    b, hb = train_ego_mlp(frames, targets, None, SMALL, epochs=4, lr=1e-3, seed=7, batch_size=2)
    c, _ = train_ego_mlp(frames, targets, None, SMALL, epochs=4, lr=1e-3, seed=8, batch_size=2)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert ha["train_loss"] == hb["train_loss"]
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_save_load_round_trip(tmp_path, rng):
    frames, targets = straight_frames(np.array([3.0, 6.0, 9.0]))
    model, _ = train_ego_mlp(frames, targets, None, SMALL, epochs=3, lr=1e-3, seed=0)
    path = tmp_path / "ego.safetensors"
    save_ego_mlp(model, path, {"epochs": 3})
    loaded = load_ego_mlp(path, expected_config=SMALL)
    assert all(torch.equal(model.state_dict()[k], loaded.state_dict()[k]) for k in model.state_dict())
    assert torch.any(loaded.feature_std != 1.0)  # the fitted normalisation travels with it
    obs = [random_observation(rng) for _ in range(3)]
    np.testing.assert_array_equal(model.predict(obs), loaded.predict(obs))
    policy = EgoMLPPolicy.from_checkpoint(path)
    np.testing.assert_array_equal(policy.act(obs[0]).waypoints_xy_m, model.predict(obs[:1])[0])


def test_mismatched_config_refused(tmp_path):
    path = tmp_path / "ego.safetensors"
    save_ego_mlp(EgoMLP(SMALL), path)
    with pytest.raises(CheckpointMismatchError, match=r"hidden_dim \(expected 64, checkpoint 32\)"):
        load_ego_mlp(path, expected_config=dataclasses.replace(SMALL, hidden_dim=64))
    with pytest.raises(CheckpointMismatchError, match="num_layers"):
        EgoMLPPolicy.from_checkpoint(path, expected_config=dataclasses.replace(SMALL, num_layers=3))
    # a SparseAD checkpoint is not an ego-MLP one
    sp = tmp_path / "sparsead.safetensors"
    SparseADPolicy.untrained("tiny", seed=0).save(sp)
    with pytest.raises(CheckpointMismatchError, match="not an ego-MLP checkpoint"):
        load_ego_mlp(sp)


def test_policy_protocol_and_finite_output(rng):
    policy = EgoMLPPolicy.untrained(SMALL, seed=0)
    assert isinstance(policy, Policy)
    assert policy.name == "ego-mlp" and policy.privileged is False
    policy.reset(0)
    out = policy.act(random_observation(rng))
    assert isinstance(out, PlannedTrajectory) and out.waypoints_xy_m.shape == (6, 2)
    with torch.no_grad():  # a poisoned model: NaN -> zeros
        policy.model.target_mean.fill_(float("nan"))
    np.testing.assert_array_equal(policy.act(random_observation(rng)).waypoints_xy_m, 0.0)
    with torch.no_grad():  # a wild model: clipped to +-100 m
        policy.model.target_mean.fill_(1e6)
    np.testing.assert_array_equal(policy.act(random_observation(rng)).waypoints_xy_m, 100.0)
