"""Episode aggregate: nuPlan-style episode score and CARLA-style driving score.

episode_score = prod(multipliers) x weighted mean of the weighted terms (METRICS.md).
driving_score = route_completion x prod over ALL collisions of the class penalty x 0.7 per red light.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from envs.episode_log import EpisodeLog
from envs.scene import AgentClass
from eval.metrics.closed_loop import common, driving_direction, progress, speed_limit, ttc
from eval.metrics.closed_loop.collision_rates import CollisionRates
from eval.metrics.closed_loop.collisions import ALLOWED_AT_FAULT_STATIC, NoAtFaultCollisions
from eval.metrics.closed_loop.comfort import SAVGOL_POLYORDER, SAVGOL_WINDOW_TICKS, Comfort
from eval.metrics.closed_loop.drivable_area import DrivableAreaCompliance
from eval.metrics.closed_loop.driving_direction import DrivingDirectionCompliance
from eval.metrics.closed_loop.progress import Progress
from eval.metrics.closed_loop.red_light import RedLightViolations
from eval.metrics.closed_loop.speed_limit import SpeedLimitCompliance
from eval.metrics.closed_loop.ttc import TimeToCollision

MULTIPLIERS = ("no_at_fault_collision", "drivable_area_compliance", "driving_direction_compliance", "making_progress")
TERM_WEIGHTS = {"progress": 5.0, "ttc_within_bound": 5.0, "speed_limit_compliance": 4.0, "comfort": 2.0}
COLLISION_PENALTY = {  # CARLA leaderboard infraction coefficients
    AgentClass.PEDESTRIAN: 0.50,
    AgentClass.VEHICLE: 0.60,
    AgentClass.CYCLIST: 0.60,  # CARLA spawns bicycles as vehicle actors
    AgentClass.STATIC: 0.65,
}
RED_LIGHT_PENALTY = 0.7

METRIC_CHOICES: dict[str, str] = {
    "stopped_threshold": f"ego and agents are stopped at |speed| <= {common.STOPPED_SPEED_MPS} m/s (nuPlan: 0.05 "
    "for the ego, 0.005 for tracks); STATIC agents are always stopped; the signed ego speed is taken in "
    "absolute value, so a reversing ego is moving",
    "rear_axle": f"rear axle = box centre moved back by {common.REAR_AXLE_BACK_FRACTION:g} x length",
    "agent_behind": "agent centre behind the ego when the ray rear axle -> agent centre is more than "
    f"{math.degrees(common.BEHIND_MIN_ANGLE_RAD):.0f} deg off the ego heading (nuPlan is_agent_behind)",
    "reversing_ego": "no mirroring for a reversing ego: its body front stays the front, so reversing into a "
    "stopped agent is STOPPED_TRACK (at fault) and into a moving agent behind ACTIVE_REAR (not at fault), "
    "as nuPlan classifies it",
    "collision_event": "one event per agent per episode, at the first tick its box overlaps or touches the ego box",
    "front_collision": "ego front edge = zero-length box from the front-left to the front-right corner, "
    "tested with boxes_overlap (touching counts)",
    "off_drivable_for_lateral": "a lateral strike is at fault if ego_in_multiple_lanes or any ego corner is "
    "outside the drivable area (distance > 0) at that tick",
    "static_at_fault": f"at-fault static collisions: max(0, 1 - n / {ALLOWED_AT_FAULT_STATIC + 1}), 0.5 for the "
    "first, 0 from the second (nuPlan max_violation_threshold_object = 1)",
    "cyclist_group": "cyclists count as vulnerable road users for the at-fault multiplier (nuPlan BICYCLE)",
    "driving_direction_window": f"a {driving_direction.WINDOW_S:g} s window = round(window / dt) tick-to-tick "
    "steps; only the negative part of each step projected on the lane heading at its first tick counts "
    f"(no lane: 0); <= {driving_direction.FULL_SCORE_MAX_WRONG_WAY_M:g} m -> 1, "
    f"<= {driving_direction.HALF_SCORE_MAX_WRONG_WAY_M:g} m -> 0.5, else 0",
    "expert_progress_none": "expert_progress_m=None uses the ego's own progress, so progress = 1",
    "progress_clamp": f"progress = min(1, max(ego, {progress.MIN_PROGRESS_M:g} m) / max(expert, "
    f"{progress.MIN_PROGRESS_M:g} m)), ego = route_progress_m[-1] - route_progress_m[0]",
    "route_completion": "clip(ego progress / (route goal - route_progress_m[0]), 0, 1), the goal being where the ego's "
                        "front is 1 m short of the route's end (where the episode ends); 1 if no route is left",
    "ttc_projection": f"steps {ttc.TTC_STEP_S:g} .. {ttc.TTC_HORIZON_S:g} s inclusive, at every tick; ego along "
    "its heading at its signed speed, agents with their velocity vectors; skips ticks with a stopped ego, "
    "agents overlapping the ego at the tick (no TTC = 0 at collisions) and agents behind; not restricted to "
    "agents ahead; min_ttc_s = inf when nothing is projected to collide",
    "speed_limit": "rectangle rule, each tick stands for dt, duration = T * dt; normaliser "
    f"{speed_limit.OVERSPEED_NORMALISER_MPS} m/s; |speed| against the limit; a NaN limit never counts",
    "comfort_derivatives": f"Savitzky-Golay polyorder {SAVGOL_POLYORDER}, window {SAVGOL_WINDOW_TICKS} ticks "
    "(or the largest odd window <= T), deriv 1, delta dt; longitudinal acceleration from the signed speed, "
    "yaw rate from the unwrapped box yaw, lateral acceleration = speed x yaw rate; yaw acceleration and "
    "longitudinal jerk differentiate the smoothed series; jerk = |d/dt of the body-frame (lon, lat) "
    "acceleration vector| (nuPlan: d|a|/dt); episodes under 3 ticks are comfortable by default",
    "cyclist_penalty": "CARLA-style driving score: a cyclist collision takes the vehicle penalty "
    f"{COLLISION_PENALTY[AgentClass.CYCLIST]:.2f}",
    "driving_score_collisions": "every collision event multiplies the driving score, at fault or not",
    "red_light": f"violations = rising edges of ran_red_light (set at the first tick counts), x{RED_LIGHT_PENALTY} "
    "each in the driving score",
    "collisions_per_km": "all collision events / (ego centre path length / 1000); NaN if the ego did not move",
    "time_to_first_collision": "seconds from the first tick to the first collision event; NaN without one",
}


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
    ttc_result = TimeToCollision().compute(log)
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
        collisions_per_km=rates.collisions_per_km,
        time_to_first_collision_s=rates.time_to_first_collision_s,
        min_ttc_s=ttc_result.min_ttc_s,
        max_outside_drivable_m=drivable.max_outside_m,
        max_wrong_way_m_per_1s=direction.max_wrong_way_m,
        red_light_violations=red_lights,
        distance_driven_m=rates.distance_driven_m,
        ego_progress_m=prog.ego_progress_m,
    )


def compute_closed_loop_metrics(log: EpisodeLog, expert_progress_m: float | None) -> dict[str, float]:
    """Flat dict of `EpisodeScore`'s fields (the run summary's closed-loop columns)."""
    return score_episode(log, expert_progress_m).as_dict()
