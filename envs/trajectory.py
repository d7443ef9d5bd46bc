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
REAL_DTYPE_KINDS = "iuf"  # signed, unsigned, floating; not bool, complex, strings, objects or times


def real_array(value, what: str) -> np.ndarray:
    """`value` as a float64 array, or `InvalidActionError` naming `what` when it is not real numbers:
    bools, complex numbers (their imaginary part would be dropped), strings, None, objects and ragged
    nested lists are refused, never converted."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as err:  # ragged nested lists, unsized objects
        raise InvalidActionError(f"{what} must be an array of real numbers, got a {type(value).__name__}: {err}") from None
    if array.dtype.kind not in REAL_DTYPE_KINDS:
        raise InvalidActionError(f"{what} must be real numbers, got dtype {array.dtype} (from a {type(value).__name__})")
    return array.astype(np.float64)


def validate_waypoints(waypoints_xy_m: np.ndarray) -> np.ndarray:
    """Check type, shape, finiteness and range; return the waypoints as float64 (PLAN_STEPS, 2)."""
    w = real_array(waypoints_xy_m, "planned trajectory")
    if w.shape != (PLAN_STEPS, 2):
        raise InvalidActionError(f"planned trajectory must have shape ({PLAN_STEPS}, 2), got {w.shape}")
    bad = ~np.isfinite(w).all(axis=1)
    if bad.any():
        raise InvalidActionError(f"planned trajectory has non-finite waypoint(s) at index {np.flatnonzero(bad).tolist()}")
    with np.errstate(over="ignore"):  # huge coordinates give inf: beyond the limit all the same
        distance_m = np.hypot(w[:, 0], w[:, 1])
    far = distance_m > MAX_WAYPOINT_DISTANCE_M
    if far.any():
        i = int(np.flatnonzero(far)[0])
        raise InvalidActionError(
            f"planned waypoint {i} is {distance_m[i]:.4g} m from the ego, beyond {MAX_WAYPOINT_DISTANCE_M} m"
        )
    return w
