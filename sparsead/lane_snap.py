"""Plan anchors moved onto SparseAD's own decoded centerlines before the plan head's offsets are added.

The plan head regresses each mode as fixed anchor + offset. Fixed anchors know nothing of the road,
so a lane's curvature and the ego's place across its lane are left to the offsets, which follow them
only in part: driving the highway-env roundabout, the executed plan's 3 s waypoint lay more than 1 m
from every decoded centerline in 16 of 40 frames, while the decoded map lay within 0.1 m of the true
one. With the snap the anchor
waypoints are first moved across the nearest decoded centerline that runs their way, so the offsets
only have to learn what departs from the lane: a lane change, a stop, a swerve. The waypoints keep
their place along the lane (the speed profile is the anchor's).

Not in SparseAD or SparseDrive: our addition (config `plan_lane_snap`), in the spirit of planners
whose modes follow reference lines (PLUTO, Cheng et al. 2024). It reads only the decoded map, never the
observed one, has no parameters and is differentiable in the offsets (not in the map: detached).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from envs.scene import MapElementType
from sparsead.geometry import curve_point_tangents, nearest_curve_point_offsets


@dataclass(frozen=True)
class LaneSnapConfig:
    reach_m: float = 2.5  # a waypoint farther than this from every running-its-way centerline stays put
    min_cos: float = 0.5  # the centerline's direction within 60 degrees of the anchor's own
    full_snap_m: float = 10.0  # the snap grows linearly along the anchor's path, full from here on
    beyond_end_m: float = 20.0  # past a centerline's last point its tangent line is followed this far


def snap_waypoints(
    waypoints: Tensor,  # (Q, P, 2) anchors, ego frame, t = dt .. P dt
    map_points: Tensor,  # (B, No, S, 2) decoded curve points, ego frame
    map_labels: Tensor,  # (B, No) long MapElementType
    map_usable: Tensor,  # (B, No) bool
    config: LaneSnapConfig,
) -> Tensor:
    """(B, Q, P, 2): each waypoint moved onto the tangent line at its nearest usable decoded centerline
    point whose direction agrees with the anchor's (within `min_cos`), where it lies within `reach_m`
    across that line, by a weight that rises from 0 at the ego to 1 at `full_snap_m` of the anchor's
    path length; a waypoint with no such point, or on a path that has not moved, stays."""
    b, no, s, _ = map_points.shape
    q, p, _ = waypoints.shape
    out = waypoints[None].expand(b, q, p, 2)
    if no * s == 0:
        return out
    path = torch.cat([waypoints.new_zeros(q, 1, 2), waypoints], 1)  # (Q, P+1, 2) from the ego's origin
    step = torch.diff(path, dim=1)  # (Q, P, 2)
    arclength = step.norm(dim=-1).cumsum(-1)  # (Q, P)
    heading = step / step.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    weight = (arclength / config.full_snap_m).clamp(0.0, 1.0)  # (Q, P)

    points, tangent = curve_point_tangents(map_points)  # (B, No*S, 2) each
    lines = (map_usable & (map_labels == int(MapElementType.CENTERLINE)))[:, :, None].expand(b, no, s).reshape(b, 1, no * s)

    query = waypoints.reshape(1, q * p, 2).expand(b, -1, -1)  # (B, Q*P, 2)
    agrees = torch.einsum("nd,bmd->bnm", heading.reshape(q * p, 2), tangent) >= config.min_cos  # (B, Q*P, No*S)
    dist = torch.cdist(query, points).masked_fill(~(lines & agrees), float("inf"))
    nearest_d, t, across, _ = nearest_curve_point_offsets(query, points, tangent, dist)  # across (B, Q*P): + left
    normal = torch.stack([-t[..., 1], t[..., 0]], -1)
    # across the line, not to its nearest point: past a decoded line's end (the perception range) the
    # waypoint still follows the end's tangent, as far as `beyond_end_m`
    found = ((across.abs() <= config.reach_m) & (nearest_d <= config.reach_m + config.beyond_end_m)).to(waypoints.dtype)
    shift = -(across * found * weight.reshape(1, q * p))[..., None] * normal
    return out + shift.view(b, q, p, 2)
