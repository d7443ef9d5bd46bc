"""Driving direction compliance: distance driven against the lane direction in any 1 s window."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from envs.episode_log import EpisodeLog
from eval.metrics.spec import Column, MetricSpec

WINDOW_S = 1.0  # METRICS.md
FULL_SCORE_MAX_WRONG_WAY_M = 2.0  # <= this in every window scores 1
HALF_SCORE_MAX_WRONG_WAY_M = 6.0  # <= this scores 0.5, more scores 0
HALF_SCORE = 0.5


def wrong_way_m_per_step(log: EpisodeLog) -> np.ndarray:
    """(T-1,) distance driven against the lane from tick t to t+1, m (>= 0).

    The centre displacement is projected on the lane heading at tick t; no lane (NaN) gives 0.
    """
    step_xy = np.diff(log.ego_boxes[:, :2], axis=0)  # (T-1, 2)
    heading = log.ego_lane_heading_rad[:-1]  # (T-1,)
    along_m = np.cos(heading) * step_xy[:, 0] + np.sin(heading) * step_xy[:, 1]
    return np.where(np.isnan(heading), 0.0, np.maximum(0.0, -along_m))


@dataclass(frozen=True, eq=False)
class DrivingDirectionResult:
    compliance: float  # 1, 0.5 or 0
    max_wrong_way_m: float  # largest wrong-way distance in one window, m
    wrong_way_m_per_step: np.ndarray  # (T-1,)


@dataclass(frozen=True)
class DrivingDirectionCompliance:
    """A window holds round(window_s / dt) consecutive tick-to-tick steps (the whole episode if shorter)."""

    name: ClassVar[str] = "driving_direction_compliance"
    window_s: float = WINDOW_S
    full_score_max_m: float = FULL_SCORE_MAX_WRONG_WAY_M
    half_score_max_m: float = HALF_SCORE_MAX_WRONG_WAY_M

    def compute(self, log: EpisodeLog) -> DrivingDirectionResult:
        wrong_m = wrong_way_m_per_step(log)
        steps = max(1, round(self.window_s / log.dt_s))
        cumulative = np.concatenate([[0.0], np.cumsum(wrong_m)])  # (T,)
        window_sums = cumulative[steps:] - cumulative[:-steps] if len(wrong_m) >= steps else cumulative[-1:]
        worst_m = float(window_sums.max())
        if worst_m <= self.full_score_max_m:
            score = 1.0
        elif worst_m <= self.half_score_max_m:
            score = HALF_SCORE
        else:
            score = 0.0
        return DrivingDirectionResult(compliance=score, max_wrong_way_m=worst_m, wrong_way_m_per_step=wrong_m)


SPEC = MetricSpec(
    name=DrivingDirectionCompliance.name,
    tier="closed_loop",
    columns=(
        Column("driving_direction_compliance", "direction"),
        Column("max_wrong_way_m_per_1s", "max wrong way", unit="m", aggregation=None),
    ),
    depends_on=("ego_boxes", "ego_lane_heading_rad", "dt_s"),
    choices={
        "driving_direction_window": f"a {WINDOW_S:g} s window = round(window / dt) tick-to-tick "
        "steps; only the negative part of each step projected on the lane heading at its first tick counts "
        f"(no lane: 0); <= {FULL_SCORE_MAX_WRONG_WAY_M:g} m -> 1, <= {HALF_SCORE_MAX_WRONG_WAY_M:g} m -> 0.5, else 0",
    },
)
