"""Time to collision (nuPlan `time_to_collision_within_bound`), vectorised over agents and steps.

At every tick with |ego speed| > 0.05 m/s, the ego (along its heading at its signed speed) and every
valid agent (its velocity vector, heading kept) are moved at constant velocity to
t = 0.1, 0.2, ..., 3.0 s; the TTC is the first such t at which the boxes overlap. Agents already
overlapping the ego at the tick (collisions) and agents behind the ego (nuPlan `is_agent_behind`)
are skipped. No conflict within the horizon gives TTC = inf.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from envs.episode_log import EpisodeLog
from envs.geometry import boxes_overlap
from eval.metrics.closed_loop.common import STOPPED_SPEED_MPS, ego_agent_overlaps, ego_velocity_xy_mps, is_behind
from eval.metrics.spec import Column, MetricSpec

TTC_HORIZON_S = 3.0
TTC_STEP_S = 0.1
TTC_BOUND_S = 0.95  # METRICS.md: below this the term scores 0
PREFILTER_MARGIN_M = 1e-6  # keeps exactly touching boxes through the circle pre-filter
PAIRS_PER_CHUNK = 4096  # ego-agent pairs projected at once (bounds memory at ~4096 x 30 boxes)


@dataclass(frozen=True, eq=False)
class TtcResult:
    ttc_within_bound: float  # 1 if min_ttc_s >= 0.95 s else 0
    min_ttc_s: float  # over the episode; inf if no conflict was projected
    ttc_s_per_tick: np.ndarray  # (T,) inf where none


def _min_distance_within(rel_xy: np.ndarray, rel_v: np.ndarray, horizon_s: float) -> np.ndarray:
    """(P, 2), (P, 2) -> (P,) least |rel_xy + rel_v * t| over t in [0, horizon_s], m."""
    speed2 = (rel_v**2).sum(-1)
    t_star = np.clip(-(rel_xy * rel_v).sum(-1) / np.maximum(speed2, 1e-12), 0.0, horizon_s)
    return np.linalg.norm(rel_xy + rel_v * t_star[:, None], axis=-1)


@dataclass(frozen=True)
class TimeToCollision:
    name: ClassVar[str] = "ttc_within_bound"
    horizon_s: float = TTC_HORIZON_S
    step_s: float = TTC_STEP_S
    ttc_bound_s: float = TTC_BOUND_S
    stopped_speed_mps: float = STOPPED_SPEED_MPS

    def compute(self, log: EpisodeLog) -> TtcResult:
        ego_v = ego_velocity_xy_mps(log)  # (T, 2)
        with np.errstate(invalid="ignore"):
            candidate = (
                log.agent_valid
                & (np.abs(log.ego_speed_mps) > self.stopped_speed_mps)[:, None]
                & ~ego_agent_overlaps(log)
                & ~is_behind(log.ego_boxes[:, None, :], log.agent_boxes[..., :2])
            )  # (T, N)
        ticks, slots = np.nonzero(candidate)  # (P,) each
        ego_box = log.ego_boxes[ticks]  # (P, 5)
        agent_box = log.agent_boxes[ticks, slots]  # (P, 5)
        ego_vp = ego_v[ticks]  # (P, 2)
        agent_vp = log.agent_velocities_xy_mps[ticks, slots]  # (P, 2)

        # Exact pre-filter: the circumscribed circles never meet within the horizon -> no overlap.
        reach_m = 0.5 * (np.hypot(ego_box[:, 3], ego_box[:, 4]) + np.hypot(agent_box[:, 3], agent_box[:, 4]))
        closest_m = _min_distance_within(agent_box[:, :2] - ego_box[:, :2], agent_vp - ego_vp, self.horizon_s)
        near = closest_m <= reach_m + PREFILTER_MARGIN_M
        ticks, ego_box, agent_box, ego_vp, agent_vp = (a[near] for a in (ticks, ego_box, agent_box, ego_vp, agent_vp))

        steps_s = self.step_s * np.arange(1, round(self.horizon_s / self.step_s) + 1)  # (S,)
        pair_ttc_s = np.full(len(ticks), np.inf)  # (P,)
        for lo in range(0, len(ticks), PAIRS_PER_CHUNK):
            sl = slice(lo, lo + PAIRS_PER_CHUNK)
            ego_future = np.repeat(ego_box[sl, None, :], len(steps_s), axis=1)  # (p, S, 5)
            agent_future = np.repeat(agent_box[sl, None, :], len(steps_s), axis=1)
            ego_future[..., :2] += ego_vp[sl, None, :] * steps_s[None, :, None]
            agent_future[..., :2] += agent_vp[sl, None, :] * steps_s[None, :, None]
            hit = boxes_overlap(ego_future, agent_future)  # (p, S)
            pair_ttc_s[sl] = np.where(hit.any(axis=1), steps_s[hit.argmax(axis=1)], np.inf)

        ttc_per_tick = np.full(log.num_ticks, np.inf)
        np.minimum.at(ttc_per_tick, ticks, pair_ttc_s)
        worst_s = float(ttc_per_tick.min())
        return TtcResult(
            ttc_within_bound=float(worst_s >= self.ttc_bound_s), min_ttc_s=worst_s, ttc_s_per_tick=ttc_per_tick
        )



_EPISODE_TTC: weakref.WeakKeyDictionary[EpisodeLog, TtcResult] = weakref.WeakKeyDictionary()


def episode_ttc(log: EpisodeLog) -> TtcResult:
    """`TimeToCollision()` (the default bounds) of an episode's log, computed once per log: the episode score
    and any other closed-loop metric that reads the per-tick TTC share it (logs are immutable)."""
    result = _EPISODE_TTC.get(log)
    if result is None:
        result = _EPISODE_TTC[log] = TimeToCollision().compute(log)
    return result

SPEC = MetricSpec(
    name=TimeToCollision.name,
    tier="closed_loop",
    columns=(Column("ttc_within_bound", "TTC"), Column("min_ttc_s", "min TTC", unit="s", aggregation=None)),
    depends_on=("ego_boxes", "ego_speed_mps", "agent_boxes", "agent_velocities_xy_mps", "agent_valid"),
    choices={
        "ttc_projection": f"steps {TTC_STEP_S:g} .. {TTC_HORIZON_S:g} s inclusive, at every tick; ego along "
        "its heading at its signed speed, agents with their velocity vectors; skips ticks with a stopped ego, "
        "agents overlapping the ego at the tick (no TTC = 0 at collisions) and agents behind; not restricted to "
        "agents ahead; min_ttc_s = inf when nothing is projected to collide",
    },
)
