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
from sparsead.geometry import frame_to_local, trajectory_headings, wrap_angle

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
    """DETR-style matching cost from focal terms: logits (Q, C), gt_classes (G,) -> (Q, G)."""
    p = torch.sigmoid(logits)
    pos = alpha * (1 - p) ** gamma * -torch.log(p + 1e-8)
    neg = (1 - alpha) * p**gamma * -torch.log(1 - p + 1e-8)
    return (pos - neg)[:, gt_classes]


def winner_takes_all(pred: Tensor, gt: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """pred (N, K, T, 2), gt (N, T, 2), valid (N, T) bool -> (winner (N,) long, ade (N, K))."""
    v = valid[:, None].to(pred.dtype)
    d = (pred - gt[:, None]).norm(dim=-1)  # (N, K, T)
    ade = (d * v).sum(-1) / v.sum(-1).clamp_min(1.0)
    return ade.argmin(dim=1), ade


def multimodal_regression_loss(pred: Tensor, logits: Tensor, gt: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """WTA over modes on ADE: L1 on the winner + cross-entropy of the mode score.

    pred (N, K, T, 2), logits (N, K), gt (N, T, 2), valid (N, T) bool -> (reg, cls) means over the
    N rows with at least one valid step (zeros if none).
    """
    rows = valid.any(-1)
    if not bool(rows.any()):
        z = pred.sum() * 0.0
        return z, z
    pred, logits, gt, valid = pred[rows], logits[rows], gt[rows], valid[rows]
    winner, _ = winner_takes_all(pred.detach(), gt, valid)
    best = pred[torch.arange(len(winner)), winner]  # (N, T, 2)
    v = valid[..., None].to(pred.dtype)
    reg = ((best - gt).abs() * v).sum((-1, -2)) / (2.0 * v.sum((-1, -2))).clamp_min(1.0)
    cls = F.cross_entropy(logits, winner, reduction="none")
    return reg.mean(), cls.mean()


# ---------------------------------------------------------------------------------------------
# detection
# ---------------------------------------------------------------------------------------------
def match_detections(
    class_logits: Tensor,  # (B, Q, NC)
    box_reg: Tensor,  # (B, Q, 8)
    query_pad: Tensor,  # (B, Q) bool
    gt_classes: Tensor,  # (B, G) long
    gt_box_reg: Tensor,  # (B, G, 8)
    gt_valid: Tensor,  # (B, G) bool
    cfg: SparseADConfig,
) -> Matches:
    """Hungarian matching per batch element on focal class cost + weighted L1 box cost."""
    w = torch.tensor(cfg.box_code_weights, dtype=box_reg.dtype, device=box_reg.device)
    out: Matches = []
    with torch.no_grad():
        for b in range(class_logits.shape[0]):
            g = torch.nonzero(gt_valid[b]).flatten()
            q = torch.nonzero(~query_pad[b]).flatten()
            if g.numel() == 0 or q.numel() == 0:
                out.append((np.zeros(0, np.int64), np.zeros(0, np.int64)))
                continue
            c_cls = focal_class_cost(class_logits[b, q], gt_classes[b, g], cfg.focal_alpha, cfg.focal_gamma)
            c_box = ((box_reg[b, q, None] - gt_box_reg[b, None, g]).abs() * w).sum(-1)
            cost = cfg.match_cost_class * c_cls + cfg.match_cost_box * c_box
            r, c = linear_sum_assignment(cost.float().cpu().numpy())
            out.append((q.cpu().numpy()[r], g.cpu().numpy()[c]))
    return out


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
    target = torch.zeros_like(class_logits)
    pred_rows, gt_rows = [], []
    for b, (qi, gi) in enumerate(matches):
        qi_t = torch.as_tensor(qi, dtype=torch.long, device=class_logits.device)
        gi_t = torch.as_tensor(gi, dtype=torch.long, device=class_logits.device)
        target[b, qi_t, gt_classes[b, gi_t]] = 1.0
        pred_rows.append(box_reg[b, qi_t])
        gt_rows.append(gt_box_reg[b, gi_t])
    n = max(sum(len(m[0]) for m in matches), 1)
    focal = sigmoid_focal_loss(class_logits, target, cfg.focal_alpha, cfg.focal_gamma)
    focal = (focal * (~query_pad)[..., None].to(focal.dtype)).sum() / n
    w = torch.tensor(cfg.box_code_weights, dtype=box_reg.dtype, device=box_reg.device)
    box = ((torch.cat(pred_rows) - torch.cat(gt_rows)).abs() * w).sum() / n
    return focal, box


# ---------------------------------------------------------------------------------------------
# map
# ---------------------------------------------------------------------------------------------
def _point_cost(pred: Tensor, gt: Tensor, gt_directed: Tensor) -> tuple[Tensor, Tensor]:
    """pred (Q, S, 2), gt (G, S, 2), gt_directed (G,) bool -> (cost (Q, G) mean L1, reversed (Q, G))."""
    fwd = (pred[:, None] - gt[None]).abs().mean((-1, -2))
    rev = (pred[:, None] - gt.flip(1)[None]).abs().mean((-1, -2))
    rev = torch.where(gt_directed[None], torch.full_like(rev, _INF), rev)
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
    out: MapMatches = []
    with torch.no_grad():
        for b in range(class_logits.shape[0]):
            g = torch.nonzero(gt_valid[b]).flatten()
            q = torch.nonzero(~query_pad[b]).flatten()
            if g.numel() == 0 or q.numel() == 0:
                out.append((np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, bool)))
                continue
            c_cls = focal_class_cost(class_logits[b, q], gt_types[b, g], cfg.focal_alpha, cfg.focal_gamma)
            c_pts, rev = _point_cost(points[b, q], gt_points[b, g], gt_types[b, g] == MapElementType.CENTERLINE)
            cost = cfg.match_cost_map_class * c_cls + cfg.match_cost_map_points * c_pts
            r, c = linear_sum_assignment(cost.float().cpu().numpy())
            out.append((q.cpu().numpy()[r], g.cpu().numpy()[c], rev.cpu().numpy()[r, c]))
    return out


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
    target = torch.zeros_like(class_logits)
    pred_rows, gt_rows = [], []
    for b, (qi, gi, rev) in enumerate(matches):
        qi_t = torch.as_tensor(qi, dtype=torch.long, device=points.device)
        gi_t = torch.as_tensor(gi, dtype=torch.long, device=points.device)
        target[b, qi_t, gt_types[b, gi_t]] = 1.0
        g = gt_points[b, gi_t]
        r = torch.as_tensor(rev, dtype=torch.bool, device=points.device)[:, None, None]
        pred_rows.append(points[b, qi_t])
        gt_rows.append(torch.where(r, g.flip(1), g))
    n = max(sum(len(m[0]) for m in matches), 1)
    focal = sigmoid_focal_loss(class_logits, target, cfg.focal_alpha, cfg.focal_gamma)
    focal = (focal * (~query_pad)[..., None].to(focal.dtype)).sum() / n
    pts = (torch.cat(pred_rows) - torch.cat(gt_rows)).abs().mean((-1, -2)).sum() / n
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
    p, lg, g, v = [], [], [], []
    for b, (ni, gi) in enumerate(pairs):
        ni_t = torch.as_tensor(ni, dtype=torch.long, device=trajs.device)
        gi_t = torch.as_tensor(gi, dtype=torch.long, device=trajs.device)
        p.append(trajs[b, ni_t])
        lg.append(mode_logits[b, ni_t])
        g.append(gt_futures[b, gi_t])
        v.append(gt_future_valid[b, gi_t])
    return multimodal_regression_loss(torch.cat(p), torch.cat(lg), torch.cat(g), torch.cat(v))


def planning_loss(
    plans: Tensor,  # (B, 3, Kp, P, 2) per command
    plan_logits: Tensor,  # (B, 3, Kp)
    command: Tensor,  # (B,) long
    gt_plan: Tensor,  # (B, P, 2)
    gt_valid: Tensor,  # (B, P) bool
) -> tuple[Tensor, Tensor]:
    """L1 on the command's winning mode (WTA on ADE) + cross-entropy of its mode score."""
    ar = torch.arange(plans.shape[0], device=plans.device)
    return multimodal_regression_loss(plans[ar, command], plan_logits[ar, command], gt_plan, gt_valid)


# ---------------------------------------------------------------------------------------------
# ego-agent relationship (EAR)
# ---------------------------------------------------------------------------------------------
def _along_path(path: Tensor, s: Tensor) -> tuple[Tensor, Tensor]:
    """Points at arclengths s (T,) along a polyline path (L, 2) starting at the origin.

    Beyond the end the path is extended along its last heading. Returns xy (T, 2), yaw (T,).
    """
    seg = path[1:] - path[:-1]
    seg_len = seg.norm(dim=-1)
    keep = seg_len > 1e-6
    if not bool(keep.any()):  # stationary: extend straight ahead (ego heading 0)
        return torch.stack([s, torch.zeros_like(s)], -1), torch.zeros_like(s)
    seg, seg_len, start = seg[keep], seg_len[keep], path[:-1][keep]
    cum = torch.cat([seg_len.new_zeros(1), seg_len.cumsum(0)])
    j = (torch.searchsorted(cum, s, right=True) - 1).clamp(0, len(seg_len) - 1)
    frac = (s - cum[j]) / seg_len[j]  # may exceed 1 on the last segment: extrapolation
    xy = start[j] + frac[:, None] * seg[j]
    yaw = torch.atan2(seg[j, 1], seg[j, 0])
    return xy, yaw


def ear_labels(
    ego_future: Tensor,  # (T, 2) GT ego positions at t = dt .. T dt, current ego frame
    agent_futures: Tensor,  # (A, T', 2) GT agent positions at the same times (T' >= T allowed)
    agent_future_valid: Tensor | None = None,  # (A, T') bool
    ego_future_valid: Tensor | None = None,  # (T,) bool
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
    Returns (A, 2) long: [:, 0] lateral in (LEFT, RIGHT, NONE), [:, 1] longitudinal in (FRONT,
    BACK, NONE); IGNORE (-1) for agents without any valid common step.
    """
    t = ego_future.shape[0]
    a = agent_futures.shape[0]
    ego = ego_future.float()
    ag = agent_futures[:, :t].float()
    av = torch.ones(a, t, dtype=torch.bool, device=ego.device) if agent_future_valid is None else agent_future_valid[:, :t].bool()
    if ego_future_valid is not None:
        av = av & ego_future_valid.bool()[None, :t]
    labels = torch.full((a, 2), EAR_NONE, dtype=torch.long, device=ego.device)
    if a == 0:
        return labels
    yaw, _ = trajectory_headings(ego)  # (T,)
    path = torch.cat([ego.new_zeros(1, 2), ego], 0)
    s = torch.cat([ego.new_zeros(1), (path[1:] - path[:-1]).norm(dim=-1).cumsum(0)])[1:]  # (T,)
    time = torch.arange(1, t + 1, device=ego.device, dtype=ego.dtype) * dt_s
    up_xy, up_yaw = _along_path(path, s * (1 + speed_factor) + 0.5 * accel_mps2 * time**2)
    down_xy, down_yaw = _along_path(path, s * (1 - speed_factor))

    def rel(xy: Tensor, yaw_: Tensor) -> Tensor:  # agents in the frame of pose (xy, yaw) at each t
        return frame_to_local(ag.transpose(0, 1), xy, yaw_).transpose(0, 1)  # (A, T, 2)

    gt_rel, up_rel, down_rel = rel(ego, yaw), rel(up_xy, up_yaw), rel(down_xy, down_yaw)
    lat_abs = gt_rel[..., 1].abs()
    lat_hit = av & (gt_rel[..., 0].abs() < alongside_gate_m) & (lat_abs < lateral_thresh_m) & (lat_abs >= lateral_min_m)
    lat_code = torch.where(gt_rel[..., 1] >= 0, EAR_LEFT, EAR_RIGHT)
    front = av & (gt_rel[..., 0] > 0) & (up_rel[..., 0].abs() < longitudinal_thresh_m) & (up_rel[..., 1].abs() < lane_half_width_m)
    back = av & (gt_rel[..., 0] < 0) & (down_rel[..., 0].abs() < longitudinal_thresh_m) & (down_rel[..., 1].abs() < lane_half_width_m)
    lon_hit = front | back
    lon_code = torch.where(back, EAR_BACK, EAR_FRONT)
    idx = torch.arange(t, device=ego.device).expand(a, t)

    def last(hit: Tensor, code: Tensor) -> Tensor:
        j = torch.where(hit, idx, torch.full_like(idx, -1)).max(dim=1).values
        picked = code.gather(1, j.clamp_min(0)[:, None]).squeeze(1)
        return torch.where(j >= 0, picked, torch.full_like(picked, EAR_NONE))

    labels[:, 0] = last(lat_hit, lat_code)
    labels[:, 1] = last(lon_hit, lon_code)
    labels[~av.any(dim=1)] = IGNORE
    return labels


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
    """All SparseAD losses, weighted by the config; returns {term: weighted scalar, "total": sum}."""

    def __init__(self, config: SparseADConfig):
        super().__init__()
        self.config = config

    def forward(self, out: "SparseADOutput", tgt: "SparseADTargets") -> dict[str, Tensor]:
        cfg = self.config
        det, mp = out.detections, out.map
        terms: dict[str, Tensor] = {}

        det_matches = match_detections(
            det.class_logits, det.box_reg, det.padding, tgt.agent_classes, tgt.agent_box_reg, tgt.agent_valid, cfg
        )
        cls, box = detection_loss(det.class_logits, det.box_reg, det.padding, tgt.agent_classes, tgt.agent_box_reg, det_matches, cfg)
        terms["det_cls"], terms["det_box"] = cfg.w_det_cls * cls, cfg.w_det_box * box

        map_matches = match_map(mp.class_logits, mp.points, mp.padding, tgt.map_types, tgt.map_points, tgt.map_valid, cfg)
        cls, pts = map_loss(mp.class_logits, mp.points, mp.padding, tgt.map_types, tgt.map_points, map_matches, cfg)
        terms["map_cls"], terms["map_pts"] = cfg.w_map_cls * cls, cfg.w_map_pts * pts

        # matched obstacle query -> motion instance
        pairs = self._motion_pairs(out.motion_index, det_matches, det.padding.shape[1])
        reg, mcls = motion_loss(out.instance_trajs, out.instance_mode_logits, tgt.agent_futures, tgt.agent_future_valid, pairs)
        terms["motion_reg"], terms["motion_cls"] = cfg.w_motion_reg * reg, cfg.w_motion_cls * mcls
        t_ego = tgt.ego_future.shape[1]
        reg, mcls = multimodal_regression_loss(out.ego_trajs[:, :, :t_ego], out.ego_mode_logits, tgt.ego_future, tgt.ego_future_valid)
        terms["ego_motion_reg"], terms["ego_motion_cls"] = cfg.w_motion_reg * reg, cfg.w_motion_cls * mcls

        reg, pcls = planning_loss(out.plans, out.plan_logits, tgt.command, tgt.ego_future, tgt.ego_future_valid)
        terms["plan_reg"], terms["plan_cls"] = cfg.w_plan_reg * reg, cfg.w_plan_cls * pcls

        logits, labels = [], []
        dev = out.instance_ear_logits.device
        for b, (ni, gi) in enumerate(pairs):
            logits.append(out.instance_ear_logits[b, torch.as_tensor(ni, dtype=torch.long, device=dev)])
            labels.append(tgt.ear_labels[b, torch.as_tensor(gi, dtype=torch.long, device=dev)])
        terms["ear"] = cfg.w_ear * ear_loss(torch.cat(logits), torch.cat(labels), cfg.ear_focal_alpha, cfg.focal_gamma)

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
        return terms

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
