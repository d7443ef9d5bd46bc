"""The policy's output contract: a planned trajectory in the ego frame, plus optional predictions."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PLAN_STEPS = 6  # waypoints
PLAN_DT_S = 0.5  # spacing: 3 s horizon, as nuScenes
PREDICTION_MODES = 6
PREDICTION_STEPS = 12  # 6 s at 0.5 s


@dataclass(frozen=True, eq=False)
class AgentPredictions:
    """Multi-modal futures for the observed agents, ego frame at the planning time."""

    agent_ids: np.ndarray  # (N,) int64, ids from the observation's `agent_ids`
    trajectories_xy_m: np.ndarray  # (N, PREDICTION_MODES, PREDICTION_STEPS, 2)
    mode_scores: np.ndarray  # (N, PREDICTION_MODES), summing to 1 per agent


@dataclass(frozen=True, eq=False)
class PlannedTrajectory:
    """Ego waypoints at t = 0.5, 1.0, ... 3.0 s in the ego frame (x forward, y left), metres."""

    waypoints_xy_m: np.ndarray  # (PLAN_STEPS, 2)
    predictions: AgentPredictions | None = None
    extras: dict = field(default_factory=dict)  # decoded boxes, map elements, ... for recordings

    def __post_init__(self) -> None:
        validate_waypoints(self.waypoints_xy_m)


class InvalidActionError(ValueError):
    """A policy produced an action the harness refuses to execute (NaN, wrong shape, out of range)."""


MAX_WAYPOINT_DISTANCE_M = 150.0  # 3 s at 50 m/s: anything beyond is not a drivable plan


def validate_waypoints(waypoints_xy_m: np.ndarray) -> np.ndarray:
    """Check shape, finiteness and range; return the waypoints as float64 (PLAN_STEPS, 2)."""
    w = np.asarray(waypoints_xy_m, dtype=np.float64)
    if w.shape != (PLAN_STEPS, 2):
        raise InvalidActionError(f"planned trajectory must have shape ({PLAN_STEPS}, 2), got {w.shape}")
    bad = ~np.isfinite(w).all(axis=1)
    if bad.any():
        raise InvalidActionError(f"planned trajectory has non-finite waypoint(s) at index {np.flatnonzero(bad).tolist()}")
    far = np.linalg.norm(w, axis=1) > MAX_WAYPOINT_DISTANCE_M
    if far.any():
        i = int(np.flatnonzero(far)[0])
        raise InvalidActionError(
            f"planned waypoint {i} is {np.linalg.norm(w[i]):.1f} m from the ego, beyond {MAX_WAYPOINT_DISTANCE_M} m"
        )
    return w
