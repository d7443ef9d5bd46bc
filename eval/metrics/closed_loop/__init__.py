"""Closed-loop metrics (METRICS.md, section "Closed loop"), one module per metric.

Each metric is a frozen dataclass with a `name` and a `compute(log, ...)` method taking an
`envs.episode_log.EpisodeLog`; `compute_closed_loop_metrics` runs them all. Each module declares its `MetricSpec` (columns, choices, the
log fields it reads); `record.CLOSED_LOOP_SPECS` registers them.
"""

from eval.metrics.closed_loop.collision_rates import CollisionRates, CollisionRatesResult, distance_driven_m
from eval.metrics.closed_loop.collisions import CollisionEvent, CollisionsResult, CollisionType, NoAtFaultCollisions
from eval.metrics.closed_loop.comfort import Comfort, ComfortBounds, ComfortResult
from eval.metrics.closed_loop.drivable_area import DrivableAreaCompliance, DrivableAreaResult
from eval.metrics.closed_loop.driving_direction import DrivingDirectionCompliance, DrivingDirectionResult
from eval.metrics.closed_loop.progress import Progress, ProgressResult
from eval.metrics.closed_loop.red_light import RedLightViolations
from eval.metrics.closed_loop.record import CLOSED_LOOP_SPECS, METRIC_CHOICES, compute_closed_loop_metrics
from eval.metrics.closed_loop.score import EpisodeScore, score_episode
from eval.metrics.closed_loop.speed_limit import SpeedLimitCompliance, SpeedLimitResult
from eval.metrics.closed_loop.ttc import TimeToCollision, TtcResult

__all__ = [
    "CLOSED_LOOP_SPECS",
    "METRIC_CHOICES",
    "CollisionEvent",
    "CollisionRates",
    "CollisionRatesResult",
    "CollisionType",
    "CollisionsResult",
    "Comfort",
    "ComfortBounds",
    "ComfortResult",
    "DrivableAreaCompliance",
    "DrivableAreaResult",
    "DrivingDirectionCompliance",
    "DrivingDirectionResult",
    "EpisodeScore",
    "NoAtFaultCollisions",
    "Progress",
    "ProgressResult",
    "RedLightViolations",
    "SpeedLimitCompliance",
    "SpeedLimitResult",
    "TimeToCollision",
    "TtcResult",
    "compute_closed_loop_metrics",
    "distance_driven_m",
    "score_episode",
]
