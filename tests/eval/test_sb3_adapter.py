"""A stable-baselines3 agent trained on our Gymnasium env is benchmarked through the adapter."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers sparsead/*-v0)
from eval.policies import policy_entry, resolve_policy_options
from eval.runner import EpisodeTask, run_episode


def test_an_sb3_ppo_agent_trained_on_highway_runs_closed_loop_with_every_metric(tmp_path):
    from stable_baselines3 import PPO

    env = gym.make("sparsead/Highway-v0")
    model = PPO("MultiInputPolicy", env, n_steps=32, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=32)
    env.close()
    path = tmp_path / "ppo.zip"
    model.save(str(path))
    name = "eval.policies.sb3:load_sb3"
    assert policy_entry(name).source == name
    options = resolve_policy_options(name, {"path": str(path)})
    record = run_episode(EpisodeTask("highway-dense", 0, name, options))
    assert record["status"] == "ok", record["error"]
    assert record["steps"] > 0 and np.isfinite(record["episode_score"])
    assert record["policy"] == name


def test_a_missing_model_file_is_named():
    from eval.policies.sb3 import load_sb3

    with pytest.raises(FileNotFoundError, match="no SB3 model at nowhere.zip"):
        load_sb3("nowhere.zip")
