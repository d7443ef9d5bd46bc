"""Motion planner: joint multi-modal motion prediction for every agent AND the ego, then the
planning optimizer (command-conditioned plans, ego-agent relationship head, ego-status decoder).

Motion query init (paper, appendix): Q_n = MHCA(MLP(history), track queries) + E_n for agents,
Q_e = MLP(ego history) + E_e for the ego, the MLP shared: the ego's past poses P_e^m (x, y, yaw in the
current ego frame), never its status (speed, acceleration);
K modes from K-means anchors. N layers of mode self-attention, agent-memory (temporal PE),
agent-map (curve PE) and agent-social (BEV PE) attention. The ego is one more row of the same
tensor, so agents attend to the ego's motion queries and vice versa. With `plan_map_geometry` the plan
head also reads where each plan anchor's waypoints lie from the decoded centerlines and road boundaries
(`anchor_map_geometry`), a geometric form of VAD's ego-map interaction.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from envs.scene import MapElementType
from sparsead.anchors import default_agent_anchors, default_plan_anchors
from sparsead.config import NUM_COMMANDS, NUM_EGO_STATUS, SparseADConfig
from sparsead.geometry import curve_point_tangents, frame_to_local, local_to_frame, nearest_curve_point_offsets
from sparsead.lane_snap import LaneSnapConfig, snap_waypoints
from sparsead.layers import MLP, AttentionBlock, BEVPositionalEncoding, CurvePositionalEncoding, FFNBlock

EAR_LATERAL = ("left", "right", "none")
EAR_LONGITUDINAL = ("front", "back", "none")
TRAJ_SCALE_M = 10.0  # divides trajectories fed to MLPs
MAP_GEOMETRY_CLASSES = (MapElementType.CENTERLINE, MapElementType.BOUNDARY)  # what `anchor_map_geometry` reads
MAP_GEOMETRY_FEATURES = 5  # per class and waypoint: across, along (/ MAP_GEOMETRY_SCALE_M), direction cos, sin, found
MAP_GEOMETRY_SCALE_M = 2.0  # about a lane's half width: the offsets that matter come out near 1


def most_likely_trajectories(trajs: Tensor, mode_logits: Tensor) -> Tensor:
    """(B, N, K, T, 2) trajectories and (B, N, K) mode logits -> (B, N, T, 2): each row's best mode."""
    best = mode_logits.argmax(-1)  # (B, N)
    t = trajs.shape[-2]
    return torch.gather(trajs, 2, best[:, :, None, None, None].expand(-1, -1, 1, t, 2)).squeeze(2)


def anchor_map_geometry(waypoints: Tensor, map_points: Tensor, map_labels: Tensor, map_usable: Tensor,
                        reach_m: float) -> Tensor:
    """Where each waypoint lies from the nearest decoded curve point of each class.

    waypoints (Q, P, 2) ego frame, map_points (B, No, S, 2), map_labels (B, No), map_usable (B, No) bool
    -> (B, Q, P, len(MAP_GEOMETRY_CLASSES) * MAP_GEOMETRY_FEATURES): per class the waypoint's offset from
    the point across the curve (positive: left of it) and along it (/ MAP_GEOMETRY_SCALE_M), the curve's
    direction there (cos, sin) and 1; all 0 where no usable curve of that class has a point within
    `reach_m`."""
    b, no, s, _ = map_points.shape
    q, p, _ = waypoints.shape
    width = len(MAP_GEOMETRY_CLASSES) * MAP_GEOMETRY_FEATURES
    if no * s == 0:
        return waypoints.new_zeros(b, q, p, width)
    points, tangent = curve_point_tangents(map_points)  # (B, No*S, 2) each
    query = waypoints.reshape(1, q * p, 2).expand(b, -1, -1)
    dist = torch.cdist(query, points)  # (B, Q*P, No*S)
    out = []
    for cls in MAP_GEOMETRY_CLASSES:
        usable = (map_usable & (map_labels == int(cls)))[:, :, None].expand(b, no, s).reshape(b, 1, no * s)
        nearest_d, direction, across, along = nearest_curve_point_offsets(
            query, points, tangent, dist.masked_fill(~usable, float("inf")))  # (B, Q*P), direction (B, Q*P, 2)
        found = (nearest_d <= reach_m)[..., None].to(waypoints.dtype)
        offsets = torch.stack([across, along], -1) / MAP_GEOMETRY_SCALE_M
        out.append(torch.cat([offsets, direction, torch.ones_like(found)], -1) * found)
    return torch.cat(out, -1).view(b, q, p, -1)


@dataclass(frozen=True, eq=False)
class MotionInputs:
    """What the motion planner reads. N instances (obstacle queries), M memory frames."""

    inst_queries: Tensor  # (B, N, C) current detection / track queries Q_d^c
    inst_boxes: Tensor  # (B, N, 7) decoded boxes, ego frame
    inst_scores: Tensor  # (B, N)
    inst_pad: Tensor  # (B, N) bool
    hist_boxes: Tensor  # (B, N, M, 7) instance position history (zeros for newborn)
    hist_valid: Tensor  # (B, N, M) bool
    hist_queries: Tensor  # (B, N, M, C) past track queries Q_t^m
    mem_motion_queries: Tensor  # (B, N, M, C) past motion queries Q_n^m
    mem_motion_traj: Tensor  # (B, N, M, T, 2) past best-mode predictions, current ego frame
    mem_motion_valid: Tensor  # (B, N, M) bool
    ego_mem_queries: Tensor  # (B, M, C) past ego motion queries Q_e^m
    ego_mem_traj: Tensor  # (B, M, T, 2)
    ego_mem_valid: Tensor  # (B, M) bool
    ego_hist: Tensor  # (B, M, 3) the ego's past poses x_m, y_m, yaw_rad, newest first, current ego frame
    ego_hist_valid: Tensor  # (B, M) bool (all False: the zero-history ablation)
    map_queries: Tensor  # (B, No, C) Q_o^c
    map_points: Tensor  # (B, No, S, 2) P_o^c
    map_scores: Tensor  # (B, No)
    map_pad: Tensor  # (B, No) bool
    map_labels: Tensor  # (B, No) long MapElementType


@dataclass(frozen=True, eq=False)
class MotionPlannerOutput:
    agent_trajs: Tensor  # (B, N, K, T, 2) ego frame, t = 0.5 .. 6 s
    agent_mode_logits: Tensor  # (B, N, K)
    agent_queries: Tensor  # (B, N, C) mode-pooled, stored in the instance memory
    ego_trajs: Tensor  # (B, K, T, 2) the ego's motion prior
    ego_mode_logits: Tensor  # (B, K)
    ego_query: Tensor  # (B, C) mode-pooled
    plans: Tensor  # (B, 3, Kp, P, 2) per command (LEFT, STRAIGHT, RIGHT), ego frame
    plan_logits: Tensor  # (B, 3, Kp)
    ear_logits: Tensor  # (B, N, 2, 3): [lateral (left, right, none), longitudinal (front, back, none)]
    ego_status: Tensor  # (B, 3) decoded speed m/s, accel m/s^2, yaw rate rad/s


class TemporalPE(nn.Module):
    """Temporal PE aligning predictions of the same agent across frames (paper, eq. E_n^m, E_n^c).

    A prediction made k frames ago, seen now: its points after now, relative to its point at now,
    go through MLP_k. The current trajectory's first T - k points relative to the current position
    go through every MLP_k and are summed.
    """

    def __init__(self, dim: int, memory_frames: int, steps: int):
        super().__init__()
        self.steps = steps
        self.mlps = nn.ModuleList(MLP(2 * (steps - k), dim, dim, 2) for k in range(1, memory_frames + 1))

    def memory(self, traj: Tensor) -> Tensor:
        """traj (..., M, T, 2) predictions made 1..M frames ago -> (..., M, C)."""
        outs = []
        for k, mlp in enumerate(self.mlps, start=1):
            t = traj[..., k - 1, :, :]
            aligned = (t[..., k:, :] - t[..., k - 1 : k, :]) / TRAJ_SCALE_M
            outs.append(mlp(aligned.flatten(-2)))
        return torch.stack(outs, dim=-2)

    def current(self, rel_traj: Tensor) -> Tensor:
        """rel_traj (..., T, 2) relative to the current position -> (..., C)."""
        out = 0.0
        for k, mlp in enumerate(self.mlps, start=1):
            out = out + mlp((rel_traj[..., : self.steps - k, :] / TRAJ_SCALE_M).flatten(-2))
        return out


class MotionLayer(nn.Module):
    """Mode self-attention, agent-memory, agent-map, agent-social attention, FFN."""

    def __init__(self, cfg: SparseADConfig):
        super().__init__()
        c, h, d = cfg.embed_dim, cfg.num_heads, cfg.dropout
        self.mode_attn = AttentionBlock(c, h, d)
        self.memory_attn = AttentionBlock(c, h, d)
        self.map_attn = AttentionBlock(c, h, d)
        self.social_attn = AttentionBlock(c, h, d)
        self.ffn = FFNBlock(c, cfg.ffn_dim, d)

    def forward(
        self,
        x: Tensor,  # (B, R, K, C) rows = N agents + ego
        mode_pos: Tensor,  # (B, R, K, C) anchor embedding
        temporal_pos: Tensor,  # (B, R, K, C)
        goal_pos: Tensor,  # (B, R, K, C) BEV PE of the anchor end point
        row_pos: Tensor,  # (B, R, C) BEV PE of the current position
        row_pad: Tensor,  # (B, R) bool
        row_key_extra: Tensor,  # (B, R, C) score / ego embedding added to social keys
        mem: Tensor,  # (B, R, M, C)
        mem_pos: Tensor,  # (B, R, M, C)
        mem_pad: Tensor,  # (B, R, M) bool
        map_kv: Tensor,  # (B, No, C)
        map_pos: Tensor,  # (B, No, C)
        map_pad: Tensor,  # (B, No) bool
    ) -> Tensor:
        b, r, k, c = x.shape
        m = mem.shape[2]
        flat = lambda t: t.reshape(b * r, k, c)  # noqa: E731
        x = self.mode_attn(flat(x), flat(mode_pos), flat(x), flat(mode_pos)).view(b, r, k, c)
        x = self.memory_attn(
            flat(x), flat(temporal_pos), mem.reshape(b * r, m, c), mem_pos.reshape(b * r, m, c), mem_pad.reshape(b * r, m)
        ).view(b, r, k, c)
        x = self.map_attn(x.reshape(b, r * k, c), goal_pos.reshape(b, r * k, c), map_kv, map_pos, map_pad)
        pooled = x.view(b, r, k, c).max(dim=2).values + row_key_extra
        qpos = row_pos[:, :, None].expand(b, r, k, c).reshape(b, r * k, c)
        x = self.social_attn(x, qpos, pooled, row_pos, row_pad)
        return self.ffn(x).view(b, r, k, c)


class PlanLayer(nn.Module):
    """Plan queries: motion prior (ego modes), agents, map, self-attention, FFN."""

    def __init__(self, cfg: SparseADConfig):
        super().__init__()
        c, h, d = cfg.embed_dim, cfg.num_heads, cfg.dropout
        self.prior_attn = AttentionBlock(c, h, d)
        self.agent_attn = AttentionBlock(c, h, d)
        self.map_attn = AttentionBlock(c, h, d)
        self.self_attn = AttentionBlock(c, h, d)
        self.ffn = FFNBlock(c, cfg.ffn_dim, d)

    def forward(self, q, q_pos, prior, agents, agent_pos, agent_pad, map_kv, map_pos, map_pad) -> Tensor:
        q = self.prior_attn(q, None, prior, None)
        q = self.agent_attn(q, q_pos, agents, agent_pos, agent_pad)
        q = self.map_attn(q, q_pos, map_kv, map_pos, map_pad)
        q = self.self_attn(q, q_pos, q, q_pos)
        return self.ffn(q)


class MotionPlanner(nn.Module):
    def __init__(self, cfg: SparseADConfig):
        super().__init__()
        self.config = cfg
        c, m, t, k = cfg.embed_dim, cfg.memory_frames, cfg.motion_steps, cfg.motion_modes
        r = cfg.perception_range_m
        self.register_buffer("agent_anchors", default_agent_anchors(k, t, cfg.dt_s))  # (K, T, 2) agent frame
        self.register_buffer("plan_anchors", default_plan_anchors(cfg.plan_modes, cfg.plan_steps, cfg.dt_s))  # (3, Kp, P, 2)
        # --- query initialisation
        self.hist_mlp = MLP(m * 5, c, c, 2)  # shared by agents and the ego
        self.hist_attn = AttentionBlock(c, cfg.num_heads, cfg.dropout)
        self.hist_age_embed = nn.Embedding(m + 1, c)
        self.motion_embed = nn.Parameter(torch.zeros(c))  # E_n, shared by every agent
        self.ego_embed = nn.Parameter(torch.randn(c) * 0.02)  # E_e
        self.anchor_mlp = MLP(t * 2, c, c, 2)
        # --- positional encodings
        self.pos_encoder = BEVPositionalEncoding(c, r, cfg.pe_temperature)
        self.curve_pe = CurvePositionalEncoding(c, cfg.map_sample_points, r)
        self.temporal_pe = TemporalPE(c, m, t)
        self.score_embed = nn.Linear(1, c)
        self.box_embed = MLP(8, c, c, 2)  # decoded box state of each instance (SparseDrive-style anchor embedding)
        self.ego_key_embed = nn.Parameter(torch.zeros(c))
        self.layers = nn.ModuleList(MotionLayer(cfg) for _ in range(cfg.motion_layers))
        self.traj_head = MLP(c, c, t * 2, 2)
        self.mode_head = nn.Linear(c, 1)
        # --- planning optimizer
        self.command_embed = nn.Embedding(NUM_COMMANDS, c)
        self.plan_anchor_mlp = MLP(cfg.plan_steps * 2, c, c, 2)
        self.prior_mlp = MLP(cfg.plan_steps * 2, c, c, 2)
        self.plan_layers = nn.ModuleList(PlanLayer(cfg) for _ in range(cfg.planning_layers))
        self.plan_head = MLP(c, c, cfg.plan_steps * 2, 2)
        self.plan_score_head = nn.Linear(c, 1)
        if cfg.plan_map_geometry:
            width = cfg.plan_steps * len(MAP_GEOMETRY_CLASSES) * MAP_GEOMETRY_FEATURES
            self.plan_map_encoder = MLP(width, c, c, 2)  # into the plan head, with the plan query
            self.plan_map_skip = nn.Linear(width, cfg.plan_steps * 2)  # and straight to the waypoints: quick to fit
            with torch.no_grad():  # the plans start as they were without it
                for last in (self.plan_map_encoder.net[-1], self.plan_map_skip):
                    last.weight.zero_()
                    last.bias.zero_()
        self.ear_head = MLP(2 * c, c, 6, 2)
        self.ego_status_head = MLP(c, c, NUM_EGO_STATUS, 2)
        for head in (self.traj_head, self.plan_head):
            with torch.no_grad():
                head.net[-1].weight.mul_(0.1)
                head.net[-1].bias.zero_()

    def _box_features(self, boxes: Tensor) -> Tensor:
        """(B, N, 7) boxes -> (B, N, 8) normalised x, y, sin, cos, log size, velocity."""
        r = self.config.perception_range_m
        return torch.cat(
            [boxes[..., 0:2] / r, torch.sin(boxes[..., 2:3]), torch.cos(boxes[..., 2:3]),
             torch.log(boxes[..., 3:5].clamp_min(0.1)), boxes[..., 5:7] / 10.0],
            -1,
        )

    def _history_features(self, hist_boxes: Tensor, hist_valid: Tensor, boxes: Tensor) -> Tensor:
        """(B, N, M, 7) history relative to the current box -> (B, N, M * 5)."""
        rel = frame_to_local(hist_boxes[..., 0:2], boxes[..., 0:2], boxes[..., 2])  # (B, N, M, 2)
        dyaw = hist_boxes[..., 2] - boxes[..., None, 2]
        f = torch.cat([rel / TRAJ_SCALE_M, torch.sin(dyaw)[..., None], torch.cos(dyaw)[..., None], torch.ones_like(dyaw)[..., None]], -1)
        f = f * hist_valid[..., None].to(f.dtype)
        return f.flatten(-2)

    @property
    def lane_snap(self) -> LaneSnapConfig:
        """The anchors' lane snap, from the config (which an inference option may replace)."""
        cfg = self.config
        return LaneSnapConfig(reach_m=cfg.plan_lane_snap_reach_m, full_snap_m=cfg.plan_lane_snap_full_m)

    def forward(self, inp: MotionInputs) -> MotionPlannerOutput:
        cfg = self.config
        b, n, c = inp.inst_queries.shape
        m, k, t = cfg.memory_frames, cfg.motion_modes, cfg.motion_steps
        boxes = inp.inst_boxes.detach()

        # ---- motion query initialisation: Q_n = MHCA(MLP(tau_h), [Q_d^c; Q_t^m]) + E_n
        h_i = self.hist_mlp(self._history_features(inp.hist_boxes, inp.hist_valid, boxes))  # (B, N, C)
        keys = torch.cat([inp.inst_queries[:, :, None], inp.hist_queries], 2).reshape(b * n, m + 1, c)
        key_pos = self.hist_age_embed.weight[None].expand(b * n, -1, -1)
        key_pad = torch.cat([torch.zeros_like(inp.hist_valid[..., :1]), ~inp.hist_valid], 2).reshape(b * n, m + 1)
        h_pi = self.hist_attn(h_i.reshape(b * n, 1, c), None, keys, key_pos, key_pad).view(b, n, c)
        box_feat = self.box_embed(self._box_features(boxes))  # (B, N, C)
        q_agents = h_pi + self.motion_embed + box_feat
        ego_box = boxes.new_zeros(b, 1, 7)  # the ego at the origin of its own frame
        ego_hist = torch.cat([inp.ego_hist[:, None], boxes.new_zeros(b, 1, m, 4)], -1)  # (B, 1, M, 7)
        h_e = self.hist_mlp(self._history_features(ego_hist, inp.ego_hist_valid[:, None], ego_box))
        q_ego = h_e + self.ego_embed  # (B, 1, C)
        q = torch.cat([q_agents, q_ego], 1)  # (B, R, C), R = N + 1, the ego last
        rows = n + 1

        row_xy = torch.cat([boxes[..., 0:2], boxes.new_zeros(b, 1, 2)], 1)  # (B, R, 2)
        row_yaw = torch.cat([boxes[..., 2], boxes.new_zeros(b, 1)], 1)  # (B, R)
        row_pad = torch.cat([inp.inst_pad, torch.zeros_like(inp.inst_pad[:, :1])], 1)

        anchors = self.agent_anchors  # (K, T, 2)
        anchor_emb = self.anchor_mlp((anchors / TRAJ_SCALE_M).flatten(-2))  # (K, C)
        x = q[:, :, None] + anchor_emb[None, None]  # (B, R, K, C)
        mode_pos = anchor_emb[None, None].expand(b, rows, k, c)
        anchors_e = local_to_frame(anchors[None, None].expand(b, rows, k, t, 2), row_xy[:, :, None], row_yaw[:, :, None])
        goal_pos = self.pos_encoder(anchors_e[..., -1, :])  # (B, R, K, C)
        temporal_pos = self.temporal_pe.current(anchors_e - row_xy[:, :, None, None])  # (B, R, K, C)
        row_pos = self.pos_encoder(row_xy)  # (B, R, C)
        score_feat = self.score_embed(inp.inst_scores.detach()[..., None]) + box_feat
        row_key_extra = torch.cat([score_feat, self.ego_key_embed.expand(b, 1, c)], 1)

        mem = torch.cat([inp.mem_motion_queries, inp.ego_mem_queries[:, None]], 1)  # (B, R, M, C)
        mem_traj = torch.cat([inp.mem_motion_traj, inp.ego_mem_traj[:, None]], 1)
        mem_pos = self.temporal_pe.memory(mem_traj)
        mem_pad = ~torch.cat([inp.mem_motion_valid, inp.ego_mem_valid[:, None]], 1)

        map_pts = inp.map_points.detach()
        map_kv = inp.map_queries + self.score_embed(inp.map_scores.detach()[..., None])
        map_pos = self.curve_pe(map_pts)

        for layer in self.layers:
            x = layer(x, mode_pos, temporal_pos, goal_pos, row_pos, row_pad, row_key_extra,
                      mem, mem_pos, mem_pad, map_kv, map_pos, inp.map_pad)

        # ---- decode: anchor + offset in each agent's frame, then to the ego frame
        delta = self.traj_head(x).view(b, rows, k, t, 2)
        local = anchors[None, None] + delta
        trajs = local_to_frame(local, row_xy[:, :, None], row_yaw[:, :, None])  # (B, R, K, T, 2)
        mode_logits = self.mode_head(x).squeeze(-1)  # (B, R, K)
        pooled = x.max(dim=2).values  # (B, R, C)
        agent_q, ego_q = pooled[:, :n], pooled[:, n]
        ego_modes_q = x[:, n]  # (B, K, C)
        ego_trajs = trajs[:, n]

        # ---- planning optimizer
        p = cfg.plan_steps
        kp = cfg.plan_modes
        pa = self.plan_anchors  # (3, Kp, P, 2)
        plan_q = (
            self.plan_anchor_mlp((pa / TRAJ_SCALE_M).flatten(-2))[None]
            + self.command_embed.weight[None, :, None]
            + ego_q[:, None, None]
        ).reshape(b, NUM_COMMANDS * kp, c)
        plan_pos = self.pos_encoder(pa[:, :, -1])[None].expand(b, -1, -1, -1).reshape(b, NUM_COMMANDS * kp, c)
        prior = ego_modes_q + self.prior_mlp((ego_trajs[:, :, :p].detach() / TRAJ_SCALE_M).flatten(-2))
        agents_kv = agent_q + score_feat
        for layer in self.plan_layers:
            plan_q = layer(plan_q, plan_pos, prior, agents_kv, row_pos[:, :n], inp.inst_pad, map_kv, map_pos, inp.map_pad)
        usable = ~inp.map_pad & (inp.map_scores.detach() > cfg.plan_map_min_score)  # decoded elements read
        if cfg.plan_map_geometry:  # at the head: added before the plan layers it was drowned out
            geometry = anchor_map_geometry(pa.reshape(NUM_COMMANDS * kp, p, 2), inp.map_points.detach(),
                                           inp.map_labels, usable, cfg.plan_map_reach_m).flatten(-2)  # (B, 3 Kp, P F)
            offsets = self.plan_head(plan_q + self.plan_map_encoder(geometry)) + self.plan_map_skip(geometry)
        else:
            offsets = self.plan_head(plan_q)  # (B, 3 Kp, P * 2)
        anchors = pa[None]  # (1, 3, Kp, P, 2)
        if cfg.plan_lane_snap:
            anchors = snap_waypoints(pa.reshape(NUM_COMMANDS * kp, p, 2), inp.map_points.detach(), inp.map_labels,
                                     usable, self.lane_snap).view(b, NUM_COMMANDS, kp, p, 2)
        plans = anchors + offsets.view(b, NUM_COMMANDS, kp, p, 2)
        plan_logits = self.plan_score_head(plan_q).view(b, NUM_COMMANDS, kp)

        ear = self.ear_head(torch.cat([agent_q + row_pos[:, :n], ego_q[:, None].expand(b, n, c)], -1)).view(b, n, 2, 3)
        ego_status = self.ego_status_head(ego_q)
        return MotionPlannerOutput(
            agent_trajs=trajs[:, :n], agent_mode_logits=mode_logits[:, :n], agent_queries=agent_q,
            ego_trajs=ego_trajs, ego_mode_logits=mode_logits[:, n], ego_query=ego_q,
            plans=plans, plan_logits=plan_logits, ear_logits=ear, ego_status=ego_status,
        )
