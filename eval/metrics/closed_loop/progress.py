"""Progress along the route relative to the expert, making-progress multiplier, route completion."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from envs.episode_log import EpisodeLog
from eval.metrics.spec import Column, MetricSpec

MIN_PROGRESS_M = 2.0  # both ego and expert progress are clamped up to this
MAKING_PROGRESS_MIN_RATIO = 0.2  # METRICS.md


@dataclass(frozen=True)
class ProgressResult:
    ego_progress_m: float  # route arclength gained over the episode (negative if it went back)
    expert_progress_m: float  # the reference used (the ego's own when none was given)
    progress: float  # min(1, max(ego, 2 m) / max(expert, 2 m))
    making_progress: float  # 1 if progress >= 0.2 else 0
    route_completion: float  # ego progress / route left at the start (to the goal), clipped to [0, 1]


@dataclass(frozen=True)
class Progress:
    """`expert_progress_m=None` compares the ego with itself: progress 1."""

    name: ClassVar[str] = "progress"
    min_progress_m: float = MIN_PROGRESS_M
    making_progress_min_ratio: float = MAKING_PROGRESS_MIN_RATIO

    def compute(self, log: EpisodeLog, expert_progress_m: float | None) -> ProgressResult:
        ego_m = float(log.route_progress_m[-1] - log.route_progress_m[0])
        expert_m = ego_m if expert_progress_m is None else float(expert_progress_m)
        ratio = min(1.0, max(ego_m, self.min_progress_m) / max(expert_m, self.min_progress_m))
        route_left_m = log.route_goal_m - float(log.route_progress_m[0])  # to where the route counts as completed
        completion = float(np.clip(ego_m / route_left_m, 0.0, 1.0)) if route_left_m > 0.0 else 1.0
        return ProgressResult(
            ego_progress_m=ego_m,
            expert_progress_m=expert_m,
            progress=ratio,
            making_progress=float(ratio >= self.making_progress_min_ratio),
            route_completion=completion,
        )


SPEC = MetricSpec(
    name=Progress.name,
    tier="closed_loop",
    columns=(
        Column("making_progress", "making progress"),
        Column("progress", "progress"),
        Column("route_completion", "route"),
        Column("ego_progress_m", "ego progress", unit="m", aggregation=None),
    ),
    depends_on=("route_progress_m", "route_length_m", "ego_boxes"),
    choices={
        "expert_progress_none": "expert_progress_m=None uses the ego's own progress, so progress = 1",
        "progress_clamp": f"progress = min(1, max(ego, {MIN_PROGRESS_M:g} m) / max(expert, "
        f"{MIN_PROGRESS_M:g} m)), ego = route_progress_m[-1] - route_progress_m[0]",
        "route_completion": "clip(ego progress / (route goal - route_progress_m[0]), 0, 1), the goal being where the "
        "ego's front is 1 m short of the route's end (where the episode ends); 1 if no route is left",
    },
)
