"""Trivial baselines: the lower bounds any planner should beat."""

from __future__ import annotations

import numpy as np

from envs.trajectory import PLAN_DT_S, PLAN_STEPS, PlannedTrajectory

PLAN_TIMES_S = PLAN_DT_S * np.arange(1, PLAN_STEPS + 1)


class ConstantVelocityPolicy:
    """Straight ahead at the current speed: blind to everyone else and to the road's curves."""

    name = "constant-velocity"
    privileged = False

    def reset(self, seed: int | None) -> None:
        pass

    def act(self, observation: dict[str, np.ndarray]) -> PlannedTrajectory:
        speed = max(0.0, float(observation["ego_status"][0]))
        return PlannedTrajectory(np.stack([speed * PLAN_TIMES_S, np.zeros(PLAN_STEPS)], axis=1))


class BrakePolicy:
    """Stop and stay: never collides by its own motion, never makes progress."""

    name = "brake"
    privileged = False

    def reset(self, seed: int | None) -> None:
        pass

    def act(self, observation: dict[str, np.ndarray]) -> PlannedTrajectory:
        return PlannedTrajectory(np.zeros((PLAN_STEPS, 2)))
