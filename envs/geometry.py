"""Planar geometry shared by backends, controller and metrics.

Conventions: world frame is right-handed with x east, y north, yaw in radians counter-clockwise
from +x. The ego frame has x forward, y left, origin at the ego box centre. Boxes are
(x_m, y_m, yaw_rad, length_m, width_m) with (x, y) the box centre.
"""

from __future__ import annotations

import numpy as np

BOX_FIELDS = ("x_m", "y_m", "yaw_rad", "length_m", "width_m")


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def rotation(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


def world_to_ego(points_xy: np.ndarray, ego_xy: np.ndarray, ego_yaw_rad: float) -> np.ndarray:
    """(..., 2) world points -> ego frame (x forward, y left)."""
    c, s = np.cos(ego_yaw_rad), np.sin(ego_yaw_rad)
    d = np.asarray(points_xy, dtype=np.float64) - np.asarray(ego_xy, dtype=np.float64)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def ego_to_world(points_xy: np.ndarray, ego_xy: np.ndarray, ego_yaw_rad: float) -> np.ndarray:
    """(..., 2) ego-frame points -> world frame; inverse of `world_to_ego`."""
    c, s = np.cos(ego_yaw_rad), np.sin(ego_yaw_rad)
    p = np.asarray(points_xy, dtype=np.float64)
    return np.stack(
        [c * p[..., 0] - s * p[..., 1] + ego_xy[0], s * p[..., 0] + c * p[..., 1] + ego_xy[1]],
        axis=-1,
    )


def vectors_world_to_ego(vectors_xy: np.ndarray, ego_yaw_rad: float) -> np.ndarray:
    """Rotate (..., 2) free vectors (velocities) into the ego frame."""
    return world_to_ego(vectors_xy, np.zeros(2), ego_yaw_rad)


_CORNER_SIGNS_ALONG = np.array([1.0, -1.0, -1.0, 1.0])  # front-left, rear-left, rear-right, front-right
_CORNER_SIGNS_ACROSS = np.array([1.0, 1.0, -1.0, -1.0])


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(..., 5) boxes -> (..., 4, 2) corners: front-left, rear-left, rear-right, front-right."""
    boxes = np.asarray(boxes, dtype=np.float64)
    x, y, yaw = boxes[..., 0, None], boxes[..., 1, None], boxes[..., 2, None]
    c, s = np.cos(yaw), np.sin(yaw)
    along = (boxes[..., 3, None] / 2.0) * _CORNER_SIGNS_ALONG  # (..., 4): +-half length (signs are exact)
    across = (boxes[..., 4, None] / 2.0) * _CORNER_SIGNS_ACROSS
    return np.stack([c * along - s * across + x, s * along + c * across + y], axis=-1)


def boxes_overlap(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Separating-axis test for oriented boxes, broadcast over leading dims.

    (..., 5) x (..., 5) -> (...,) bool. Touching boxes (a shared edge or corner, zero-area
    intersection) count as overlapping: a contact is a collision.
    """
    ca = box_corners(boxes_a)
    cb = box_corners(boxes_b)
    ca, cb = np.broadcast_arrays(ca, cb)
    overlap = np.ones(ca.shape[:-2], dtype=bool)
    for corners in (ca, cb):
        # Two edge normals per box suffice: opposite edges are parallel.
        for i in range(2):
            edge = corners[..., i + 1, :] - corners[..., i, :]
            normal = np.stack([-edge[..., 1], edge[..., 0]], axis=-1)
            pa = np.einsum("...kd,...d->...k", ca, normal)
            pb = np.einsum("...kd,...d->...k", cb, normal)
            # Scale-aware tolerance so exactly touching boxes are not split by rounding.
            tol = 1e-9 * (np.abs(pa).max(-1) + np.abs(pb).max(-1) + 1.0)
            separated = (pa.max(-1) < pb.min(-1) - tol) | (pb.max(-1) < pa.min(-1) - tol)
            overlap &= ~separated
    return overlap


CIRCLE_SLACK_M = 1e-6  # beyond the box test's own touching tolerance (1e-9 of the coordinates' scale)


def boxes_overlap_near(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """`boxes_overlap`, broadcast the same way, run only on the pairs whose circumscribed circles meet (boxes
    whose circles are apart cannot overlap): the same answer at a fraction of the work when most pairs are
    far apart."""
    a, b = np.asarray(boxes_a, dtype=np.float64), np.asarray(boxes_b, dtype=np.float64)
    shape = np.broadcast_shapes(a.shape, b.shape)[:-1]
    radius_a = 0.5 * np.hypot(a[..., 3], a[..., 4])
    radius_b = 0.5 * np.hypot(b[..., 3], b[..., 4])
    near = np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1]) <= radius_a + radius_b + CIRCLE_SLACK_M
    hit = np.zeros(shape, dtype=bool)
    if near.any():
        hit[near] = boxes_overlap(np.broadcast_to(a, shape + (5,))[near], np.broadcast_to(b, shape + (5,))[near])
    return hit


def polyline_arclength(points_xy: np.ndarray) -> np.ndarray:
    """(K, 2) -> (K,) cumulative distance from the first point, metres."""
    if len(points_xy) == 0:
        return np.zeros(0)
    seg = np.linalg.norm(np.diff(points_xy, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_polyline(points_xy: np.ndarray, count: int) -> np.ndarray:
    """Resample a polyline to `count` points equally spaced in arclength."""
    s = polyline_arclength(points_xy)
    if len(points_xy) == 1 or s[-1] <= 0.0:
        return np.repeat(points_xy[:1], count, axis=0)
    target = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(target, s, points_xy[:, 0]), np.interp(target, s, points_xy[:, 1])], -1)


def resample_polylines(points_xy: np.ndarray, point_counts: np.ndarray, count: int) -> np.ndarray:
    """`resample_polyline` of many polylines at once, value for value (the same float operations in
    the same order as its `np.interp`): points_xy (E, K, 2), polyline e its first point_counts[e] >= 1
    points (the rest ignored) -> (E, count, 2), count >= 2."""
    e, k = points_xy.shape[:2]
    if count < 2:
        raise ValueError(f"resample_polylines needs count >= 2, got {count}")
    n = np.asarray(point_counts, dtype=np.int64)
    # Pad every polyline with its last point: zero-length segments leave its arclength as it was
    # (x + 0.0 == x), so the padded rows' cumulative sums equal the unpadded ones bit for bit.
    last = np.take_along_axis(points_xy, (n - 1)[:, None, None].repeat(2, axis=2), axis=1)  # (E, 1, 2)
    padded = np.where((np.arange(k)[None, :] < n[:, None])[..., None], points_xy, last)
    s = np.zeros((e, k))
    s[:, 1:] = np.cumsum(np.linalg.norm(np.diff(padded, axis=1), axis=2), axis=1)  # (E, K)
    total = s[:, -1]
    degenerate = (n == 1) | (total <= 0.0)  # one point, or no length: every sample is the first point
    out = np.repeat(padded[:, :1], count, axis=1)
    rows = np.flatnonzero(~degenerate)
    if len(rows) == 0:
        return out
    s, p, total = s[rows], padded[rows], total[rows]
    # np.linspace(0, total, count): arange * (total / (count - 1)), its last sample the total itself
    t = np.arange(count, dtype=np.float64)[None, :] * (total / (count - 1))[:, None]
    t[:, -1] = total
    # np.interp: the last knot at or below t; at it exactly, or at the last knot, its value; else
    # slope * (t - s[j]) + y[j]
    j = (s[:, None, :] <= t[:, :, None]).sum(axis=2) - 1  # (R, count): searchsorted(side="right") - 1
    j1 = np.minimum(j + 1, k - 1)
    sj, sj1 = np.take_along_axis(s, j, axis=1), np.take_along_axis(s, j1, axis=1)
    at_knot = (j == k - 1) | (sj == t)
    with np.errstate(divide="ignore", invalid="ignore"):
        for c in range(2):
            y = p[:, :, c]
            yj, yj1 = np.take_along_axis(y, j, axis=1), np.take_along_axis(y, j1, axis=1)
            slope = (yj1 - yj) / (sj1 - sj)
            out[rows, :, c] = np.where(at_knot, yj, slope * (t - sj) + yj)
    return out


def project_on_polyline(point_xy: np.ndarray, points_xy: np.ndarray) -> tuple[float, float, float]:
    """Closest point of a polyline to `point_xy`.

    Returns (arclength_m along the polyline, signed lateral offset_m (left positive),
    heading_rad of the segment).
    """
    a = points_xy[:-1]
    b = points_xy[1:]
    ab = b - a
    len2 = np.maximum((ab**2).sum(1), 1e-12)
    t = np.clip(((point_xy - a) * ab).sum(1) / len2, 0.0, 1.0)
    closest = a + t[:, None] * ab
    d2 = ((point_xy - closest) ** 2).sum(1)
    i = int(np.argmin(d2))
    s = polyline_arclength(points_xy)
    heading = float(np.arctan2(ab[i, 1], ab[i, 0]))
    rel = point_xy - a[i]
    lateral = float((ab[i, 0] * rel[1] - ab[i, 1] * rel[0]) / np.sqrt(len2[i]))
    return float(s[i] + t[i] * np.sqrt(len2[i])), lateral, heading
