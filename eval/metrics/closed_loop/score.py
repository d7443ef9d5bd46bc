"""Episode aggregate: nuPlan-style episode score and CARLA-style driving score.

episode_score = prod(multipliers) x weighted mean of the weighted terms (METRICS.md).
driving_score = route_completion x prod over ALL collisions of the class penalty x 0.7 per red light.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from envs.episode_log import EpisodeLog
from envs.scene import AgentClass
from eval.metrics.closed_loop.collision_rates import CollisionRates
from eval.metrics.closed_loop.collisions import NoAtFaultCollisions
from eval.metrics.closed_loop.comfort import Comfort
from eval.metrics.closed_loop.drivable_area import DrivableAreaCompliance
from eval.metrics.closed_loop.driving_direction import DrivingDirectionCompliance
from eval.metrics.closed_loop.progress import Progress
from eval.metrics.closed_loop.red_light import RedLightViolations
from eval.metrics.closed_loop.speed_limit import SpeedLimitCompliance
from eval.metrics.closed_loop.ttc import episode_ttc
from eval.metrics.spec import Column, MetricSpec

MULTIPLIERS = ("no_at_fault_collision", "drivable_area_compliance", "driving_direction_compliance", "making_progress")
TERM_WEIGHTS = {"progress": 5.0, "ttc_within_bound": 5.0, "speed_limit_compliance": 4.0, "comfort": 2.0}
COLLISION_PENALTY = {  # CARLA leaderboard infraction coefficients
    AgentClass.PEDESTRIAN: 0.50,
    AgentClass.VEHICLE: 0.60,
    AgentClass.CYCLIST: 0.60,  # CARLA spawns bicycles as vehicle actors
    AgentClass.STATIC: 0.65,
}
RED_LIGHT_PENALTY = 0.7


@dataclass(frozen=True)
class EpisodeScore:
    """Every closed-loop number of one episode (floats, NaN where undefined). Units in names."""

    no_at_fault_collision: float
    drivable_area_compliance: float
    driving_direction_compliance: float
    making_progress: float
    progress: float
    ttc_within_bound: float
    speed_limit_compliance: float
    comfort: float
    episode_score: float
    route_completion: float
    driving_score: float
    collisions_total: float
    collisions_at_fault: float
    collisions_at_fault_vru: float  # of them with pedestrians and cyclists
    collisions_per_km: float
    time_to_first_collision_s: float
    min_ttc_s: float
    max_outside_drivable_m: float
    max_wrong_way_m_per_1s: float
    red_light_violations: float
    distance_driven_m: float
    ego_progress_m: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def score_episode(log: EpisodeLog, expert_progress_m: float | None) -> EpisodeScore:
    """All closed-loop metrics of one episode; `expert_progress_m` None compares the ego with itself."""
    collisions = NoAtFaultCollisions().compute(log)
    rates = CollisionRates().compute(log, collisions)
    drivable = DrivableAreaCompliance().compute(log)
    direction = DrivingDirectionCompliance().compute(log)
    prog = Progress().compute(log, expert_progress_m)
    ttc_result = episode_ttc(log)
    speed = SpeedLimitCompliance().compute(log)
    comfort = Comfort().compute(log)
    red_lights = RedLightViolations().compute(log)

    multipliers = {
        "no_at_fault_collision": collisions.no_at_fault_collision,
        "drivable_area_compliance": drivable.compliance,
        "driving_direction_compliance": direction.compliance,
        "making_progress": prog.making_progress,
    }
    terms = {
        "progress": prog.progress,
        "ttc_within_bound": ttc_result.ttc_within_bound,
        "speed_limit_compliance": speed.compliance,
        "comfort": comfort.comfort,
    }
    weighted = sum(TERM_WEIGHTS[k] * v for k, v in terms.items()) / sum(TERM_WEIGHTS.values())
    collision_factor = math.prod(COLLISION_PENALTY[e.agent_class] for e in collisions.events)
    return EpisodeScore(
        **multipliers,
        **terms,
        episode_score=math.prod(multipliers[k] for k in MULTIPLIERS) * weighted,
        route_completion=prog.route_completion,
        driving_score=prog.route_completion * collision_factor * RED_LIGHT_PENALTY**red_lights,
        collisions_total=collisions.num_total,
        collisions_at_fault=collisions.num_at_fault,
        collisions_at_fault_vru=collisions.num_at_fault_vru,
        collisions_per_km=rates.collisions_per_km,
        time_to_first_collision_s=rates.time_to_first_collision_s,
        min_ttc_s=ttc_result.min_ttc_s,
        max_outside_drivable_m=drivable.max_outside_m,
        max_wrong_way_m_per_1s=direction.max_wrong_way_m,
        red_light_violations=red_lights,
        distance_driven_m=rates.distance_driven_m,
        ego_progress_m=prog.ego_progress_m,
    )


SPEC = MetricSpec(
    name="episode_score",
    tier="closed_loop",
    columns=(Column("episode_score", "score"), Column("driving_score", "drive")),
    depends_on=("the other closed-loop metrics' results",),
    choices={
        "episode_score": f"prod of {', '.join(MULTIPLIERS)} x the weighted mean of "
        + ", ".join(f"{k} ({w:g})" for k, w in TERM_WEIGHTS.items()),
        "cyclist_penalty": "CARLA-style driving score: a cyclist collision takes the vehicle penalty "
        f"{COLLISION_PENALTY[AgentClass.CYCLIST]:.2f}",
        "driving_score_collisions": "every collision event multiplies the driving score, at fault or not",
        "driving_score_red_light": f"x{RED_LIGHT_PENALTY} per red-light violation in the driving score",
    },
)
