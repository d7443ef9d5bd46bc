"""Observation dicts (numpy, from `envs.observation`) -> batched float tensors for the model.

The model reads only its own keys (`MODEL_OWN_KEYS`) and its token source's (`MODEL_INPUT_KEYS` for the
ground-truth source). `ego_status` is deliberately absent: SparseAD plans
without ego status (no shortcut learning). Of `ego_history` it reads the past poses (x, y, yaw), never
the speed column: the last entry (the previous frame's pose in the current ego frame) for the memory
bank's ego-motion transform, all of them for the ego query (the paper's ego historical trajectory).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

# What the model reads beside its token source's keys (`TokenSource.observation_keys`): the command and the
# ego's past poses for the planner and the memory transform, and the observed agents' slots, which only
# say to which observed agent each prediction belongs (`sparsead.association`).
MODEL_OWN_KEYS = (
    "agents",  # (B, A, 8) x, y, yaw, length, width, vx, vy, class id
    "agents_mask",  # (B, A)
    "command",  # (B, 3) one-hot left / straight / right
    "ego_history",  # (B, H, 4): only [..., :3], the past poses (memory transform, ego query)
    "ego_history_mask",  # (B, H)
)
GROUND_TRUTH_TOKEN_KEYS = ("map_points", "map_types", "map_traffic_lights", "map_mask")  # and the agents
MODEL_INPUT_KEYS = MODEL_OWN_KEYS + GROUND_TRUTH_TOKEN_KEYS  # the ground-truth token source's model


def observation_to_batch(obs: Mapping[str, np.ndarray], device: torch.device | str = "cpu") -> dict[str, Tensor]:
    """One observation -> a batch of one (float32 tensors with a leading dim of 1)."""
    return stack_observations([obs], device)


def stack_observations(observations: Sequence[Mapping[str, np.ndarray]], device: torch.device | str = "cpu") -> dict[str, Tensor]:
    """Observations with equal shapes -> dict of (B, ...) float32 tensors (all keys kept)."""
    keys = observations[0].keys()
    return {
        k: torch.as_tensor(np.stack([np.asarray(o[k], dtype=np.float32) for o in observations]), device=device)
        for k in keys
    }


def model_inputs(batch_obs: Mapping[str, Tensor], keys: Sequence[str] = MODEL_INPUT_KEYS) -> dict[str, Tensor]:
    """The subset `keys` of a batch (the model's: `SparseAD.observation_keys`); KeyError names a missing key."""
    missing = [k for k in keys if k not in batch_obs]
    if missing:
        raise KeyError(f"batch observation lacks key(s) {missing}")
    return {k: batch_obs[k] for k in keys}


def ego_motion_from_history(batch_obs: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
    """Previous frame's ego pose in the current ego frame, from `ego_history[:, -1]`.

    Returns pose (B, 3) x_m, y_m, yaw_rad and valid (B,) bool (False at an episode's first frame).
    """
    hist = batch_obs["ego_history"]
    pose = hist[:, -1, :3].float()
    valid = batch_obs["ego_history_mask"][:, -1] > 0.5
    return pose, valid
