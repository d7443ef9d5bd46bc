"""Speed limit compliance: over-speed integrated over the episode, normalised by 2.23 m/s x duration."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from envs.episode_log import EpisodeLog
from eval.metrics.spec import Column, MetricSpec

OVERSPEED_NORMALISER_MPS = 2.23  # METRICS.md (nuPlan's 5 mph)


@dataclass(frozen=True)
class SpeedLimitResult:
    compliance: float  # max(0, 1 - overspeed_integral_m / (2.23 m/s * duration_s))
    overspeed_integral_m: float  # sum of max(0, |speed| - limit) * dt, m
    max_overspeed_mps: float


@dataclass(frozen=True)
class SpeedLimitCompliance:
    """Each tick stands for dt seconds (duration = T * dt); a NaN limit (none) never counts as over."""

    name: ClassVar[str] = "speed_limit_compliance"
    normaliser_mps: float = OVERSPEED_NORMALISER_MPS

    def compute(self, log: EpisodeLog) -> SpeedLimitResult:
        over_mps = np.nan_to_num(np.maximum(0.0, np.abs(log.ego_speed_mps) - log.speed_limit_mps), nan=0.0)  # (T,)
        integral_m = float(over_mps.sum() * log.dt_s)
        score = max(0.0, 1.0 - integral_m / (self.normaliser_mps * log.duration_s))
        return SpeedLimitResult(
            compliance=score, overspeed_integral_m=integral_m, max_overspeed_mps=float(over_mps.max())
        )


SPEC = MetricSpec(
    name=SpeedLimitCompliance.name,
    tier="closed_loop",
    columns=(Column("speed_limit_compliance", "speed limit"),),
    depends_on=("ego_speed_mps", "speed_limit_mps", "dt_s"),
    choices={
        "speed_limit": "rectangle rule, each tick stands for dt, duration = T * dt; normaliser "
        f"{OVERSPEED_NORMALISER_MPS} m/s; |speed| against the limit; a NaN limit never counts",
    },
)
