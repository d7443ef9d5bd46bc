"""The policy protocol every planner implements to be run by the harness."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from envs.trajectory import PlannedTrajectory


@runtime_checkable
class Policy(Protocol):
    """A planner: `reset` at the start of each episode, `act` at each planning step (2 Hz).

    `observation` is the env's Dict observation (see `envs.observation`). Privileged policies
    (the expert) set `privileged = True` and are given the env with `attach(env)` before the
    episode, from which they read the ground-truth `SceneFrame` (`env.unwrapped.scene`).
    """

    name: str
    privileged: bool

    def reset(self, seed: int | None) -> None: ...

    def act(self, observation: dict[str, np.ndarray]) -> PlannedTrajectory: ...
