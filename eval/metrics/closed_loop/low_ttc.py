"""Low time-to-collision exposure: the fraction of an episode's ticks whose TTC is under 1 s.

`ttc_within_bound` says whether the episode ever came within 0.95 s of a projected collision; this
says for how much of the episode it drove that close. The per-tick TTC is the TTC metric's own
(`TtcResult.ttc_s_per_tick` of `episode_ttc`, computed once with the score's: stopped-ego ticks, agents behind and agents already overlapping
are skipped, which leaves the tick at inf). Every tick counts in the denominator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from envs.episode_log import EpisodeLog
from eval.metrics.closed_loop.ttc import episode_ttc
from eval.metrics.spec import Column, MetricSpec

LOW_TTC_S = 1.0


@dataclass(frozen=True)
class LowTtcExposure:
    name: ClassVar[str] = "low_ttc_exposure"
    threshold_s: float = LOW_TTC_S

    def compute(self, log: EpisodeLog) -> dict[str, float]:
        """{'low_ttc_tick_fraction': ticks with TTC < threshold_s / all ticks} (0 for an empty log)."""
        ttc_s = episode_ttc(log).ttc_s_per_tick  # (T,) inf where nothing is projected; shared with the score
        fraction = float(np.mean(ttc_s < self.threshold_s)) if log.num_ticks else 0.0
        return {"low_ttc_tick_fraction": fraction}


SPEC = MetricSpec(
    name=LowTtcExposure.name,
    tier="closed_loop",
    columns=(Column("low_ttc_tick_fraction", "TTC < 1 s", unit="%", digits=1),),
    depends_on=("ego_boxes", "ego_speed_mps", "agent_boxes", "agent_velocities_xy_mps", "agent_valid"),
    choices={
        "low_ttc_tick_fraction": f"ticks whose TTC (the ttc_within_bound projection) is strictly below {LOW_TTC_S:g} s, "
        "over all ticks of the episode; a tick with nothing projected (or a stopped ego) is not low",
    },
    compute=LowTtcExposure().compute,
)
