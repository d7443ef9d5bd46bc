"""Choosing the executed plan among a command's modes: the learned score, or the learned score after a
collision-aware rescore against the model's own perception and motion prediction, optionally followed
by a lane-keeping cost against the model's own decoded map (`lane-aware`).

The rescore follows SparseDrive's hierarchical planning selection (Sun et al. 2024, `use_rescore`): a
plan mode whose box overlaps, at any planned step, the box of a confident decoded agent moved along
its most likely predicted mode loses its score, unless every mode does. It reads only what SparseAD
itself outputs (boxes, scores, predicted trajectories) and the ego's footprint, never ground truth.
Our choices where SparseDrive's differ, each named in `RescoreConfig`:
- boxes overlap by the harness's own separating-axis test on oriented rectangles, touching
  counting (`envs.geometry.boxes_overlap`, the closed-loop collision test; SparseDrive: a corner of
  one inside the other, which misses a cross-shaped overlap);
- no 0.5 m forward offset of the ego box (SparseDrive's ego origin is the rear axle, ours the centre);
- when every mode collides, the mode whose first collision comes latest is taken, where SparseDrive
  keeps the learned choice; among equally late ones, the shortest path (`all_collide_tie_break`
  "shortest-path", the default: the mode that brakes most, closing in least on what it would strike)
  or the learned score ("learned");
- and then that mode is executed only up to its last waypoint before the collision, where it holds
  (`stop_before_unavoidable_collision`): SparseAD's modes at low speed all creep on (none stands
  still), and a creeping mode runs into a stopped car it predicts;
- optionally (`low_ttc_penalty`, off by default), a mode that would bring the ego within the closed-loop
  TTC bound of a predicted agent at one of its planned steps loses that much of its logit: PDM-Closed's
  TTC term (Dauner et al. 2023), scored on SparseAD's own predictions (`plan_low_ttc`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from envs.geometry import boxes_overlap_near
from envs.scene import MapElementType
from sparsead.geometry import point_to_polyline_distance, trajectory_headings
from sparsead.layers import gather_rows
from sparsead.motion_planner import most_likely_trajectories

PLAN_SELECTIONS = ("learned", "collision-aware", "lane-aware")
# The closed-loop TTC metric's conventions (nuPlan's; `eval.metrics.closed_loop.common`, a layer above)
STOPPED_SPEED_MPS = 0.05
REAR_AXLE_BACK_FRACTION = 0.25
BEHIND_MIN_ANGLE_RAD = float(np.deg2rad(150.0))
ALL_COLLIDE_TIE_BREAKS = ("shortest-path", "learned")


@dataclass(frozen=True)
class RescoreConfig:
    agent_score_threshold: float = 0.5  # decoded agents at or above this confidence count (SparseDrive 0.5)
    ego_dim_scale: float = 1.1  # the ego box is scaled by this (SparseDrive 1.1)
    static_displacement_m: float = 0.5  # an agent moving less over the horizon keeps its box heading
    collision_penalty: float = 999.0  # subtracted from a colliding mode's logit (SparseDrive -999)
    # When every mode collides, which of the equally late-colliding modes is taken: "shortest-path" (its
    # path to the last waypoint, m) or "learned" (the learned score). Chosen on validation seeds (README).
    all_collide_tie_break: str = "shortest-path"
    # When every mode collides, execute the chosen mode only up to its last waypoint before its first
    # collision and hold there (a plan ending at rest: the tracker stops by its end, braking no harder
    # than that needs; at once where the first step collides). Not in SparseDrive: our addition, chosen
    # on validation seeds (README).
    stop_before_unavoidable_collision: bool = True
    # Decide first whether to move at all: go when the modes that go (their 3 s waypoint beyond
    # `stay_within_m` of the ego) hold more than `min_go_share` of the probability (softmax of the rescored
    # logits), else stay; then take the best-scored mode of that group. The argmax alone lets one standing
    # mode outvote go modes that share out more probability between them (they are speed bins). Not where
    # every mode collides. Not in SparseDrive: our addition, measured on validation seeds (README).
    stop_or_go_by_mass: bool = False
    stay_within_m: float = 2.0
    min_go_share: float = 0.5
    # Subtracted from the logit of a mode with a low time to collision (`plan_low_ttc`) where not every
    # mode collides; 0 turns the test off. Not in SparseDrive: our addition, measured on validation seeds
    # (README). `ttc_bound_s` and `ttc_step_s` as the closed-loop metric's (METRICS.md).
    low_ttc_penalty: float = 0.0
    ttc_bound_s: float = 0.95
    ttc_step_s: float = 0.1

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_go_share < 1.0:
            raise ValueError(f"min_go_share must lie in [0, 1), got {self.min_go_share}")
        if not self.low_ttc_penalty >= 0.0:
            raise ValueError(f"low_ttc_penalty must be >= 0, got {self.low_ttc_penalty}")
        if self.all_collide_tie_break not in ALL_COLLIDE_TIE_BREAKS:
            raise ValueError(f"all_collide_tie_break must be one of {ALL_COLLIDE_TIE_BREAKS}, "
                             f"got {self.all_collide_tie_break!r}")


@dataclass(frozen=True)
class LaneAwareConfig:
    """`lane-aware` selection: after the collision-aware rescore, a mode's logit loses
    - `lane_weight_per_m` times its lane departure: along its path (not its timed waypoints, so the
      cost does not depend on the mode's speed), at every `path_spacing_m` up to `path_horizon_m`
      (a path shorter than that goes on along its last direction), the mean of how far each point lies
      beyond `lane_tolerance_m` from the nearest decoded centerline (SparseAD's own map head, score at
      or above `centerline_score_threshold`; never the observed map). The horizon stays inside the
      51.2 m perception range, where the decoded lines end.
    Not in SparseAD or SparseDrive: our addition, tuned on validation seeds only."""

    centerline_score_threshold: float = 0.5
    lane_tolerance_m: float = 0.5  # a car 1.8 m wide on a 3.2 m SUMO lane has 0.7 m either side of the centre
    lane_weight_per_m: float = 5.0  # logit per metre of mean departure: 0.2 m costs a factor e in probability
    path_spacing_m: float = 5.0
    path_horizon_m: float = 40.0

    def path_arclengths_m(self) -> Tensor:
        """(S,) where along each mode's path the departure is measured, m."""
        return torch.arange(1, int(self.path_horizon_m / self.path_spacing_m) + 1, dtype=torch.float64) * self.path_spacing_m


def path_from_ego(plans: Tensor) -> Tensor:
    """(..., P, 2) waypoints in the ego frame -> (..., P+1, 2): the path, starting at the ego (the origin)."""
    return torch.cat([plans.new_zeros(plans.shape[:-2] + (1, 2)), plans], -2)


def first_collision_steps(collisions: Tensor) -> Tensor:
    """(..., P) bool collisions per step -> (...) the first colliding step; P where none collides."""
    p = collisions.shape[-1]
    steps = torch.arange(p, device=collisions.device).expand_as(collisions)
    return torch.where(collisions, steps, torch.full_like(steps, p)).min(-1).values


def path_points_at(plans: Tensor, arclengths_m: Tensor, min_segment_m: float = 0.05) -> Tensor:
    """Points along each plan's path (the ego origin, then its waypoints) at the given arclengths.

    plans (B, K, P, 2) ego frame; arclengths_m (S,) -> (B, K, S, 2). Past the path's end the path goes
    on along its last segment of at least `min_segment_m` (the ego's heading, +x, if it has none)."""
    b, k, p, _ = plans.shape
    path = path_from_ego(plans)  # (B, K, P+1, 2)
    seg = path[:, :, 1:] - path[:, :, :-1]  # (B, K, P, 2)
    seg_len = seg.norm(dim=-1)
    s = torch.cat([seg_len.new_zeros(b, k, 1), seg_len.cumsum(-1)], -1)  # (B, K, P+1)
    target = arclengths_m.to(plans)[None, None].expand(b, k, -1).contiguous()  # (B, K, S)
    j = torch.searchsorted(s.contiguous(), target, right=True).clamp(1, p)
    s0, s1 = s.gather(-1, j - 1), s.gather(-1, j)
    p0 = path.gather(2, (j - 1)[..., None].expand(-1, -1, -1, 2))
    p1 = path.gather(2, j[..., None].expand(-1, -1, -1, 2))
    inside = p0 + ((target - s0) / (s1 - s0).clamp_min(1e-9)).clamp(0.0, 1.0)[..., None] * (p1 - p0)
    steps = torch.arange(p, device=plans.device).expand(b, k, p)
    last = torch.where(seg_len >= min_segment_m, steps, torch.full_like(steps, -1)).max(-1).values  # (B, K)
    direction = seg.gather(2, last.clamp_min(0)[..., None, None].expand(-1, -1, 1, 2))[:, :, 0]
    direction = direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    direction = torch.where((last >= 0)[..., None], direction, torch.tensor([1.0, 0.0]).to(plans))
    beyond = path[:, :, -1:] + direction[:, :, None] * (target - s[..., -1:])[..., None]
    return torch.where((target > s[..., -1:])[..., None], beyond, inside)


def lane_departures(
    points: Tensor,  # (B, K, S, 2) points of each mode, ego frame
    centerlines: Tensor,  # (B, M, V, 2) decoded centerline points, ego frame
    centerline_valid: Tensor,  # (B, M) bool
    tolerance_m: float,
) -> Tensor:
    """(B, K) mean over each mode's S points of max(0, distance to the nearest valid centerline -
    tolerance), metres; 0 for a batch element without a valid centerline."""
    b, k, n, _ = points.shape
    dist, _ = point_to_polyline_distance(points.reshape(b, k * n, 2), centerlines, centerline_valid)
    excess = (dist - tolerance_m).clamp_min(0.0).view(b, k, n)
    has_line = centerline_valid.any(-1)[:, None, None]
    return torch.where(has_line, excess, torch.zeros_like(excess)).mean(-1)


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
    if agent_boxes.shape[1] == 0:
        return torch.zeros(b, k, p, dtype=torch.bool, device=plans.device)
    ego, agents = _planned_boxes(plans, ego_size, agent_boxes, agent_futures, config)

    # inference only (no gradient): the harness's numpy test, so a plan collides as the metric says
    hit = boxes_overlap_near(ego[:, :, None].cpu().double().numpy(), agents[:, None].cpu().double().numpy())  # (B, K, N, P)
    return (torch.from_numpy(hit).to(plans.device) & agent_valid[:, None, :, None]).any(2)


def _planned_boxes(plans: Tensor, ego_size: Tensor, agent_boxes: Tensor, agent_futures: Tensor,
                   config: RescoreConfig) -> tuple[Tensor, Tensor]:
    """The ego's box at each planned step of each mode (B, K, P, 5), scaled by `ego_dim_scale`, its heading
    that of the step (0, the ego's heading now, until it moves), and each agent's (B, N, P, 5) at its predicted
    positions, heading its way (its box heading where it moves less than `static_displacement_m`)."""
    b, k, p, _ = plans.shape
    n = agent_boxes.shape[1]
    ego_yaw, _ = trajectory_headings(plans)  # (B, K, P)
    ego_dims = (ego_size * config.ego_dim_scale)[:, None, None, :].expand(b, k, p, 2)
    ego = torch.cat([plans, ego_yaw[..., None], ego_dims], -1)
    fut = agent_futures[:, :, :p]  # (B, N, P, 2)
    yaw, _ = trajectory_headings(fut, origin=agent_boxes[..., 0:2])
    moved = (fut[:, :, -1] - agent_boxes[..., 0:2]).norm(dim=-1) >= config.static_displacement_m
    yaw = torch.where(moved[..., None], yaw, agent_boxes[..., 2:3].expand(b, n, p))
    dims = agent_boxes[:, :, None, 3:5].expand(b, n, p, 2)
    return ego, torch.cat([fut, yaw[..., None], dims], -1)


def plan_low_ttc(
    plans: Tensor,  # (B, K, P, 2) ego plans, ego frame, t = dt .. P dt
    ego_size: Tensor,  # (B, 2) length_m, width_m
    agent_boxes: Tensor,  # (B, N, 7) x, y, yaw, length, width, vx, vy now, ego frame
    agent_futures: Tensor,  # (B, N, P', 2) the agents' predicted positions at the same times, P' >= P
    agent_valid: Tensor,  # (B, N) bool: agents that count
    plan_dt_s: float,
    config: RescoreConfig = RescoreConfig(),
) -> Tensor:
    """(B, K) bool: at some planned step of mode k, the time to collision with a counted agent is below
    `ttc_bound_s`, tested as the closed-loop metric tests it (METRICS.md, `eval.metrics.closed_loop.ttc`)
    on the plan instead of the log: the ego at its waypoint, moving at the velocity of the step that led
    there, and each agent at its predicted position, moving at its predicted step's velocity, both
    carried on at constant velocity to t = step, 2 step, ... below the bound; overlapping boxes at such
    a t are a low TTC. As in the metric, a step where the ego stands (0.05 m/s or less), an agent the
    ego box already overlaps there (a collision, `plan_collisions`) and an agent behind the ego
    (nuPlan's `is_agent_behind`: more than 150 degrees off the ego's heading, seen from its rear axle)
    do not count. The ego box is scaled by `ego_dim_scale`, as in `plan_collisions`."""
    b, k, p, _ = plans.shape
    if agent_boxes.shape[1] == 0:
        return torch.zeros(b, k, dtype=torch.bool, device=plans.device)
    ego_boxes, agents_at_steps = _planned_boxes(plans, ego_size, agent_boxes, agent_futures, config)
    ego, agents = ego_boxes.cpu().double().numpy(), agents_at_steps.cpu().double().numpy()  # (B, K, P, 5), (B, N, P, 5)
    fut = agents_at_steps[..., :2]  # (B, N, P, 2), as predicted
    ego_v = ((plans - torch.cat([plans.new_zeros(b, k, 1, 2), plans[:, :, :-1]], 2)) / plan_dt_s).cpu().double().numpy()
    agent_v = ((fut - torch.cat([agent_boxes[:, :, None, 0:2], fut[:, :, :-1]], 2)) / plan_dt_s).cpu().double().numpy()

    taus = config.ttc_step_s * np.arange(1, int(np.ceil(config.ttc_bound_s / config.ttc_step_s - 1e-9)))  # (S,) < bound
    ego_t = np.repeat(ego[..., None, :], len(taus), axis=-2)  # (B, K, P, S, 5)
    ego_t[..., :2] += ego_v[..., None, :] * taus[:, None]
    agents_t = np.repeat(agents[..., None, :], len(taus), axis=-2)  # (B, N, P, S, 5)
    agents_t[..., :2] += agent_v[..., None, :] * taus[:, None]
    hit = boxes_overlap_near(ego_t[:, :, None], agents_t[:, None]).any(-1)  # (B, K, N, P)

    now = boxes_overlap_near(ego[:, :, None], agents[:, None])  # (B, K, N, P): a collision, not a TTC
    back_m = REAR_AXLE_BACK_FRACTION * ego[..., 3]
    heading = np.stack([np.cos(ego[..., 2]), np.sin(ego[..., 2])], -1)  # (B, K, P, 2)
    ray = agents[:, None, :, :, :2] - (ego[..., :2] - back_m[..., None] * heading)[:, :, None]  # (B, K, N, P, 2)
    along = (ray * heading[:, :, None]).sum(-1)
    across = heading[:, :, None, :, 0] * ray[..., 1] - heading[:, :, None, :, 1] * ray[..., 0]
    behind = np.abs(np.arctan2(across, along)) > BEHIND_MIN_ANGLE_RAD
    moving = np.linalg.norm(ego_v, axis=-1) > STOPPED_SPEED_MPS  # (B, K, P)
    low = hit & ~now & ~behind & moving[:, :, None] & agent_valid.cpu().numpy()[:, None, :, None]
    return torch.from_numpy(low.any(-1).any(-1)).to(plans.device)


def path_lengths_m(plans: Tensor) -> Tensor:
    """(B, K) length of each plan's path from the ego (the origin) through its waypoints (B, K, P, 2), m."""
    path = path_from_ego(plans)
    return (path[:, :, 1:] - path[:, :, :-1]).norm(dim=-1).sum(-1)


def collision_aware_scores(plan_logits: Tensor, collisions: Tensor, config: RescoreConfig = RescoreConfig(),
                           plans: Tensor | None = None) -> Tensor:
    """Rescored logits (B, K) from the learned ones and `plan_collisions` (B, K, P).

    A colliding mode loses `collision_penalty`. Where every mode collides, each loses a multiple of
    the logits' spread that grows the sooner its first collision comes, so the argmax is the
    latest-colliding mode; among equally late ones, with `all_collide_tie_break` "shortest-path" the
    learned logits are replaced there by minus the path length of `plans` (B, K, P, 2), so the shortest
    path wins, else the learned choice does."""
    p = collisions.shape[-1]
    any_hit = collisions.any(-1)  # (B, K)
    first = first_collision_steps(collisions)  # (B, K); p: never
    all_hit = any_hit.all(-1, keepdim=True)
    tie_logits = plan_logits
    if config.all_collide_tie_break == "shortest-path":
        if plans is None:
            raise ValueError("the shortest-path tie break needs the plans")
        tie_logits = -path_lengths_m(plans).to(plan_logits.dtype)
    base = torch.where(all_hit, tie_logits, plan_logits)
    spread = (base.max(-1, keepdim=True).values - base.min(-1, keepdim=True).values) + 1.0
    soonness = (p - first).to(plan_logits.dtype) * spread
    penalty = torch.where(all_hit, soonness, any_hit.to(plan_logits.dtype) * config.collision_penalty)
    return base - penalty


def rescore_output(
    out, ego_size: Tensor, config: RescoreConfig = RescoreConfig(), lane_aware: LaneAwareConfig | None = None,
    plan_dt_s: float = 0.5,
) -> tuple[Tensor, Tensor, Tensor]:
    """Collision-aware choice on a `SparseADOutput`: (plan (B, P, 2), mode (B,), rescored logits (B, Kp)).

    Agents are the motion planner's instances (every confident detection, nearest first), each moved
    along its most likely predicted mode; ego_size (B, 2) length_m, width_m. With `lane_aware`, the
    rescored logits then lose each mode's lane-departure cost (`LaneAwareConfig`). `plan_dt_s`: the plan's
    step, s (for the low-TTC test's velocities)."""
    det, index = out.detections, out.motion_index
    futures = most_likely_trajectories(out.instance_trajs, out.instance_mode_logits)  # (B, N, T, 2)
    valid = (gather_rows(det.scores, index) >= config.agent_score_threshold) & ~gather_rows(det.padding, index)
    collisions = plan_collisions(out.command_plans, ego_size, gather_rows(det.boxes, index), futures, valid, config)
    ar = torch.arange(index.shape[0], device=index.device)
    logits = out.plan_logits[ar, out.command]  # (B, Kp) the learned scores of the command's modes
    rescored = collision_aware_scores(logits, collisions, config, out.command_plans)
    if config.low_ttc_penalty > 0.0:
        low = plan_low_ttc(out.command_plans, ego_size, gather_rows(det.boxes, index), futures, valid, plan_dt_s, config)
        some_mode_free = ~collisions.any(-1).all(-1, keepdim=True)  # where all collide, the latest does
        rescored = rescored - config.low_ttc_penalty * (low & some_mode_free).to(rescored.dtype)
    if lane_aware is not None:
        m = out.map
        centerline = (m.labels == int(MapElementType.CENTERLINE)) & ~m.padding
        valid = centerline & (m.scores >= lane_aware.centerline_score_threshold)
        along = path_points_at(out.command_plans, lane_aware.path_arclengths_m())
        departure = lane_departures(along, m.points, valid, lane_aware.lane_tolerance_m)
        rescored = rescored - lane_aware.lane_weight_per_m * departure
    mode = rescored.argmax(-1)
    if config.stop_or_go_by_mass:
        mode = stop_or_go_mode(rescored, out.command_plans, collisions.any(-1).all(-1), config.stay_within_m,
                               config.min_go_share)
    plan = out.command_plans[ar, mode]
    if config.stop_before_unavoidable_collision:
        plan = stop_before_collision(plan, collisions[ar, mode], collisions.any(-1).all(-1))
    return plan, mode, rescored


def stop_or_go_mode(logits: Tensor, plans: Tensor, all_collide: Tensor, stay_within_m: float,
                    min_go_share: float = 0.5) -> Tensor:
    """(B,) the mode: the best of the group, staying or going, that the probability mass decides
    (`RescoreConfig.stop_or_go_by_mass`). logits (B, K) rescored; plans (B, K, P, 2) ego frame;
    all_collide (B,) bool: there the argmax stands."""
    stays = plans[:, :, -1].norm(dim=-1) <= stay_within_m  # (B, K)
    go = (torch.softmax(logits, -1) * ~stays).sum(-1) > min_go_share  # (B,)
    group = torch.where(go[:, None], ~stays, stays)
    masked = torch.where(group, logits, torch.full_like(logits, -torch.inf))
    return torch.where(all_collide | ~group.any(-1), logits.argmax(-1), masked.argmax(-1))


def stop_before_collision(plan: Tensor, collisions: Tensor, stop: Tensor) -> Tensor:
    """plan (B, P, 2) ego frame; collisions (B, P) bool, its steps that collide; stop (B,) bool: where to
    stop. Where `stop`, every waypoint from the first colliding step on is replaced by the one before it
    (the ego, the origin, if the first step collides): the plan ends at rest short of the collision.
    Elsewhere, and where nothing collides, the plan is returned as it is."""
    b, p, _ = plan.shape
    steps = torch.arange(p, device=plan.device).expand(b, p)
    first = first_collision_steps(collisions)  # (B,); p: never
    path = path_from_ego(plan)  # (B, P+1, 2): index 0 the ego
    held = path.gather(1, torch.minimum(steps + 1, first[:, None])[..., None].expand(b, p, 2))
    return torch.where(stop[:, None, None], held, plan)
