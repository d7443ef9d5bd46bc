"""Drivable area compliance: no ego corner may leave the drivable area by more than a tolerance."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import shapely

from envs.episode_log import EpisodeLog
from envs.geometry import box_corners
from eval.metrics.spec import Column, MetricSpec

MAX_OUTSIDE_DRIVABLE_M = 0.3  # METRICS.md


def corner_outside_distance_m(log: EpisodeLog) -> np.ndarray:
    """(T, 4) distance of each ego corner to the drivable area, m (0 inside or on the boundary)."""
    corners = box_corners(log.ego_boxes)  # (T, 4, 2)
    points = shapely.points(corners.reshape(-1, 2))  # (T * 4,)
    return shapely.distance(log.drivable_area, points).reshape(corners.shape[:2])


@dataclass(frozen=True, eq=False)
class DrivableAreaResult:
    compliance: float  # 1 or 0
    max_outside_m: float  # largest corner distance outside the drivable area over the episode
    outside_m_per_tick: np.ndarray  # (T,) largest corner distance outside at each tick


@dataclass(frozen=True)
class DrivableAreaCompliance:
    """0 if any ego corner at any tick is more than `max_outside_m` outside the drivable area."""

    name: ClassVar[str] = "drivable_area_compliance"
    max_outside_m: float = MAX_OUTSIDE_DRIVABLE_M

    def compute(self, log: EpisodeLog) -> DrivableAreaResult:
        outside_m = corner_outside_distance_m(log).max(axis=1)  # (T,)
        worst_m = float(outside_m.max())
        return DrivableAreaResult(
            compliance=float(worst_m <= self.max_outside_m),
            max_outside_m=worst_m,
            outside_m_per_tick=outside_m,
        )


SPEC = MetricSpec(
    name=DrivableAreaCompliance.name,
    tier="closed_loop",
    columns=(
        Column("drivable_area_compliance", "drivable"),
        Column("max_outside_drivable_m", "max outside", unit="m", aggregation=None),
    ),
    depends_on=("ego_boxes", "drivable_area"),
)
