import dataclasses

import pytest
import torch
from safetensors.torch import save_file

from sparsead.checkpoint import CheckpointMismatchError, load_into, read_metadata
from sparsead.config import get_config
from sparsead.model import SparseAD
from sparsead.policy import SparseADPolicy, save_checkpoint
from tests.sparsead.synth import random_observation


def _same_state(a, b):
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_untrained_is_deterministic_per_seed():
    a = SparseADPolicy.untrained("tiny", seed=3)
    b = SparseADPolicy.untrained("tiny", seed=3)
    c = SparseADPolicy.untrained("tiny", seed=4)
    assert _same_state(a.model, b.model)
    assert not _same_state(a.model, c.model)


def test_round_trip_keeps_weights_buffers_and_outputs(tmp_path, rng):
    policy = SparseADPolicy.untrained("tiny", seed=1)
    with torch.no_grad():  # anchors are buffers that travel with the checkpoint
        policy.model.motion_planner.agent_anchors.add_(0.25)
        policy.model.motion_planner.plan_anchors.mul_(1.1)
    path = tmp_path / "tiny.safetensors"
    save_checkpoint(policy.model, path, {"trained_steps": "0", "note": {"a": 1}})
    assert read_metadata(path)["trained_steps"] == "0"
    loaded = SparseADPolicy.from_checkpoint(path, expected_config="tiny")
    assert "motion_planner.agent_anchors" in loaded.model.state_dict()
    assert _same_state(policy.model, loaded.model)
    obs = random_observation(rng)
    policy.reset(0)
    loaded.reset(0)
    a, b = policy.act(obs), loaded.act(obs)
    assert (a.waypoints_xy_m == b.waypoints_xy_m).all()


def test_a_checkpoint_fine_tuned_with_other_loss_weights_still_matches_its_config(tmp_path):
    path = tmp_path / "tuned.safetensors"
    save_checkpoint(SparseAD(dataclasses.replace(get_config("tiny"), plan_lateral_weight=4.0, w_collision=2.0)), path)
    loaded = SparseADPolicy.from_checkpoint(path, expected_config="tiny")
    assert loaded.config.plan_lateral_weight == 4.0  # what it was trained with stays recorded
    with pytest.raises(CheckpointMismatchError, match="embed_dim"):
        SparseADPolicy.from_checkpoint(path, expected_config="small")


def test_mismatched_config_is_refused_naming_fields(tmp_path):
    path = tmp_path / "tiny.safetensors"
    save_checkpoint(SparseADPolicy.untrained("tiny").model, path)
    with pytest.raises(CheckpointMismatchError) as e:
        SparseADPolicy.from_checkpoint(path, expected_config="small")
    msg = str(e.value)
    assert "embed_dim" in msg and "det_num_queries" in msg and "name" in msg
    other = SparseAD(dataclasses.replace(get_config("tiny"), motion_layers=2))
    with pytest.raises(CheckpointMismatchError, match="motion_layers"):
        load_into(other, path)
    bare = tmp_path / "bare.safetensors"
    save_file({"x": torch.zeros(1)}, str(bare))
    with pytest.raises(CheckpointMismatchError, match="not a SparseAD checkpoint"):
        SparseADPolicy.from_checkpoint(bare)
