"""Collision rates: all collisions per km driven and time to the first collision."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from envs.episode_log import EpisodeLog
from eval.metrics.closed_loop.collisions import CollisionsResult
from eval.metrics.spec import Column, MetricSpec

METRES_PER_KM = 1000.0


def distance_driven_m(log: EpisodeLog) -> float:
    """Path length of the ego box centre, m (sum of |displacement| per tick)."""
    return float(np.linalg.norm(np.diff(log.ego_boxes[:, :2], axis=0), axis=1).sum())


@dataclass(frozen=True)
class CollisionRatesResult:
    distance_driven_m: float
    collisions_per_km: float  # all events, at fault or not; NaN if the ego did not move
    time_to_first_collision_s: float  # from the first tick; NaN without collisions


@dataclass(frozen=True)
class CollisionRates:
    name: ClassVar[str] = "collision_rates"

    def compute(self, log: EpisodeLog, collisions: CollisionsResult) -> CollisionRatesResult:
        driven_m = distance_driven_m(log)
        per_km = collisions.num_total / (driven_m / METRES_PER_KM) if driven_m > 0.0 else float("nan")
        first_s = (
            min(e.time_s for e in collisions.events) - float(log.time_s[0]) if collisions.events else float("nan")
        )
        return CollisionRatesResult(
            distance_driven_m=driven_m, collisions_per_km=float(per_km), time_to_first_collision_s=float(first_s)
        )


SPEC = MetricSpec(
    name=CollisionRates.name,
    tier="closed_loop",
    columns=(
        Column("collisions_per_km", "coll. / km", unit="1/km"),
        Column("time_to_first_collision_s", "first coll.", unit="s", aggregation=None),
        Column("distance_driven_m", "driven", unit="m", aggregation=None),
    ),
    depends_on=("ego_boxes", "time_s"),
    choices={
        "collisions_per_km": "all collision events / (ego centre path length / 1000); NaN if the ego did not move",
        "time_to_first_collision": "seconds from the first tick to the first collision event; NaN without one",
    },
)
