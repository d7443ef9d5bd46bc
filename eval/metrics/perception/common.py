"""Shared constants and helpers of the perception metrics (METRICS.md, "Perception").

Everything is in the ego frame at the frame's time (x forward, y left, metres; yaw in radians
from +x; velocities in m/s). Boxes are (..., 7): x, y, yaw, length, width, vx, vy.
"""

from __future__ import annotations

import numpy as np

from envs.scene import AgentClass, MapElementType

# The evaluation range: the observation's (and SparseAD's) square perception range, |x| and |y| <= 51.2 m.
# nuScenes uses per-class radii (50 m for cars, 40 m for pedestrians, ...); MapTR a 30 m x 60 m patch.
PERCEPTION_RANGE_M = 51.2

DETECTION_CLASSES = (AgentClass.VEHICLE, AgentClass.PEDESTRIAN, AgentClass.CYCLIST, AgentClass.STATIC)
TRACKING_CLASSES = (AgentClass.VEHICLE, AgentClass.PEDESTRIAN, AgentClass.CYCLIST)  # moving classes only
MAP_CLASSES = (MapElementType.DIVIDER, MapElementType.CROSSING, MapElementType.BOUNDARY, MapElementType.CENTERLINE)


def class_name(c) -> str:
    return c.name.lower()


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """(...,) -> (...,) in [-pi, pi)."""
    return (np.asarray(angle_rad, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def in_range(xy: np.ndarray, range_m: float = PERCEPTION_RANGE_M) -> np.ndarray:
    """(..., 2) positions -> (...,) bool: inside the square range |x| <= range_m and |y| <= range_m."""
    xy = np.asarray(xy, dtype=np.float64)
    return (np.abs(xy) <= range_m).all(axis=-1)


def score_order(scores: np.ndarray) -> np.ndarray:
    """Indices by decreasing score; ties: the later index first (nuScenes' ``sorted((v, i))[::-1]``)."""
    scores = np.asarray(scores, dtype=np.float64)
    return np.lexsort((np.arange(len(scores)), scores))[::-1]


def as_array(x, name: str, tail: tuple[int | None, ...] = (), dtype=np.float64) -> np.ndarray:
    """np.asarray with a shape check naming the argument: (n, *tail), None = any size; empty -> (0, *tail)."""
    a = np.asarray(x, dtype=dtype)
    if a.size == 0:
        return np.zeros((0,) + tuple(1 if t is None else t for t in tail), dtype=dtype)
    if a.ndim != 1 + len(tail) or any(t is not None and a.shape[1 + i] != t for i, t in enumerate(tail)):
        want = "(n" + "".join(f", {'*' if t is None else t}" for t in tail) + ")"
        raise ValueError(f"{name} must be {want}, got {a.shape}")
    return a


def check_finite(a: np.ndarray, name: str) -> None:
    if not np.isfinite(a).all():
        raise ValueError(f"{name} has non-finite (NaN or inf) values")


def check_same_length(name_a: str, a: np.ndarray, name_b: str, b: np.ndarray) -> None:
    if len(a) != len(b):
        raise ValueError(f"{name_a} has {len(a)} entries but {name_b} has {len(b)}")
