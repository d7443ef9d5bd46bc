"""Control noise for perturbed demonstrations (DART, Laskey et al. 2017).

`PerturbedControls` wraps a backend and adds an Ornstein-Uhlenbeck process to the ego's
commanded acceleration and steering, so the expert drives off its own path and its next plans
show how to recover. The wrapper changes nothing else: every other call goes to the backend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ControlNoise:
    acceleration_std_mps2: float = 0.8  # stationary std of the added acceleration
    steering_std_rad: float = 0.02  # stationary std of the added front-wheel angle
    correlation_time_s: float = 1.0  # OU time constant: noise that persists long enough to drift

    def __post_init__(self) -> None:
        for name in ("acceleration_std_mps2", "steering_std_rad"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ControlNoise.{name} must be >= 0, got {getattr(self, name)}")
        if not self.correlation_time_s > 0:
            raise ValueError(f"ControlNoise.correlation_time_s must be > 0, got {self.correlation_time_s}")


class PerturbedControls:
    """A backend whose ego controls get seeded OU noise; `reset(seed)` reseeds the noise too."""

    def __init__(self, backend, noise: ControlNoise, noise_seed_offset: int = 7919):
        self._backend = backend
        self.noise = noise
        self._offset = noise_seed_offset  # noise differs from the traffic's random stream
        self._rng = np.random.default_rng(noise_seed_offset)
        self._state = np.zeros(2)

    @property
    def wrapped(self):
        return self._backend

    def __getattr__(self, name):  # everything but the control goes straight to the backend
        return getattr(self._backend, name)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng([int(seed), self._offset])
        self._state = np.zeros(2)
        self._backend.reset(seed)

    def set_ego_control(self, acceleration_mps2: float, steering_rad: float) -> None:
        n = self.noise
        decay = math.exp(-self._backend.sim_dt_s / n.correlation_time_s)
        std = np.array([n.acceleration_std_mps2, n.steering_std_rad])
        self._state = decay * self._state + std * math.sqrt(1.0 - decay**2) * self._rng.standard_normal(2)
        self._backend.set_ego_control(acceleration_mps2 + self._state[0], steering_rad + self._state[1])
