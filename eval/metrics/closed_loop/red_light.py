"""Red-light violations: rising edges of the simulator's `ran_red_light` flag."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from envs.episode_log import EpisodeLog
from eval.metrics.spec import Column, MetricSpec


@dataclass(frozen=True)
class RedLightViolations:
    """Counts False->True transitions; a flag already set at the first tick counts as one."""

    name: ClassVar[str] = "red_light_violations"

    def compute(self, log: EpisodeLog) -> int:
        flag = np.concatenate([[False], log.ran_red_light.astype(bool)])  # (T+1,)
        return int(np.count_nonzero(flag[1:] & ~flag[:-1]))


SPEC = MetricSpec(
    name=RedLightViolations.name,
    tier="closed_loop",
    columns=(Column("red_light_violations", "red lights", unit="count", aggregation="sum"),),
    depends_on=("ran_red_light",),
    choices={"red_light": "violations = rising edges of ran_red_light (set at the first tick counts)"},
)
