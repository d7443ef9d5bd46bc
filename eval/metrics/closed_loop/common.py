"""Ego-agent relations shared by the collision and TTC metrics (nuPlan conventions)."""

from __future__ import annotations

import numpy as np

from envs.episode_log import EpisodeLog
from envs.geometry import boxes_overlap

STOPPED_SPEED_MPS = 0.05  # |speed| at or below this counts as stopped (nuPlan's ego threshold)
REAR_AXLE_BACK_FRACTION = 0.25  # rear axle = box centre moved back by this fraction of the length
BEHIND_MIN_ANGLE_RAD = float(np.deg2rad(150.0))  # nuPlan `is_agent_behind` angle tolerance


def rear_axle_xy(boxes: np.ndarray) -> np.ndarray:
    """(..., 5) boxes -> (..., 2) rear-axle positions, m."""
    back_m = REAR_AXLE_BACK_FRACTION * boxes[..., 3]
    return boxes[..., :2] - back_m[..., None] * np.stack([np.cos(boxes[..., 2]), np.sin(boxes[..., 2])], -1)


def is_behind(ego_boxes: np.ndarray, points_xy: np.ndarray) -> np.ndarray:
    """(..., 5) ego boxes, (..., 2) points -> (...,) bool.

    True where the angle between the ego heading and the ray from the rear axle to the point
    exceeds `BEHIND_MIN_ANGLE_RAD` (nuPlan `is_agent_behind`); a point on the rear axle is not behind.
    """
    ray = points_xy - rear_axle_xy(ego_boxes)
    yaw = ego_boxes[..., 2]
    along = np.cos(yaw) * ray[..., 0] + np.sin(yaw) * ray[..., 1]
    across = -np.sin(yaw) * ray[..., 0] + np.cos(yaw) * ray[..., 1]
    return np.abs(np.arctan2(across, along)) > BEHIND_MIN_ANGLE_RAD


def ego_agent_overlaps(log: EpisodeLog) -> np.ndarray:
    """(T, N) bool: ego box overlaps (or touches) the valid agent box at that tick."""
    with np.errstate(invalid="ignore"):  # invalid slots may hold NaN; they are masked out
        overlap = boxes_overlap(log.ego_boxes[:, None, :], log.agent_boxes)  # (T, N)
    return overlap & log.agent_valid


def ego_velocity_xy_mps(log: EpisodeLog) -> np.ndarray:
    """(T, 2) world-frame ego velocity: signed speed along the box heading."""
    yaw = log.ego_boxes[:, 2]
    return log.ego_speed_mps[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], -1)


COMMON_CHOICES: dict[str, str] = {  # the nuPlan conventions shared by the collision and TTC metrics
    "stopped_threshold": f"ego and agents are stopped at |speed| <= {STOPPED_SPEED_MPS} m/s (nuPlan: 0.05 "
    "for the ego, 0.005 for tracks); STATIC agents are always stopped; the signed ego speed is taken in "
    "absolute value, so a reversing ego is moving",
    "rear_axle": f"rear axle = box centre moved back by {REAR_AXLE_BACK_FRACTION:g} x length",
    "agent_behind": "agent centre behind the ego when the ray rear axle -> agent centre is more than "
    f"{np.degrees(BEHIND_MIN_ANGLE_RAD):.0f} deg off the ego heading (nuPlan is_agent_behind)",
}
