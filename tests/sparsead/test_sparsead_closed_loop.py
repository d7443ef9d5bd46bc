"""The shipped checkpoints: they load by default, drive a held-out episode, and the variants differ."""

import numpy as np

from eval.policies import EGO_MLP_CHECKPOINT, SPARSEAD_CHECKPOINT, make_policy
from eval.runner import EpisodeTask, run_episode
from sparsead.checkpoint import read_metadata


def test_shipped_sparsead_drives_a_held_out_merge_episode():
    record = run_episode(EpisodeTask("merge", 0, "sparsead"))  # seed 0: a test-split seed, never trained on
    assert record["status"] == "ok", record["error"]
    assert record["end_reason"] != "collision"
    assert record["distance_driven_m"] > 100.0  # it drives, it does not stand still


def test_shipped_checkpoints_carry_their_training_record():
    meta = read_metadata(SPARSEAD_CHECKPOINT)
    assert "training" in meta and "sparsead_config" in meta
    assert SPARSEAD_CHECKPOINT.stat().st_size < 20e6 and EGO_MLP_CHECKPOINT.stat().st_size < 5e6
    assert make_policy("ego-mlp").name == "ego-mlp"


def test_untrained_and_degraded_variants_differ_from_the_shipped_model():
    from envs.env import ClosedLoopEnv

    env = ClosedLoopEnv("merge")
    obs, _ = env.reset(seed=0)
    env.close()
    plans = {}
    for name, options in (("sparsead", {}), ("sparsead-degraded", {}), ("untrained", {"untrained": True})):
        policy = make_policy("sparsead-degraded" if name == "sparsead-degraded" else "sparsead", **options)
        policy.reset(0)
        plans[name] = policy.act(obs).waypoints_xy_m
    assert make_policy("sparsead-degraded").name == "sparsead-degraded"
    assert not np.allclose(plans["sparsead"], plans["sparsead-degraded"])
    assert not np.allclose(plans["sparsead"], plans["untrained"])
