"""Torch geometry for the model: frame transforms, polyline resampling, piecewise Bezier basis.

Frames follow `envs.geometry`: ego frame x forward, y left, metres; yaw counter-clockwise.
A pose is (x_m, y_m, yaw_rad).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def wrap_angle(a: Tensor) -> Tensor:
    """Wrap to [-pi, pi)."""
    return torch.remainder(a + math.pi, 2.0 * math.pi) - math.pi


def transform_points(points: Tensor, pose: Tensor) -> Tensor:
    """Move points from a frame F into a frame G, given F's pose in G.

    points (B, ..., 2) in F; pose (B, 3) = (x, y, yaw) of F's origin in G -> (B, ..., 2) in G.
    """
    b = points.shape[0]
    view = (b,) + (1,) * (points.dim() - 2)
    c = torch.cos(pose[:, 2]).view(view)
    s = torch.sin(pose[:, 2]).view(view)
    x, y = points[..., 0], points[..., 1]
    gx = c * x - s * y + pose[:, 0].view(view)
    gy = s * x + c * y + pose[:, 1].view(view)
    return torch.stack([gx, gy], dim=-1)


def rotate_vectors(vectors: Tensor, yaw: Tensor) -> Tensor:
    """Rotate free vectors (B, ..., 2) by yaw (B,)."""
    b = vectors.shape[0]
    view = (b,) + (1,) * (vectors.dim() - 2)
    c = torch.cos(yaw).view(view)
    s = torch.sin(yaw).view(view)
    x, y = vectors[..., 0], vectors[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], dim=-1)


def local_to_frame(points: Tensor, xy: Tensor, yaw: Tensor) -> Tensor:
    """Points in each object's own frame -> the common frame.

    points (..., T, 2) object frame; xy (..., 2), yaw (...) object pose -> (..., T, 2).
    """
    c, s = torch.cos(yaw)[..., None], torch.sin(yaw)[..., None]
    x, y = points[..., 0], points[..., 1]
    return torch.stack([c * x - s * y + xy[..., None, 0], s * x + c * y + xy[..., None, 1]], dim=-1)


def frame_to_local(points: Tensor, xy: Tensor, yaw: Tensor) -> Tensor:
    """Inverse of `local_to_frame`: (..., T, 2) common frame -> each object's frame."""
    c, s = torch.cos(yaw)[..., None], torch.sin(yaw)[..., None]
    dx, dy = points[..., 0] - xy[..., None, 0], points[..., 1] - xy[..., None, 1]
    return torch.stack([c * dx + s * dy, -s * dx + c * dy], dim=-1)


def resample_polyline(points: Tensor, mask: Tensor | None, num: int) -> Tensor:
    """Resample polylines uniformly by arclength.

    points (..., P, 2) metres; mask (..., P) bool valid points (a prefix or any subset; invalid
    points are skipped) -> (..., num, 2). A polyline with < 2 valid points repeats its first point.
    """
    shape = points.shape[:-2]
    p = points.shape[-2]
    pts = points.reshape(-1, p, 2)
    if mask is None:
        m = torch.ones(pts.shape[:2], dtype=torch.bool, device=points.device)
    else:
        m = mask.reshape(-1, p)
    # Skip invalid points by giving their segments zero length: carry the last valid point.
    idx = torch.arange(p, device=points.device).expand_as(m)
    last_valid = torch.where(m, idx, torch.zeros_like(idx)).cummax(dim=1).values
    first_valid = torch.where(m, idx, torch.full_like(idx, p - 1)).min(dim=1).values
    last_valid = torch.maximum(last_valid, first_valid[:, None])
    carried = torch.gather(pts, 1, last_valid[..., None].expand(-1, -1, 2))
    seg = (carried[:, 1:] - carried[:, :-1]).norm(dim=-1)
    s = torch.cat([torch.zeros_like(seg[:, :1]), seg.cumsum(dim=1)], dim=1)  # (N, P)
    total = s[:, -1:]
    target = torch.linspace(0.0, 1.0, num, device=points.device, dtype=points.dtype)[None] * total  # (N, num)
    j = torch.searchsorted(s.contiguous(), target.contiguous(), right=True).clamp(1, p - 1)
    s0, s1 = torch.gather(s, 1, j - 1), torch.gather(s, 1, j)
    p0 = torch.gather(carried, 1, (j - 1)[..., None].expand(-1, -1, 2))
    p1 = torch.gather(carried, 1, j[..., None].expand(-1, -1, 2))
    w = ((target - s0) / (s1 - s0).clamp_min(1e-9)).clamp(0.0, 1.0)[..., None]
    out = p0 + w * (p1 - p0)
    return out.reshape(*shape, num, 2)


def piecewise_bezier_basis(pieces: int, degree: int, num_samples: int, max_ctrl: int) -> Tensor:
    """Sampling matrix of a C0 piecewise Bezier curve: (num_samples, max_ctrl).

    The curve has `pieces` pieces of `degree`, sharing end points: pieces * degree + 1 control
    points (the rest of the `max_ctrl` columns are zero). Samples are uniform in the global
    parameter u in [0, 1]; piece k covers u in [k / pieces, (k + 1) / pieces] and is evaluated
    with the Bernstein polynomials b_{i,n}(t) = C(n, i) t^i (1 - t)^(n - i).
    """
    n_ctrl = pieces * degree + 1
    if n_ctrl > max_ctrl:
        raise ValueError("max_ctrl too small")
    basis = torch.zeros(num_samples, max_ctrl, dtype=torch.float64)
    for s in range(num_samples):
        u = s / max(num_samples - 1, 1)
        k = min(int(u * pieces), pieces - 1)
        t = u * pieces - k
        for i in range(degree + 1):
            basis[s, k * degree + i] += math.comb(degree, i) * t**i * (1.0 - t) ** (degree - i)
    return basis.float()


def trajectory_headings(traj: Tensor, origin: Tensor | None = None, min_step_m: float = 0.2) -> tuple[Tensor, Tensor]:
    """Heading of each step of a trajectory from consecutive displacements.

    traj (..., T, 2); origin (..., 2) the position before the first step (default zeros).
    Returns yaw (..., T) and valid (..., T) bool (displacement >= min_step_m). Invalid headings
    carry the previous valid one (0 before any).
    """
    if origin is None:
        origin = torch.zeros_like(traj[..., 0, :])
    prev = torch.cat([origin[..., None, :], traj[..., :-1, :]], dim=-2)
    d = traj - prev
    valid = d.norm(dim=-1) >= min_step_m
    yaw = torch.atan2(d[..., 1], d[..., 0])
    yaw = torch.where(valid, yaw, torch.zeros_like(yaw))
    # carry forward the last valid heading
    t = traj.shape[-2]
    idx = torch.arange(t, device=traj.device).expand(valid.shape)
    last = torch.where(valid, idx, torch.full_like(idx, -1)).cummax(dim=-1).values
    gathered = torch.gather(yaw, -1, last.clamp_min(0))
    yaw = torch.where(last >= 0, gathered, torch.zeros_like(yaw))
    return yaw, valid


def point_to_polyline_distance(points: Tensor, lines: Tensor, line_valid: Tensor) -> tuple[Tensor, Tensor]:
    """Distance from points to the nearest segment of a set of polylines.

    points (B, N, 2), lines (B, L, V, 2), line_valid (B, L) bool ->
    (distance (B, N), direction (B, N, 2) unit vector of the nearest segment); inf if no line.
    """
    # keep only as many line slots as the fullest batch element has valid lines
    n_keep = max(int(line_valid.sum(1).max()), 1) if line_valid.numel() else 1
    order = torch.argsort((~line_valid).to(torch.int8), dim=1, stable=True)[:, :n_keep]
    lines = torch.gather(lines, 1, order[:, :, None, None].expand(-1, -1, lines.shape[2], 2))
    line_valid = torch.gather(line_valid, 1, order)
    a, bb = lines[:, :, :-1], lines[:, :, 1:]  # (B, L, V-1, 2)
    seg = bb - a
    seg_len2 = (seg**2).sum(-1).clamp_min(1e-9)
    pt = points[:, :, None, None]  # (B, N, 1, 1, 2)
    tt = (((pt - a[:, None]) * seg[:, None]).sum(-1) / seg_len2[:, None]).clamp(0.0, 1.0)
    proj = a[:, None] + tt[..., None] * seg[:, None]
    d = (pt - proj).norm(dim=-1)  # (B, N, L, V-1)
    real_seg = (seg_len2 > 1e-8) & line_valid[..., None]
    d = d.masked_fill(~real_seg[:, None], float("inf"))
    flat = d.flatten(2)
    dist, j = flat.min(-1)
    dirs = (seg / seg_len2.sqrt()[..., None]).flatten(1, 2)  # (B, L*(V-1), 2)
    direction = torch.gather(dirs, 1, j[..., None].expand(-1, -1, 2))
    return dist, direction


def curve_point_tangents(curves: Tensor) -> tuple[Tensor, Tensor]:
    """Sampled curves (B, No, S, 2) -> their points (B, No*S, 2) and the unit direction of the curve at
    each (B, No*S, 2): the segment that leaves it, the last point's the last segment's."""
    b, no, s, _ = curves.shape
    tangent = torch.diff(curves, dim=2)
    tangent = torch.cat([tangent, tangent[:, :, -1:]], 2)
    tangent = tangent / tangent.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return curves.reshape(b, no * s, 2), tangent.reshape(b, no * s, 2)


def nearest_curve_point_offsets(query: Tensor, points: Tensor, tangents: Tensor, dist: Tensor
                                ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """For each query point (B, N, 2), its nearest curve point by `dist` (B, N, M: distances to `points`
    (B, M, 2), inf where a point may not be taken) -> (distance (B, N), that point's direction
    (B, N, 2) from `tangents`, the query's offset across it (B, N; positive: left of the curve) and
    along it (B, N))."""
    nearest_d, idx = dist.min(-1)
    at = idx[..., None].expand(-1, -1, 2)
    direction = torch.gather(tangents, 1, at)
    rel = query - torch.gather(points, 1, at)
    across = direction[..., 0] * rel[..., 1] - direction[..., 1] * rel[..., 0]
    along = (direction * rel).sum(-1)
    return nearest_d, direction, across, along
