"""Policies by name. Each entry builds a fresh policy; options go to its constructor."""

from __future__ import annotations

from typing import Callable

from envs.policy import Policy


def _expert(**options) -> Policy:
    from eval.policies.expert import ExpertPolicy

    return ExpertPolicy(**options)


def _constant_velocity(**options) -> Policy:
    from eval.policies.baselines import ConstantVelocityPolicy

    return ConstantVelocityPolicy(**options)


def _brake(**options) -> Policy:
    from eval.policies.baselines import BrakePolicy

    return BrakePolicy(**options)


def _sparsead(checkpoint: str | None = None, config: str = "small", seed: int = 0, **options) -> Policy:
    """The shipped checkpoint when there is one (issue: training); until then an untrained model."""
    from sparsead.policy import SparseADPolicy

    if checkpoint:
        return SparseADPolicy.from_checkpoint(checkpoint, **options)
    return SparseADPolicy.untrained(config, seed=seed, **options)


POLICIES: dict[str, tuple[Callable[..., Policy], str]] = {
    "expert": (_expert, "privileged route-following IDM with gap acceptance (SUMO: SUMO's driver)"),
    "constant-velocity": (_constant_velocity, "straight ahead at the current speed"),
    "brake": (_brake, "brake to a stop and stay"),
    "sparsead": (_sparsead, "SparseAD (PyTorch); untrained `small` until a checkpoint ships"),
}


def make_policy(name: str, **options) -> Policy:
    if name not in POLICIES:
        raise KeyError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}")
    return POLICIES[name][0](**options)
