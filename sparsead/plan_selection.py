"""Choosing the executed plan among a command's modes: the learned score, or the learned score after a
collision-aware rescore against the model's own perception and motion prediction.

The rescore follows SparseDrive's hierarchical planning selection (Sun et al. 2024, `use_rescore`): a
plan mode whose box overlaps, at any planned step, the box of a confident decoded agent moved along
its most likely predicted mode loses its score, unless every mode does. It reads only what SparseAD
itself outputs (boxes, scores, predicted trajectories) and the ego's footprint, never ground truth.
Our choices where SparseDrive's differ, each named in `RescoreConfig`:
- boxes overlap by the harness's own separating-axis test on oriented rectangles, touching
  counting (`envs.geometry.boxes_overlap`, the closed-loop collision test; SparseDrive: a corner of
  one inside the other, which misses a cross-shaped overlap);
- no 0.5 m forward offset of the ego box (SparseDrive's ego origin is the rear axle, ours the centre);
- when every mode collides, the mode whose first collision comes latest is taken (ties by learned
  score), where SparseDrive keeps the learned choice.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from envs.geometry import boxes_overlap_near
from sparsead.geometry import trajectory_headings
from sparsead.layers import gather_rows
from sparsead.motion_planner import most_likely_trajectories

PLAN_SELECTIONS = ("learned", "collision-aware")


@dataclass(frozen=True)
class RescoreConfig:
    agent_score_threshold: float = 0.5  # decoded agents at or above this confidence count (SparseDrive 0.5)
    ego_dim_scale: float = 1.1  # the ego box is scaled by this (SparseDrive 1.1)
    static_displacement_m: float = 0.5  # an agent moving less over the horizon keeps its box heading
    collision_penalty: float = 999.0  # subtracted from a colliding mode's logit (SparseDrive -999)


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

    # inference only (no gradient): the harness's numpy test, so a plan collides as the metric says
    hit = boxes_overlap_near(ego[:, :, None].cpu().double().numpy(), agents[:, None].cpu().double().numpy())  # (B, K, N, P)
    return (torch.from_numpy(hit).to(plans.device) & agent_valid[:, None, :, None]).any(2)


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
    futures = most_likely_trajectories(out.instance_trajs, out.instance_mode_logits)  # (B, N, T, 2)
    valid = (gather_rows(det.scores, index) >= config.agent_score_threshold) & ~gather_rows(det.padding, index)
    collisions = plan_collisions(out.command_plans, ego_size, gather_rows(det.boxes, index), futures, valid, config)
    ar = torch.arange(index.shape[0], device=index.device)
    logits = out.plan_logits[ar, out.command]  # (B, Kp) the learned scores of the command's modes
    rescored = collision_aware_scores(logits, collisions, config)
    mode = rescored.argmax(-1)
    plan = out.command_plans[ar, mode]
    return plan, mode, rescored
