"""Red-light violations: rising edges of the simulator's `ran_red_light` flag."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from envs.episode_log import EpisodeLog


@dataclass(frozen=True)
class RedLightViolations:
    """Counts False->True transitions; a flag already set at the first tick counts as one."""

    name: ClassVar[str] = "red_light_violations"

    def compute(self, log: EpisodeLog) -> int:
        flag = np.concatenate([[False], log.ran_red_light.astype(bool)])  # (T+1,)
        return int(np.count_nonzero(flag[1:] & ~flag[:-1]))
