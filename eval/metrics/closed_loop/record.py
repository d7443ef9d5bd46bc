"""The closed-loop columns of an episode record: every registered closed-loop metric, computed on its log.

`CLOSED_LOOP_SPECS` is the registration list. A metric of the episode score is computed by
`score.score_episode` (its terms need one another's results); any other metric declares a `compute`
in its `MetricSpec` and adds its columns to the record here. Adding such a metric takes its own
module, its test and its registration below (the import and the entry).
"""

from __future__ import annotations

from envs.episode_log import EpisodeLog
from eval.metrics.closed_loop import (
    collision_rates,
    collisions,
    comfort,
    drivable_area,
    driving_direction,
    low_ttc,
    progress,
    red_light,
    score,
    speed_limit,
    ttc,
)
from eval.metrics.spec import MetricSpec

CLOSED_LOOP_SPECS: tuple[MetricSpec, ...] = (
    score.SPEC,
    collisions.SPEC,
    drivable_area.SPEC,
    driving_direction.SPEC,
    progress.SPEC,
    ttc.SPEC,
    speed_limit.SPEC,
    comfort.SPEC,
    collision_rates.SPEC,
    red_light.SPEC,
    low_ttc.SPEC,
)

# Every closed-loop choice, written into a run's summary.json as `metric_choices`.
METRIC_CHOICES: dict[str, str] = {k: v for spec in CLOSED_LOOP_SPECS for k, v in spec.choices.items()}


def compute_closed_loop_metrics(log: EpisodeLog, expert_progress_m: float | None) -> dict[str, float]:
    """The record's closed-loop columns: `EpisodeScore`'s fields, then each further metric's columns."""
    out = score.score_episode(log, expert_progress_m).as_dict()
    for spec in CLOSED_LOOP_SPECS:
        if spec.compute is None:
            continue
        values = spec.compute(log)
        expected = {c.key for c in spec.columns}
        if set(values) != expected:
            raise ValueError(f"closed-loop metric {spec.name!r} returned columns {sorted(values)}, declared {sorted(expected)}")
        out.update({k: float(v) for k, v in values.items()})
    return out
