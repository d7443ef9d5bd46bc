"""The policy protocol every planner implements to be run by the harness."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from envs.trajectory import PlannedTrajectory

if TYPE_CHECKING:
    from envs.render import RasterConfig


@runtime_checkable
class Policy(Protocol):
    """A planner: `reset` at the start of each episode, `act` at each planning step (2 Hz).

    `observation` is the env's Dict observation (see `envs.observation`). Privileged policies
    (the expert) set `privileged = True` and are given the env with `attach(env)` before the
    episode, from which they read the ground-truth `SceneFrame` (`env.unwrapped.scene`).

    Optional: `observation_keys` (the keys it reads; a policy naming `bev_raster` is given the env's
    bird's-eye raster) and `raster_config` (an `envs.render.RasterConfig`: which raster; see
    `raster_config_of`). For lockstep rollouts (`sparsead run --lockstep N`, `eval.rollout.rollout_lockstep`):
    `spawn()` (a policy for another episode, sharing this one's model, with its own episode state) and
    `act_batch(observations, peers)` (`peers[i].act(observations[i])` for every i in one call, the peers
    this policy and its spawns), and `lockstep_exact` (False where batched plans are not the policy's own,
    e.g. random noise drawn from a shared stream); a policy without them acts one episode at a time.
    """

    name: str
    privileged: bool

    def reset(self, seed: int | None) -> None: ...

    def act(self, observation: dict[str, np.ndarray]) -> PlannedTrajectory: ...


def raster_config_of(policy) -> "RasterConfig | None":
    """The bird's-eye raster the policy reads, None for one that reads none: its optional `raster_config`,
    else the default raster where its optional `observation_keys` name `bev_raster`."""
    from envs.render import RasterConfig

    config = getattr(policy, "raster_config", None)
    if config is None and "bev_raster" in getattr(policy, "observation_keys", ()):
        config = RasterConfig()
    return config
