"""Choosing the executed plan among a command's modes: the learned score, or the learned score after a
collision-aware rescore against the model's own perception and motion prediction.

The rescore follows SparseDrive's hierarchical planning selection (Sun et al. 2024, `use_rescore`): a
plan mode whose box overlaps, at any planned step, the box of a confident decoded agent moved along
its most likely predicted mode loses its score, unless every mode does. It reads only what SparseAD
itself outputs (boxes, scores, predicted trajectories) and the ego's footprint, never ground truth.
Our choices where SparseDrive's differ, each named in `RescoreConfig`:
- boxes overlap by the separating-axis test on oriented rectangles (SparseDrive: a corner of one
  inside the other, which misses a cross-shaped overlap);
- no 0.5 m forward offset of the ego box (SparseDrive's ego origin is the rear axle, ours the centre);
- when every mode collides, the mode whose first collision comes latest is taken (ties by learned
  score), where SparseDrive keeps the learned choice.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from sparsead.geometry import trajectory_headings

PLAN_SELECTIONS = ("learned", "collision-aware")


@dataclass(frozen=True)
class RescoreConfig:
    agent_score_threshold: float = 0.5  # decoded agents at or above this confidence count (SparseDrive 0.5)
    ego_dim_scale: float = 1.1  # the ego box is scaled by this (SparseDrive 1.1)
    static_displacement_m: float = 0.5  # an agent moving less over the horizon keeps its box heading
    collision_penalty: float = 999.0  # subtracted from a colliding mode's logit (SparseDrive -999)


def box_corners(boxes: Tensor) -> Tensor:
    """(..., 5) x_m, y_m, yaw_rad, length_m, width_m -> (..., 4, 2) corners, counter-clockwise."""
    c, s = torch.cos(boxes[..., 2]), torch.sin(boxes[..., 2])
    half_l, half_w = boxes[..., 3] / 2, boxes[..., 4] / 2
    sign_l = boxes.new_tensor([1.0, -1.0, -1.0, 1.0])
    sign_w = boxes.new_tensor([1.0, 1.0, -1.0, -1.0])
    dx = sign_l * half_l[..., None]  # (..., 4) along the heading
    dy = sign_w * half_w[..., None]  # (..., 4) across it
    x = boxes[..., 0:1] + dx * c[..., None] - dy * s[..., None]
    y = boxes[..., 1:2] + dx * s[..., None] + dy * c[..., None]
    return torch.stack([x, y], -1)


def oriented_boxes_overlap(a: Tensor, b: Tensor) -> Tensor:
    """Whether oriented rectangles overlap (touching counts), by the separating-axis test.

    a, b (..., 5) x_m, y_m, yaw_rad, length_m, width_m, broadcast against each other -> (...) bool.
    """
    a, b = torch.broadcast_tensors(a, b)
    ca, cb = box_corners(a), box_corners(b)  # (..., 4, 2)
    axes = []
    for yaw in (a[..., 2], b[..., 2]):  # two edge normals per box
        c, s = torch.cos(yaw), torch.sin(yaw)
        axes += [torch.stack([c, s], -1), torch.stack([-s, c], -1)]
    separated = torch.zeros(a.shape[:-1], dtype=torch.bool, device=a.device)
    for axis in axes:  # (..., 2)
        pa = (ca * axis[..., None, :]).sum(-1)  # (..., 4)
        pb = (cb * axis[..., None, :]).sum(-1)
        separated |= (pa.max(-1).values < pb.min(-1).values) | (pb.max(-1).values < pa.min(-1).values)
    return ~separated


def plan_collisions(
    plans: Tensor,  # (B, K, P, 2) ego plans, ego frame, t = dt .. P dt
    ego_size: Tensor,  # (B, 2) length_m, width_m
    agent_boxes: Tensor,  # (B, N, 7) x, y, yaw, length, width, vx, vy now, ego frame
    agent_futures: Tensor,  # (B, N, P', 2) the agents' predicted positions at the same times, P' >= P
    agent_valid: Tensor,  # (B, N) bool: agents that count
    config: RescoreConfig = RescoreConfig(),
) -> Tensor:
    """(B, K, P) bool: plan mode k's ego box overlaps some counted agent's box at step p."""
    b, k, p, _ = plans.shape
    n = agent_boxes.shape[1]
    if n == 0:
        return torch.zeros(b, k, p, dtype=torch.bool, device=plans.device)
    ego_yaw, _ = trajectory_headings(plans)  # (B, K, P): 0 (the ego's heading now) until it moves
    ego_dims = (ego_size * config.ego_dim_scale)[:, None, None, :].expand(b, k, p, 2)
    ego = torch.cat([plans, ego_yaw[..., None], ego_dims], -1)  # (B, K, P, 5)

    fut = agent_futures[:, :, :p]  # (B, N, P, 2)
    yaw, _ = trajectory_headings(fut, origin=agent_boxes[..., 0:2])
    moved = (fut[:, :, -1] - agent_boxes[..., 0:2]).norm(dim=-1) >= config.static_displacement_m
    yaw = torch.where(moved[..., None], yaw, agent_boxes[..., 2:3].expand(b, n, p))
    dims = agent_boxes[:, :, None, 3:5].expand(b, n, p, 2)
    agents = torch.cat([fut, yaw[..., None], dims], -1)  # (B, N, P, 5)

    hit = oriented_boxes_overlap(ego[:, :, None], agents[:, None])  # (B, K, N, P)
    return (hit & agent_valid[:, None, :, None]).any(2)


def collision_aware_scores(plan_logits: Tensor, collisions: Tensor, config: RescoreConfig = RescoreConfig()) -> Tensor:
    """Rescored logits (B, K) from the learned ones and `plan_collisions` (B, K, P).

    A colliding mode loses `collision_penalty`. Where every mode collides, each loses a multiple of
    the logits' spread that grows the sooner its first collision comes, so the argmax is the
    latest-colliding mode and, among equally late ones, the learned choice."""
    b, k, p = collisions.shape
    any_hit = collisions.any(-1)  # (B, K)
    steps = torch.arange(p, device=collisions.device).expand_as(collisions)
    first = torch.where(collisions, steps, torch.full_like(steps, p)).min(-1).values  # (B, K); p: never
    all_hit = any_hit.all(-1, keepdim=True)
    spread = (plan_logits.max(-1, keepdim=True).values - plan_logits.min(-1, keepdim=True).values) + 1.0
    soonness = (p - first).to(plan_logits.dtype) * spread
    penalty = torch.where(all_hit, soonness, any_hit.to(plan_logits.dtype) * config.collision_penalty)
    return plan_logits - penalty


def rescore_output(out, ego_size: Tensor, config: RescoreConfig = RescoreConfig()) -> tuple[Tensor, Tensor, Tensor]:
    """Collision-aware choice on a `SparseADOutput`: (plan (B, P, 2), mode (B,), rescored logits (B, Kp)).

    Agents are the motion planner's instances (every confident detection, nearest first), each moved
    along its most likely predicted mode; ego_size (B, 2) length_m, width_m."""
    det, index = out.detections, out.motion_index
    boxes = torch.gather(det.boxes, 1, index[..., None].expand(-1, -1, det.boxes.shape[-1]))
    scores = torch.gather(det.scores, 1, index)
    padding = torch.gather(det.padding, 1, index)
    best = out.instance_mode_logits.argmax(-1)  # (B, N)
    t = out.instance_trajs.shape[-2]
    futures = torch.gather(out.instance_trajs, 2, best[..., None, None, None].expand(-1, -1, 1, t, 2)).squeeze(2)
    valid = (scores >= config.agent_score_threshold) & ~padding
    collisions = plan_collisions(out.command_plans, ego_size, boxes, futures, valid, config)
    logits = torch.log(out.command_plan_scores.clamp_min(1e-12))  # the learned logits up to a constant
    rescored = collision_aware_scores(logits, collisions, config)
    mode = rescored.argmax(-1)
    plan = out.command_plans[torch.arange(mode.shape[0], device=mode.device), mode]
    return plan, mode, rescored
