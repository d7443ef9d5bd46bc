"""Policies by name. Each entry builds a fresh policy; options go to its constructor.

`POLICIES[name] = (factory, description, privileged)`; privileged policies read the simulator's
ground truth (`attach(env)`) and so cannot be evaluated open loop from a log.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Callable

from envs.policy import Policy

CHECKPOINT_DIR = Path(__file__).resolve().parents[2] / "sparsead" / "checkpoints"
SPARSEAD_CHECKPOINT = CHECKPOINT_DIR / "sparsead_small.safetensors"
EGO_MLP_CHECKPOINT = CHECKPOINT_DIR / "ego_mlp.safetensors"
REBUILD_HINT = "rebuild the shipped checkpoints with `bash bench/rebuild_checkpoints.sh`"

# Degraded perception for the open-vs-closed comparison: token noise on at evaluation, much stronger
# than in training, and one agent in four dropped each frame.
DEGRADED_TOKEN_NOISE = dict(noise_in_eval=True, noise_position_std_m=1.0, noise_heading_std_rad=0.15,
                            noise_velocity_std_mps=1.5, noise_agent_drop_prob=0.25, noise_map_position_std_m=0.5,
                            noise_map_element_drop_prob=0.1)


def _expert(**options) -> Policy:
    from eval.policies.expert import ExpertPolicy

    return ExpertPolicy(**options)


def _constant_velocity(**options) -> Policy:
    from eval.policies.baselines import ConstantVelocityPolicy

    return ConstantVelocityPolicy(**options)


def _brake(**options) -> Policy:
    from eval.policies.baselines import BrakePolicy

    return BrakePolicy(**options)


def _checkpoint_path(checkpoint: str | None, default: Path) -> Path:
    path = Path(checkpoint) if checkpoint else default
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} not found; {REBUILD_HINT}")
    return path


def _sparsead(checkpoint: str | None = None, untrained: bool = False, config: str = "small", seed: int = 0,
              **options) -> Policy:
    """The shipped `small` checkpoint by default; `untrained=True` for a random model of `config`."""
    from sparsead.policy import SparseADPolicy

    if untrained:
        return SparseADPolicy.untrained(config, seed=seed, **options)
    return SparseADPolicy.from_checkpoint(_checkpoint_path(checkpoint, SPARSEAD_CHECKPOINT), **options)


def _sparsead_degraded(checkpoint: str | None = None, **options) -> Policy:
    """The shipped SparseAD with `DEGRADED_TOKEN_NOISE` on its ground-truth tokens."""
    policy = _sparsead(checkpoint, **options)
    source = policy.model.token_source
    source.config = replace(source.config, **DEGRADED_TOKEN_NOISE)
    policy.name = "sparsead-degraded"
    return policy


def _ego_mlp(checkpoint: str | None = None, **options) -> Policy:
    from sparsead.ego_mlp import EgoMLPPolicy

    return EgoMLPPolicy.from_checkpoint(_checkpoint_path(checkpoint, EGO_MLP_CHECKPOINT), **options)


POLICIES: dict[str, tuple[Callable[..., Policy], str, bool]] = {
    "expert": (_expert, "privileged route-following IDM with gap acceptance (SUMO: SUMO's driver)", True),
    "constant-velocity": (_constant_velocity, "straight ahead at the current speed", False),
    "brake": (_brake, "brake to a stop and stay", False),
    "sparsead": (_sparsead, "SparseAD (PyTorch), the shipped `small` checkpoint", False),
    "sparsead-degraded": (_sparsead_degraded, "shipped SparseAD with noisy, lossy perception tokens", False),
    "ego-mlp": (_ego_mlp, "MLP on ego status, ego history and command only (AD-MLP foil)", False),
}


def make_policy(name: str, **options) -> Policy:
    if name not in POLICIES:
        raise KeyError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}")
    return POLICIES[name][0](**options)
