"""SparseAD losses: detection, map, motion, planning, EAR, kinematics and VAD-style constraints.

Every loss is a function with its shapes in comments; `SparseADLoss` matches predictions to the
targets (Hungarian, scipy) and combines the weighted terms from the config into a dict.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment
from torch import Tensor, nn

from envs.scene import MapElementType
from sparsead.config import SparseADConfig
from sparsead.geometry import frame_to_local, point_to_polyline_distance, trajectory_headings, wrap_angle

if TYPE_CHECKING:
    from sparsead.model import SparseADOutput
    from sparsead.targets import SparseADTargets

EAR_LEFT, EAR_RIGHT, EAR_NONE = 0, 1, 2  # lateral classes
EAR_FRONT, EAR_BACK = 0, 1  # longitudinal classes (EAR_NONE = 2)
IGNORE = -1
_INF = 1e8

MapMatches = list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # (pred idx, gt idx, reversed?)
Matches = list[tuple[np.ndarray, np.ndarray]]  # per batch element: (pred idx, gt idx)


# ---------------------------------------------------------------------------------------------
# generic pieces
# ---------------------------------------------------------------------------------------------
def sigmoid_focal_loss(logits: Tensor, targets: Tensor, alpha: float, gamma: float) -> Tensor:
    """Element-wise sigmoid focal loss; logits, targets (...) -> (...)."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    a_t = alpha * targets + (1 - alpha) * (1 - targets)
    return a_t * (1 - p_t) ** gamma * ce


def softmax_focal_loss(logits: Tensor, labels: Tensor, alpha: float, gamma: float) -> Tensor:
    """Multi-class focal loss -alpha (1 - p_c)^gamma log p_c (the paper's L_EAR summand).

    logits (N, C), labels (N,) long with IGNORE entries -> scalar sum over the valid ones.
    """
    valid = labels != IGNORE
    if not bool(valid.any()):
        return logits.sum() * 0.0
    logp = torch.log_softmax(logits[valid], -1).gather(1, labels[valid, None]).squeeze(1)
    return (-alpha * (1 - logp.exp()) ** gamma * logp).sum()


def focal_class_cost(logits: Tensor, gt_classes: Tensor, alpha: float, gamma: float) -> Tensor:
    """DETR-style matching cost from focal terms: logits (B, Q, C), gt_classes (B, G) long -> (B, Q, G)."""
    p = torch.sigmoid(logits.detach())
    pos = alpha * (1 - p) ** gamma * -torch.log(p + 1e-8)
    neg = (1 - alpha) * p**gamma * -torch.log(1 - p + 1e-8)
    return torch.gather(pos - neg, 2, gt_classes[:, None, :].expand(-1, p.shape[1], -1))


def winner_takes_all(pred: Tensor, gt: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """pred (N, K, T, 2), gt (N, T, 2), valid (N, T) bool -> (winner (N,) long, ade (N, K))."""
    v = valid[:, None].to(pred.dtype)
    d = (pred - gt[:, None]).norm(dim=-1)  # (N, K, T)
    ade = (d * v).sum(-1) / v.sum(-1).clamp_min(1.0)
    return ade.argmin(dim=1), ade


def multimodal_regression_loss(pred: Tensor, logits: Tensor, gt: Tensor, valid: Tensor,
                               lateral_weight: float = 1.0) -> tuple[Tensor, Tensor]:
    """WTA over modes on ADE: L1 on the winner + cross-entropy of the mode score.

    pred (N, K, T, 2), logits (N, K), gt (N, T, 2), valid (N, T) bool -> (reg, cls) means over the
    N rows with at least one valid step (zeros if none). `lateral_weight` multiplies the L1 of the y
    coordinate (lateral in the ego frame); the winner is still chosen on unweighted ADE.
    """
    rows = valid.any(-1)
    if not bool(rows.any()):
        z = pred.sum() * 0.0
        return z, z
    pred, logits, gt, valid = pred[rows], logits[rows], gt[rows], valid[rows]
    winner, _ = winner_takes_all(pred.detach(), gt, valid)
    best = pred[torch.arange(len(winner)), winner]  # (N, T, 2)
    v = valid[..., None].to(pred.dtype)
    axis = torch.tensor([1.0, lateral_weight], dtype=pred.dtype, device=pred.device)
    reg = ((best - gt).abs() * axis * v).sum((-1, -2)) / (2.0 * v.sum((-1, -2))).clamp_min(1.0)
    cls = F.cross_entropy(logits, winner, reduction="none")
    return reg.mean(), cls.mean()


# ---------------------------------------------------------------------------------------------
# matching
# ---------------------------------------------------------------------------------------------
FREE, EXCLUDED = -1, -2  # `query_gt` codes: matched by Hungarian; never matched (a negative)


def hungarian(cost: Tensor, query_ok: Tensor, gt_ok: Tensor) -> Matches:
    """Per batch element, the assignment of the `query_ok` rows to the `gt_ok` columns of cost (B, Q, G)
    of least total cost: [(query idx, gt idx)]."""
    cost_np = cost.detach().float().cpu().numpy()
    q_ok, g_ok = query_ok.cpu().numpy(), gt_ok.cpu().numpy()
    out: Matches = []
    for b in range(cost_np.shape[0]):
        q, g = np.flatnonzero(q_ok[b]), np.flatnonzero(g_ok[b])
        if len(q) == 0 or len(g) == 0:
            out.append((np.zeros(0, np.int64), np.zeros(0, np.int64)))
            continue
        r, c = linear_sum_assignment(np.nan_to_num(cost_np[b][np.ix_(q, g)], nan=_INF, posinf=_INF))
        out.append((q[r], g[c]))
    return out


def _with_fixed(matches: Matches, query_gt: Tensor) -> Matches:
    """Add the fixed pairs (query_gt >= 0) to Hungarian matches."""
    fixed = query_gt.cpu().numpy()
    out: Matches = []
    for b, (qi, gi) in enumerate(matches):
        fq = np.flatnonzero(fixed[b] >= 0)
        out.append((np.concatenate([qi, fq]).astype(np.int64), np.concatenate([gi, fixed[b, fq]]).astype(np.int64)))
    return out


def _pair_index(matches: Matches, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    """Matches -> flat (batch, query, gt) index tensors."""
    bs = [np.full(len(m[0]), b, np.int64) for b, m in enumerate(matches)]
    cat = lambda parts: torch.as_tensor(np.concatenate(parts) if parts else np.zeros(0, np.int64), device=device)  # noqa: E731
    return cat(bs), cat([m[0] for m in matches]), cat([m[1] for m in matches])


# ---------------------------------------------------------------------------------------------
# detection
# ---------------------------------------------------------------------------------------------
def detection_cost(class_logits: Tensor, box_reg: Tensor, gt_classes: Tensor, gt_box_reg: Tensor,
                   cfg: SparseADConfig) -> Tensor:
    """(B, Q, NC), (B, Q, 8), (B, G) long, (B, G, 8) -> matching cost (B, Q, G): focal class cost +
    weighted L1 box cost."""
    c_cls = focal_class_cost(class_logits, gt_classes, cfg.focal_alpha, cfg.focal_gamma)
    w = torch.tensor(cfg.box_code_weights, dtype=box_reg.dtype, device=box_reg.device)
    c_box = ((box_reg.detach()[:, :, None] - gt_box_reg[:, None]).abs() * w).sum(-1)
    return cfg.match_cost_class * c_cls + cfg.match_cost_box * c_box


def match_detections(
    class_logits: Tensor,  # (B, Q, NC)
    box_reg: Tensor,  # (B, Q, 8)
    query_pad: Tensor,  # (B, Q) bool
    gt_classes: Tensor,  # (B, G) long
    gt_box_reg: Tensor,  # (B, G, 8)
    gt_valid: Tensor,  # (B, G) bool
    cfg: SparseADConfig,
    query_gt: Tensor | None = None,  # (B, Q) long: a GT index (a track slot following it), FREE or EXCLUDED
) -> Matches:
    """Hungarian matching per batch element on focal class cost + weighted L1 box cost. Queries bound to
    a GT (`query_gt` >= 0, MOTR-style track queries) keep it; the other GTs go to the FREE queries."""
    if query_gt is None:
        query_gt = torch.full(query_pad.shape, FREE, dtype=torch.long, device=query_pad.device)
    query_gt = torch.where(query_pad, torch.full_like(query_gt, EXCLUDED), query_gt)
    taken = torch.zeros_like(gt_valid)
    bound = query_gt >= 0
    if bool(bound.any()):
        bb, qq = torch.nonzero(bound, as_tuple=True)
        taken[bb, query_gt[bb, qq]] = True
    cost = detection_cost(class_logits, box_reg, gt_classes, gt_box_reg, cfg)
    return _with_fixed(hungarian(cost, query_gt == FREE, gt_valid & ~taken), query_gt)


def detection_loss(
    class_logits: Tensor,  # (B, Q, NC)
    box_reg: Tensor,  # (B, Q, 8)
    query_pad: Tensor,  # (B, Q) bool
    gt_classes: Tensor,  # (B, G) long
    gt_box_reg: Tensor,  # (B, G, 8)
    matches: Matches,
    cfg: SparseADConfig,
) -> tuple[Tensor, Tensor]:
    """(focal classification, weighted L1 box), both normalised by the number of GT objects."""
    bi, qi, gi = _pair_index(matches, class_logits.device)
    target = torch.zeros_like(class_logits)
    target[bi, qi, gt_classes[bi, gi]] = 1.0
    n = max(len(qi), 1)
    focal = sigmoid_focal_loss(class_logits, target, cfg.focal_alpha, cfg.focal_gamma)
    focal = (focal * (~query_pad)[..., None].to(focal.dtype)).sum() / n
    w = torch.tensor(cfg.box_code_weights, dtype=box_reg.dtype, device=box_reg.device)
    box = ((box_reg[bi, qi] - gt_box_reg[bi, gi]).abs() * w).sum() / n
    return focal, box


# ---------------------------------------------------------------------------------------------
# token proposals
# ---------------------------------------------------------------------------------------------
def proposal_targets(token_xy: Tensor, token_pad: Tensor, gt_xy: Tensor, gt_valid: Tensor,
                     gate_m: float) -> Matches:
    """Which token proposes which GT object: (B, T, 2), (B, T) bool, (B, G, 2), (B, G) bool -> per batch
    element [(token idx, gt idx)], one token per object, least total distance, none farther than `gate_m`."""
    distance = torch.cdist(gt_xy.float(), token_xy.float()).transpose(1, 2)  # (B, T, G)
    distance = distance.masked_fill(distance > gate_m, _INF)
    matches = hungarian(distance, ~token_pad, gt_valid)
    d = distance.detach().cpu().numpy()
    return [(t[d[b, t, g] < _INF], g[d[b, t, g] < _INF]) for b, (t, g) in enumerate(matches)]


def proposal_loss(logits: Tensor, token_pad: Tensor, gt_classes: Tensor, matches: Matches,
                  cfg: SparseADConfig) -> Tensor:
    """Focal loss of the token proposal head: logits (B, T, NC), one positive per matched GT (its class),
    normalised by the number of matched GTs."""
    bi, ti, gi = _pair_index(matches, logits.device)
    target = torch.zeros_like(logits)
    target[bi, ti, gt_classes[bi, gi]] = 1.0
    focal = sigmoid_focal_loss(logits, target, cfg.focal_alpha, cfg.focal_gamma)
    return (focal * (~token_pad)[..., None].to(focal.dtype)).sum() / max(len(ti), 1)


# ---------------------------------------------------------------------------------------------
# map
# ---------------------------------------------------------------------------------------------
def map_point_cost(pred: Tensor, gt: Tensor, gt_directed: Tensor) -> tuple[Tensor, Tensor]:
    """pred (B, Q, S, 2), gt (B, G, S, 2), gt_directed (B, G) bool -> (cost (B, Q, G) mean L1 over points,
    reversed (B, Q, G) bool: the reversed GT is the closer; never for directed ones)."""
    pred = pred.detach()
    fwd = (pred[:, :, None] - gt[:, None]).abs().mean((-1, -2))
    rev = (pred[:, :, None] - gt.flip(2)[:, None]).abs().mean((-1, -2))
    rev = torch.where(gt_directed[:, None], torch.full_like(rev, _INF), rev)
    return torch.minimum(fwd, rev), rev < fwd


def match_map(
    class_logits: Tensor,  # (B, Q, NC)
    points: Tensor,  # (B, Q, S, 2)
    query_pad: Tensor,  # (B, Q) bool
    gt_types: Tensor,  # (B, G) long
    gt_points: Tensor,  # (B, G, S, 2)
    gt_valid: Tensor,  # (B, G) bool
    cfg: SparseADConfig,
) -> MapMatches:
    """Hungarian matching on focal class cost + L1 on sampled points (direction-free for every
    class but centerlines, whose point order is the driving direction)."""
    c_cls = focal_class_cost(class_logits, gt_types, cfg.focal_alpha, cfg.focal_gamma)
    c_pts, rev = map_point_cost(points, gt_points, gt_types == MapElementType.CENTERLINE)
    matches = hungarian(cfg.match_cost_map_class * c_cls + cfg.match_cost_map_points * c_pts, ~query_pad, gt_valid)
    rev_np = rev.cpu().numpy()
    return [(q, g_, rev_np[b, q, g_]) for b, (q, g_) in enumerate(matches)]


def map_loss(
    class_logits: Tensor,  # (B, Q, NC)
    points: Tensor,  # (B, Q, S, 2)
    query_pad: Tensor,  # (B, Q) bool
    gt_types: Tensor,  # (B, G) long
    gt_points: Tensor,  # (B, G, S, 2)
    matches: MapMatches,
    cfg: SparseADConfig,
) -> tuple[Tensor, Tensor]:
    """(class focal, mean L1 on sampled points of matched pairs), normalised by #GT elements."""
    bi, qi, gi = _pair_index([(q, g_) for q, g_, _ in matches], points.device)
    rev = torch.as_tensor(np.concatenate([r for _, _, r in matches]) if matches else np.zeros(0, bool),
                          dtype=torch.bool, device=points.device)
    target = torch.zeros_like(class_logits)
    target[bi, qi, gt_types[bi, gi]] = 1.0
    n = max(len(qi), 1)
    focal = sigmoid_focal_loss(class_logits, target, cfg.focal_alpha, cfg.focal_gamma)
    focal = (focal * (~query_pad)[..., None].to(focal.dtype)).sum() / n
    g_ = gt_points[bi, gi]
    g_ = torch.where(rev[:, None, None], g_.flip(1), g_)
    pts = (points[bi, qi] - g_).abs().mean((-1, -2)).sum() / n
    return focal, pts


# ---------------------------------------------------------------------------------------------
# motion and planning
# ---------------------------------------------------------------------------------------------
def motion_loss(
    trajs: Tensor,  # (B, N, K, T, 2) predicted, ego frame
    mode_logits: Tensor,  # (B, N, K)
    gt_futures: Tensor,  # (B, G, T, 2)
    gt_future_valid: Tensor,  # (B, G, T) bool
    pairs: Matches,  # per batch element: (motion instance idx, gt idx)
) -> tuple[Tensor, Tensor]:
    """Winner-takes-all over modes on ADE for matched agents: (L1 reg, mode CE)."""
    bi, ni, gi = _pair_index(pairs, trajs.device)
    return multimodal_regression_loss(trajs[bi, ni], mode_logits[bi, ni], gt_futures[bi, gi], gt_future_valid[bi, gi])


def planning_loss(
    plans: Tensor,  # (B, 3, Kp, P, 2) per command
    plan_logits: Tensor,  # (B, 3, Kp)
    command: Tensor,  # (B,) long
    gt_plan: Tensor,  # (B, P, 2)
    gt_valid: Tensor,  # (B, P) bool
    lateral_weight: float = 1.0,
) -> tuple[Tensor, Tensor]:
    """L1 on the command's winning mode (WTA on ADE; the lateral coordinate's L1 times
    `lateral_weight`) + cross-entropy of its mode score."""
    ar = torch.arange(plans.shape[0], device=plans.device)
    return multimodal_regression_loss(plans[ar, command], plan_logits[ar, command], gt_plan, gt_valid, lateral_weight)


# ---------------------------------------------------------------------------------------------
# ego-agent relationship (EAR)
# ---------------------------------------------------------------------------------------------
def _along_path(path: Tensor, s: Tensor) -> tuple[Tensor, Tensor]:
    """Points at arclengths s (B, T) along polylines path (B, L, 2) starting at the origin.

    Beyond the end a path is extended along its last heading; a path that does not move is
    extended straight ahead (ego heading 0). Returns xy (B, T, 2), yaw (B, T).
    """
    seg = path[:, 1:] - path[:, :-1]  # (B, L-1, 2)
    seg_len = seg.norm(dim=-1)
    real = seg_len > 1e-6
    n = seg.shape[1]
    cum = torch.cat([seg_len.new_zeros(seg_len.shape[0], 1), seg_len.cumsum(1)], 1)  # (B, L)
    j = (torch.searchsorted(cum.contiguous(), s.contiguous(), right=True) - 1).clamp(0, n - 1)
    idx = torch.arange(n, device=path.device).expand_as(real)
    last_real = torch.where(real, idx, torch.full_like(idx, -1)).cummax(1).values  # last real segment <= i
    first_real = torch.where(real, idx, torch.full_like(idx, n)).flip(1).cummin(1).values.flip(1)  # first >= i
    jj = torch.gather(last_real, 1, j)
    jj = torch.where(jj >= 0, jj, torch.gather(first_real, 1, j)).clamp(0, n - 1)

    def at(x: Tensor) -> Tensor:
        return torch.gather(x, 1, jj[..., None].expand(-1, -1, x.shape[-1]) if x.dim() == 3 else jj)

    step = at(seg)
    frac = (s - at(cum[:, :-1])) / at(seg_len).clamp_min(1e-6)  # may exceed 1 on the last segment
    xy = at(path[:, :-1]) + frac[..., None] * step
    yaw = torch.atan2(step[..., 1], step[..., 0])
    still = ~real.any(1)[:, None]
    xy = torch.where(still[..., None], torch.stack([s, torch.zeros_like(s)], -1), xy)
    return xy, torch.where(still, torch.zeros_like(yaw), yaw)


def ear_labels(
    ego_future: Tensor,  # (T, 2) or (B, T, 2) GT ego positions at t = dt .. T dt, current ego frame
    agent_futures: Tensor,  # (A, T', 2) or (B, A, T', 2) GT agent positions at the same times (T' >= T)
    agent_future_valid: Tensor | None = None,  # (A, T') or (B, A, T') bool
    ego_future_valid: Tensor | None = None,  # (T,) or (B, T) bool
    dt_s: float = 0.5,
    lateral_thresh_m: float = 4.0,
    lateral_min_m: float = 1.0,
    longitudinal_thresh_m: float = 5.0,
    alongside_gate_m: float = 5.0,
    lane_half_width_m: float = 1.75,
    speed_factor: float = 0.5,
    accel_mps2: float = 1.0,
) -> Tensor:
    """Longitudinal and lateral ego-agent relationship labels (the paper's Algorithm 1).

    For each agent i and each common future step t (later steps overwrite earlier ones, as in
    the algorithm; at one step the back check follows the front check):
    - lateral: the agent is beside the ego at t (|longitudinal| < alongside_gate_m in the GT ego
      pose at t) and laterally close (lateral_min_m <= |lateral| < lateral_thresh_m; an agent
      straight ahead or behind in the ego's own path is a longitudinal matter) -> LEFT if it is
      on the ego's left, else RIGHT;
    - longitudinal: with E_up the GT path driven faster (arclength s (1 + f) + a t^2 / 2) and
      E_down driven slower (s (1 - f)): FRONT if the agent is ahead of the GT ego and within
      longitudinal_thresh_m of E_up[t] in E_up's lane (|lateral| < lane_half_width_m); BACK if it
      is behind the GT ego and within the threshold of E_down[t] in its lane.
    Returns (A, 2) (or (B, A, 2)) long: [..., 0] lateral in (LEFT, RIGHT, NONE), [..., 1] longitudinal in
    (FRONT, BACK, NONE); IGNORE (-1) for agents without any valid common step.
    """
    single = ego_future.dim() == 2
    if single:
        ego_future, agent_futures = ego_future[None], agent_futures[None]
        agent_future_valid = None if agent_future_valid is None else agent_future_valid[None]
        ego_future_valid = None if ego_future_valid is None else ego_future_valid[None]
    bsz, t = ego_future.shape[:2]
    a = agent_futures.shape[1]
    ego = ego_future.float()
    ag = agent_futures[:, :, :t].float()  # (B, A, T, 2)
    av = torch.ones(bsz, a, t, dtype=torch.bool, device=ego.device) if agent_future_valid is None \
        else agent_future_valid[:, :, :t].bool()
    if ego_future_valid is not None:
        av = av & ego_future_valid.bool()[:, None, :t]
    labels = torch.full((bsz, a, 2), EAR_NONE, dtype=torch.long, device=ego.device)
    if a == 0:
        return labels[0] if single else labels
    yaw, _ = trajectory_headings(ego)  # (B, T)
    path = torch.cat([ego.new_zeros(bsz, 1, 2), ego], 1)  # (B, T + 1, 2)
    s = (path[:, 1:] - path[:, :-1]).norm(dim=-1).cumsum(1)  # (B, T)
    time = torch.arange(1, t + 1, device=ego.device, dtype=ego.dtype) * dt_s
    up_xy, up_yaw = _along_path(path, s * (1 + speed_factor) + 0.5 * accel_mps2 * time**2)
    down_xy, down_yaw = _along_path(path, s * (1 - speed_factor))

    def rel(xy: Tensor, yaw_: Tensor) -> Tensor:  # agents in the frame of pose (xy, yaw) at each t
        return frame_to_local(ag.transpose(1, 2), xy, yaw_).transpose(1, 2)  # (B, A, T, 2)

    gt_rel, up_rel, down_rel = rel(ego, yaw), rel(up_xy, up_yaw), rel(down_xy, down_yaw)
    lat_abs = gt_rel[..., 1].abs()
    lat_hit = av & (gt_rel[..., 0].abs() < alongside_gate_m) & (lat_abs < lateral_thresh_m) & (lat_abs >= lateral_min_m)
    lat_code = torch.where(gt_rel[..., 1] >= 0, EAR_LEFT, EAR_RIGHT)
    front = av & (gt_rel[..., 0] > 0) & (up_rel[..., 0].abs() < longitudinal_thresh_m) & (up_rel[..., 1].abs() < lane_half_width_m)
    back = av & (gt_rel[..., 0] < 0) & (down_rel[..., 0].abs() < longitudinal_thresh_m) & (down_rel[..., 1].abs() < lane_half_width_m)
    lon_hit = front | back
    lon_code = torch.where(back, EAR_BACK, EAR_FRONT)
    idx = torch.arange(t, device=ego.device).expand(bsz, a, t)

    def last(hit: Tensor, code: Tensor) -> Tensor:
        j = torch.where(hit, idx, torch.full_like(idx, -1)).max(dim=-1).values
        picked = code.gather(-1, j.clamp_min(0)[..., None]).squeeze(-1)
        return torch.where(j >= 0, picked, torch.full_like(picked, EAR_NONE))

    labels[..., 0] = last(lat_hit, lat_code)
    labels[..., 1] = last(lon_hit, lon_code)
    labels[~av.any(dim=-1)] = IGNORE
    return labels[0] if single else labels


def ear_loss(logits: Tensor, labels: Tensor, alpha: float, gamma: float) -> Tensor:
    """logits (N, 2, 3), labels (N, 2) long (IGNORE allowed) -> focal loss summed over both
    directions, averaged over the labelled agents."""
    n = max(int((labels != IGNORE).any(-1).sum()), 1)
    return (softmax_focal_loss(logits[:, 0], labels[:, 0], alpha, gamma) + softmax_focal_loss(logits[:, 1], labels[:, 1], alpha, gamma)) / n


def kinematic_loss(pred: Tensor, target: Tensor, valid: Tensor | None = None) -> Tensor:
    """L1 on decoded ego status: pred, target (B, 3) speed, accel, yaw rate; valid (B,) bool."""
    err = (pred - target).abs().mean(-1)
    if valid is None:
        return err.mean()
    v = valid.to(err.dtype)
    return (err * v).sum() / v.sum().clamp_min(1.0)


# ---------------------------------------------------------------------------------------------
# VAD-style planning constraints
# ---------------------------------------------------------------------------------------------
def collision_loss(
    plans: Tensor,  # (B, K, P, 2) ego plans
    agent_futures: Tensor,  # (B, A, P, 2) agent positions at the plan's times
    agent_valid: Tensor,  # (B, A, P) bool
    lateral_thresh_m: float,
    longitudinal_thresh_m: float,
) -> Tensor:
    """Ego-agent collision constraint (VAD): at every step, in the ego's pose at that step, an
    agent longitudinally within the threshold pushes laterally (relu(lat_thresh - |dlat|)) and
    one laterally within the threshold pushes longitudinally; the closest agent counts."""
    b, k, p, _ = plans.shape
    yaw, _ = trajectory_headings(plans)  # (B, K, P)
    ag = agent_futures.permute(0, 2, 1, 3)[:, None].expand(b, k, p, -1, 2)  # (B, K, P, A, 2)
    rel = frame_to_local(ag, plans, yaw)  # (B, K, P, A, 2)
    v = agent_valid.permute(0, 2, 1)[:, None].expand(b, k, p, -1)
    dlon, dlat = rel[..., 0].abs(), rel[..., 1].abs()
    lat_pen = F.relu(lateral_thresh_m - dlat) * ((dlon < longitudinal_thresh_m) & v)
    lon_pen = F.relu(longitudinal_thresh_m - dlon) * ((dlat < lateral_thresh_m) & v)
    if lat_pen.shape[-1] == 0:
        return plans.sum() * 0.0
    return (lat_pen.max(-1).values + lon_pen.max(-1).values).mean()


def map_boundary_loss(
    plans: Tensor,  # (B, K, P, 2)
    boundaries: Tensor,  # (B, L, V, 2) road-boundary polylines
    boundary_valid: Tensor,  # (B, L) bool
    dist_thresh_m: float,
) -> Tensor:
    """Ego-map boundary constraint (VAD): relu(thresh - distance to the nearest boundary)."""
    b, k, p, _ = plans.shape
    if boundaries.shape[1] == 0:
        return plans.sum() * 0.0
    d, _ = point_to_polyline_distance(plans.reshape(b, k * p, 2), boundaries, boundary_valid)
    return F.relu(dist_thresh_m - d).mean()


def map_direction_loss(
    plans: Tensor,  # (B, K, P, 2)
    centerlines: Tensor,  # (B, L, V, 2) lane centerlines in driving direction
    centerline_valid: Tensor,  # (B, L) bool
    dist_thresh_m: float,
) -> Tensor:
    """Ego-map direction constraint (VAD): 1 - cos(heading - nearest lane direction) for moving
    steps within dist_thresh_m of a centerline."""
    b, k, p, _ = plans.shape
    if centerlines.shape[1] == 0:
        return plans.sum() * 0.0
    yaw, moving = trajectory_headings(plans)  # (B, K, P)
    d, direction = point_to_polyline_distance(plans.reshape(b, k * p, 2), centerlines, centerline_valid)
    lane_yaw = torch.atan2(direction[..., 1], direction[..., 0]).view(b, k, p)
    use = (moving & (d.view(b, k, p) < dist_thresh_m)).to(plans.dtype)
    err = 1.0 - torch.cos(wrap_angle(yaw - lane_yaw))
    return (err * use).sum() / use.sum().clamp_min(1.0)


# ---------------------------------------------------------------------------------------------
# combined
# ---------------------------------------------------------------------------------------------
def plan_l2(output: "SparseADOutput", targets: "SparseADTargets") -> Tensor:
    """Mean L2 (m) between the chosen plan and the GT ego future over valid steps (a metric)."""
    v = targets.ego_future_valid.to(output.plan.dtype)
    d = (output.plan - targets.ego_future).norm(dim=-1)
    return (d * v).sum() / v.sum().clamp_min(1.0)


class SparseADLoss(nn.Module):
    """All SparseAD losses, weighted by the config; returns {term: weighted scalar, "total": sum}.

    Detection and map are supervised at every decoder layer (each layer matched on its own; earlier
    layers weighted by `w_aux_layers`), and so are the token proposal heads. Track slots bound to a
    ground-truth identity (`targets.track_gt`, MOTR-style) are supervised with that object only; the
    other objects are matched (Hungarian) to the other queries."""

    def __init__(self, config: SparseADConfig):
        super().__init__()
        self.config = config

    def forward(self, out: "SparseADOutput", tgt: "SparseADTargets") -> dict[str, Tensor]:
        return self.compute(out, tgt)[0]

    def _query_gt(self, out: "SparseADOutput", tgt: "SparseADTargets") -> Tensor | None:
        """(B, Nq) GT index of each obstacle query bound to one, FREE or EXCLUDED; None: all free."""
        if tgt.track_gt is None:
            return None
        det = out.detections
        b, nq = det.padding.shape
        s = det.track_slot_start
        query_gt = torch.full((b, nq), FREE, dtype=torch.long, device=det.padding.device)
        query_gt[:, s:] = torch.where(tgt.track_gt >= 0, tgt.track_gt, torch.full_like(tgt.track_gt, EXCLUDED))
        return query_gt

    def detection_matches(self, out: "SparseADOutput", tgt: "SparseADTargets") -> Matches:
        """The last decoder layer's detection matches alone (what track identities need, no loss)."""
        logits, box_reg = out.detections.layers[-1]
        return match_detections(logits, box_reg, out.detections.padding, tgt.agent_classes, tgt.agent_box_reg,
                                tgt.agent_valid, self.config, self._query_gt(out, tgt))

    def compute(self, out: "SparseADOutput", tgt: "SparseADTargets") -> tuple[dict[str, Tensor], Matches]:
        """The loss terms and the last decoder layer's detection matches [(query idx, gt idx)]."""
        cfg = self.config
        det, mp = out.detections, out.map
        terms: dict[str, Tensor] = {}

        query_gt = self._query_gt(out, tgt)
        n_layers = len(det.layers)
        det_cls = det_box = 0.0
        for layer, (logits, box_reg) in enumerate(det.layers):
            matches = match_detections(logits, box_reg, det.padding, tgt.agent_classes, tgt.agent_box_reg,
                                       tgt.agent_valid, cfg, query_gt)
            cls, box = detection_loss(logits, box_reg, det.padding, tgt.agent_classes, tgt.agent_box_reg, matches, cfg)
            w = 1.0 if layer == n_layers - 1 else cfg.w_aux_layers
            det_cls, det_box = det_cls + w * cls, det_box + w * box
        det_matches = matches
        terms["det_cls"], terms["det_box"] = cfg.w_det_cls * det_cls, cfg.w_det_box * det_box
        proposals = proposal_targets(out.token_positions, out.token_padding, tgt.agent_boxes[..., :2],
                                     tgt.agent_valid, cfg.proposal_gate_m)
        terms["det_proposal"] = cfg.w_det_proposal * proposal_loss(det.proposal_logits, out.token_padding,
                                                                   tgt.agent_classes, proposals, cfg)

        n_layers = len(mp.layers)
        map_cls = map_pts = 0.0
        for layer, (logits, points) in enumerate(mp.layers):
            matches = match_map(logits, points, mp.padding, tgt.map_types, tgt.map_points, tgt.map_valid, cfg)
            cls, pts = map_loss(logits, points, mp.padding, tgt.map_types, tgt.map_points, matches, cfg)
            w = 1.0 if layer == n_layers - 1 else cfg.w_aux_layers
            map_cls, map_pts = map_cls + w * cls, map_pts + w * pts
        terms["map_cls"], terms["map_pts"] = cfg.w_map_cls * map_cls, cfg.w_map_pts * map_pts
        sm = tgt.map_points.shape[2]
        midpoints = 0.5 * (tgt.map_points[:, :, (sm - 1) // 2] + tgt.map_points[:, :, sm // 2])
        proposals = proposal_targets(out.token_positions, out.token_padding, midpoints, tgt.map_valid,
                                     cfg.proposal_gate_m)
        terms["map_proposal"] = cfg.w_map_proposal * proposal_loss(mp.proposal_logits, out.token_padding,
                                                                   tgt.map_types, proposals, cfg)

        # matched obstacle query -> motion instance
        pairs = self._motion_pairs(out.motion_index, det_matches, det.padding.shape[1])
        reg, mcls = motion_loss(out.instance_trajs, out.instance_mode_logits, tgt.agent_futures, tgt.agent_future_valid, pairs)
        terms["motion_reg"], terms["motion_cls"] = cfg.w_motion_reg * reg, cfg.w_motion_cls * mcls
        t_ego = tgt.ego_future.shape[1]
        reg, mcls = multimodal_regression_loss(out.ego_trajs[:, :, :t_ego], out.ego_mode_logits, tgt.ego_future, tgt.ego_future_valid)
        terms["ego_motion_reg"], terms["ego_motion_cls"] = cfg.w_motion_reg * reg, cfg.w_motion_cls * mcls

        reg, pcls = planning_loss(out.plans, out.plan_logits, tgt.command, tgt.ego_future, tgt.ego_future_valid,
                                  cfg.plan_lateral_weight)
        terms["plan_reg"], terms["plan_cls"] = cfg.w_plan_reg * reg, cfg.w_plan_cls * pcls

        bi, ni, gi = _pair_index(pairs, out.instance_ear_logits.device)
        terms["ear"] = cfg.w_ear * ear_loss(out.instance_ear_logits[bi, ni], tgt.ear_labels[bi, gi],
                                            cfg.ear_focal_alpha, cfg.focal_gamma)

        terms["kinematic"] = cfg.w_kinematic * kinematic_loss(out.ego_status, tgt.ego_kinematics, tgt.ego_kinematics_valid)

        p = out.command_plans.shape[2]
        agent_valid = tgt.agent_future_valid[:, :, :p] & tgt.agent_valid[..., None]
        terms["collision"] = cfg.w_collision * collision_loss(
            out.command_plans, tgt.agent_futures[:, :, :p], agent_valid,
            cfg.collision_lateral_thresh_m, cfg.collision_longitudinal_thresh_m,
        )
        boundary = tgt.map_valid & (tgt.map_types == MapElementType.BOUNDARY)
        centre = tgt.map_valid & (tgt.map_types == MapElementType.CENTERLINE)
        terms["map_boundary"] = cfg.w_map_boundary * map_boundary_loss(out.command_plans, tgt.map_polylines, boundary, cfg.boundary_dist_thresh_m)
        terms["map_direction"] = cfg.w_map_direction * map_direction_loss(out.command_plans, tgt.map_polylines, centre, cfg.direction_dist_thresh_m)
        terms["total"] = torch.stack(list(terms.values())).sum()
        return terms, det_matches

    @staticmethod
    def _motion_pairs(motion_index: Tensor, det_matches: Matches, num_queries: int) -> Matches:
        """Detection matches (query, gt) -> (motion instance, gt) for queries in the motion set."""
        pairs: Matches = []
        idx = motion_index.cpu().numpy()
        for b, (qi, gi) in enumerate(det_matches):
            inv = np.full(num_queries, -1, np.int64)
            inv[idx[b]] = np.arange(idx.shape[1])
            ni = inv[qi]
            ok = ni >= 0
            pairs.append((ni[ok], gi[ok]))
        return pairs
