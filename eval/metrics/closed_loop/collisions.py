"""Collision events and the nuPlan no-at-fault-collision multiplier.

An event is the first tick at which a given agent's box overlaps (or touches) the ego box; an
agent is counted at most once per episode. Classification follows nuPlan's
`no_ego_at_fault_collisions._get_collision_type`, checked in this order:
ego stopped -> STOPPED_EGO; agent stopped -> STOPPED_TRACK; agent centre behind the rear axle ->
ACTIVE_REAR; ego front edge touches the agent -> ACTIVE_FRONT; otherwise ACTIVE_LATERAL.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from envs.episode_log import EpisodeLog
from envs.geometry import boxes_overlap
from envs.scene import AgentClass
from eval.metrics.closed_loop.common import COMMON_CHOICES, STOPPED_SPEED_MPS, ego_agent_overlaps, is_behind
from eval.metrics.closed_loop.drivable_area import corner_outside_distance_m
from eval.metrics.spec import Column, MetricSpec

# nuPlan allowances: the multiplier is prod over groups of max(0, 1 - n_at_fault / (allowed + 1)).
ALLOWED_AT_FAULT_VRU = 0  # pedestrians and cyclists: first one gives 0
ALLOWED_AT_FAULT_VEHICLE = 0  # first one gives 0
ALLOWED_AT_FAULT_STATIC = 1  # first one gives 0.5, the second 0
VRU_CLASSES = (AgentClass.PEDESTRIAN, AgentClass.CYCLIST)


class CollisionType(enum.IntEnum):
    STOPPED_EGO = 0
    STOPPED_TRACK = 1
    ACTIVE_FRONT = 2
    ACTIVE_REAR = 3
    ACTIVE_LATERAL = 4


@dataclass(frozen=True)
class CollisionEvent:
    tick: int
    time_s: float  # log.time_s at the tick
    agent_id: int
    agent_class: AgentClass
    collision_type: CollisionType
    at_fault: bool


@dataclass(frozen=True)
class CollisionsResult:
    events: tuple[CollisionEvent, ...]  # ordered by tick, then agent slot
    num_at_fault_vru: int
    num_at_fault_vehicle: int
    num_at_fault_static: int
    no_at_fault_collision: float  # multiplier: 1, 0.5 or 0

    @property
    def num_total(self) -> int:
        return len(self.events)

    @property
    def num_at_fault(self) -> int:
        return self.num_at_fault_vru + self.num_at_fault_vehicle + self.num_at_fault_static


def front_edge_box(ego_box: np.ndarray) -> np.ndarray:
    """(5,) ego box -> (5,) zero-length box that is the segment front-left..front-right corner."""
    x, y, yaw, length, width = ego_box
    half_length = length / 2.0
    return np.array([x + half_length * np.cos(yaw), y + half_length * np.sin(yaw), yaw, 0.0, width])


def _allowance_score(num_at_fault: int, allowed: int) -> float:
    return max(0.0, 1.0 - num_at_fault / (allowed + 1))


@dataclass(frozen=True)
class NoAtFaultCollisions:
    """Finds and classifies collision events; multiplier 0 / 0.5 / 1 (see module docstring)."""

    name: ClassVar[str] = "no_at_fault_collision"
    stopped_speed_mps: float = STOPPED_SPEED_MPS

    def _classify(self, log: EpisodeLog, tick: int, slot: int) -> CollisionType:
        ego_box = log.ego_boxes[tick]
        agent_box = log.agent_boxes[tick, slot]
        agent_speed_mps = float(np.linalg.norm(log.agent_velocities_xy_mps[tick, slot]))
        if abs(log.ego_speed_mps[tick]) <= self.stopped_speed_mps:
            return CollisionType.STOPPED_EGO
        if log.agent_classes[slot] == AgentClass.STATIC or agent_speed_mps <= self.stopped_speed_mps:
            return CollisionType.STOPPED_TRACK
        if is_behind(ego_box, agent_box[:2]):
            return CollisionType.ACTIVE_REAR
        if boxes_overlap(front_edge_box(ego_box), agent_box):
            return CollisionType.ACTIVE_FRONT
        return CollisionType.ACTIVE_LATERAL

    def compute(self, log: EpisodeLog) -> CollisionsResult:
        overlap = ego_agent_overlaps(log)  # (T, N)
        off_drivable = corner_outside_distance_m(log).max(axis=1) > 0.0  # (T,)
        collided = overlap.any(axis=0)  # (N,)
        first_tick = overlap.argmax(axis=0)  # (N,) first True along T
        events = []
        for slot in sorted(np.flatnonzero(collided), key=lambda j: (first_tick[j], j)):
            tick = int(first_tick[slot])
            kind = self._classify(log, tick, slot)
            lateral_at_fault = bool(log.ego_in_multiple_lanes[tick] or off_drivable[tick])
            at_fault = kind in (CollisionType.STOPPED_TRACK, CollisionType.ACTIVE_FRONT) or (
                kind == CollisionType.ACTIVE_LATERAL and lateral_at_fault
            )
            events.append(
                CollisionEvent(
                    tick=tick,
                    time_s=float(log.time_s[tick]),
                    agent_id=int(log.agent_ids[slot]),
                    agent_class=AgentClass(int(log.agent_classes[slot])),
                    collision_type=kind,
                    at_fault=at_fault,
                )
            )
        at_fault_classes = [e.agent_class for e in events if e.at_fault]
        num_vru = sum(c in VRU_CLASSES for c in at_fault_classes)
        num_vehicle = at_fault_classes.count(AgentClass.VEHICLE)
        num_static = at_fault_classes.count(AgentClass.STATIC)
        multiplier = (
            _allowance_score(num_vru, ALLOWED_AT_FAULT_VRU)
            * _allowance_score(num_vehicle, ALLOWED_AT_FAULT_VEHICLE)
            * _allowance_score(num_static, ALLOWED_AT_FAULT_STATIC)
        )
        return CollisionsResult(
            events=tuple(events),
            num_at_fault_vru=num_vru,
            num_at_fault_vehicle=num_vehicle,
            num_at_fault_static=num_static,
            no_at_fault_collision=multiplier,
        )


SPEC = MetricSpec(
    name=NoAtFaultCollisions.name,
    tier="closed_loop",
    columns=(
        Column("no_at_fault_collision", "no at-fault coll."),
        Column("collisions_total", "coll.", unit="count", aggregation="sum"),
        Column("collisions_at_fault", "at-fault", unit="count", aggregation="sum"),
        Column("collisions_at_fault_vru", "at-fault VRU", unit="count", aggregation="sum"),
    ),
    depends_on=("ego_boxes", "ego_speed_mps", "ego_in_multiple_lanes", "agent_boxes", "agent_velocities_xy_mps",
                "agent_valid", "agent_classes", "drivable_area"),
    choices={
        **COMMON_CHOICES,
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
    },
)
