"""Sparse perception: one temporal decoder class, two instances (obstacles; map), and their heads.

Obstacles: Query = Concat(top-K_d scene memory queries, detection queries (proposed by the best-scored
sensor tokens, and learnable ones), track queries of the last frame); Memory = all scene-level obstacle
memory; Tokens = sensor tokens. Map: Query = Concat(top-K_o map memory queries, map queries (token
proposals, and learnable ones with class priors)); Memory = all scene-level map memory.
Heads: detection & tracking (class, box, yaw, size, velocity); piecewise-Bezier map head (control
points, S sampled points, class).
"""

from __future__ import annotations

import functools

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from sparsead.config import NUM_AGENT_CLASSES, NUM_MAP_CLASSES, SparseADConfig
from sparsead.geometry import piecewise_bezier_basis
from sparsead.layers import (
    MLP,
    gather_rows,
    AttentionBlock,
    BEVPositionalEncoding,
    DeformableSampling,
    CurvePositionalEncoding,
    sample_feature_map,
    FFNBlock,
    MotionAwareLayerNorm,
    inverse_sigmoid,
    normalize_xy,
)
from sparsead.memory import MemoryState
from sparsead.tokens import SensorTokens

FOCAL_PRIOR_BIAS = -math.log((1 - 0.01) / 0.01)  # initial score 0.01


@dataclass(frozen=True, eq=False)
class DetectionOutput:
    """Obstacle decoder + detection & tracking head. Nq = K_d + K_p + N_d + I queries, T sensor tokens,
    L decoder layers."""

    queries: Tensor  # (B, Nq, C)
    padding: Tensor  # (B, Nq) bool: query slot unused (empty memory entry, dead track slot)
    reference_xy: Tensor  # (B, Nq, 2) metres, the last layer's reference
    class_logits: Tensor  # (B, Nq, NUM_AGENT_CLASSES)
    box_reg: Tensor  # (B, Nq, 8) x_m, y_m, sin yaw, cos yaw, log length, log width, vx, vy
    boxes: Tensor  # (B, Nq, 7) x_m, y_m, yaw_rad, length_m, width_m, vx_mps, vy_mps
    scores: Tensor  # (B, Nq) max class probability, 0 for padding
    labels: Tensor  # (B, Nq) long AgentClass
    track_slot_start: int  # queries [track_slot_start:] are the I track slots
    layers: tuple[tuple[Tensor, Tensor], ...]  # (class_logits, box_reg) of every layer, the last included
    proposal_logits: Tensor  # (B, T, NUM_AGENT_CLASSES) token proposal scores
    proposal_index: Tensor  # (B, K_p) long, the tokens the proposal queries start from


@dataclass(frozen=True, eq=False)
class MapOutput:
    """Map decoder + piecewise-Bezier head. No = K_o + K_p + N_o queries, T sensor tokens, L layers."""

    queries: Tensor  # (B, No, C)
    padding: Tensor  # (B, No) bool
    class_logits: Tensor  # (B, No, NUM_MAP_CLASSES)
    prior_class: Tensor  # (B, No) long, decides the curve's pieces / degree
    control_points: Tensor  # (B, No, Kc, 2) metres
    control_valid: Tensor  # (B, No, Kc) bool
    points: Tensor  # (B, No, S, 2) metres, sampled on the curve
    scores: Tensor  # (B, No)
    labels: Tensor  # (B, No) long MapElementType
    layers: tuple[tuple[Tensor, Tensor], ...]  # (class_logits, points) of every layer, the last included
    proposal_logits: Tensor  # (B, T, NUM_MAP_CLASSES) token proposal scores
    proposal_index: Tensor  # (B, K_p) long


class TemporalDecoderLayer(nn.Module):
    """StreamPETR-style layer: self-attention over [queries; memory], token cross-attention, FFN. With
    `sampling` (a raster token source) the queries sample the BEV feature map around their references instead
    of attending to every token (`DeformableSampling`)."""

    def __init__(self, dim: int, heads: int, ffn_dim: int, dropout: float, sampling: DeformableSampling | None = None):
        super().__init__()
        self.temporal_attn = AttentionBlock(dim, heads, dropout)
        if sampling is None:
            self.token_attn = AttentionBlock(dim, heads, dropout)
        else:
            self.token_sampling = sampling
        self.ffn = FFNBlock(dim, ffn_dim, dropout)

    def forward(
        self, x: Tensor, x_pos: Tensor, x_pad: Tensor, mem: Tensor, mem_pos: Tensor, mem_pad: Tensor, tokens: SensorTokens,
        refs_m: Tensor | None = None,
    ) -> Tensor:
        """`refs_m` (B, Q, R, 2): each query's reference points in metres (read when it samples)."""
        kv = torch.cat([x, mem], 1)
        kv_pos = torch.cat([x_pos, mem_pos], 1)
        kv_pad = torch.cat([x_pad, mem_pad], 1)
        x = self.temporal_attn(x, x_pos, kv, kv_pos, kv_pad)
        if hasattr(self, "token_sampling"):
            if tokens.feature_map is None or refs_m is None:
                raise ValueError("a sampling decoder layer needs the tokens' feature map and the queries' references")
            x = self.token_sampling(x, x_pos, refs_m, tokens.feature_map)
        else:
            x = self.token_attn(x, x_pos, tokens.tokens, tokens.pos_embed, tokens.padding_mask)
        return self.ffn(x)


class TemporalDecoder(nn.Module):
    """Q^c = Temporal_Decoder(Query, Tokens, Memory); the same structure for obstacles and map. The
    callers run its layers one by one, refining their references between layers. `sampling_refs`: with a
    raster token source (`config.token_source`), the reference points each query samples around."""

    def __init__(self, dim: int, heads: int, ffn_dim: int, num_layers: int, dropout: float,
                 config: SparseADConfig | None = None, sampling_refs: int = 1):
        super().__init__()

        def sampling() -> DeformableSampling | None:
            if config is None or config.token_source != "raster":
                return None
            return DeformableSampling(dim, sampling_refs, config.raster_sampling_points, config.perception_range_m,
                                      config.raster_sampling_max_offset_m)

        self.layers = nn.ModuleList(TemporalDecoderLayer(dim, heads, ffn_dim, dropout, sampling())
                                    for _ in range(num_layers))


def _grid_points(n: int, lo: float = 0.1, hi: float = 0.9) -> Tensor:
    """n points on a regular grid in [lo, hi]^2 (row-major, truncated), shape (n, 2)."""
    side = max(1, math.ceil(math.sqrt(n)))
    g = torch.linspace(lo, hi, side) if side > 1 else torch.tensor([0.5])
    yy, xx = torch.meshgrid(g, g, indexing="ij")
    return torch.stack([xx.flatten(), yy.flatten()], -1)[:n]


def _memory_ages(m: int, k: int, device: torch.device) -> Tensor:
    """Age in frames of each flattened memory entry (frame index 0 is one frame old): (m * k,)."""
    return (torch.arange(m, device=device) + 1).repeat_interleave(k)


def select_token_proposals(logits: Tensor, padding: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """The k best-scored tokens: logits (B, T, NC), padding (B, T) bool -> index (B, k) long and valid
    (B, k) bool (False where fewer than k real tokens exist)."""
    score = torch.sigmoid(logits.detach()).max(-1).values.masked_fill(padding, -1.0)
    if score.shape[1] < k:  # fewer tokens than proposals: pad with padding tokens
        score = torch.cat([score, score.new_full((score.shape[0], k - score.shape[1]), -2.0)], 1)
    top = score.topk(k, dim=1)
    index = top.indices.clamp_max(logits.shape[1] - 1)
    return index, top.values > -0.5


def anchor_tracks(track_xy: Tensor, track_valid: Tensor, token_xy: Tensor, token_ok: Tensor,
                  gate_m: float) -> tuple[Tensor, Tensor]:
    """The token each live track anchors on: the nearest `token_ok` one within `gate_m` of its predicted
    position. (B, I, 2), (B, I) bool, (B, T, 2), (B, T) bool -> token index (B, I) long and anchored
    (B, I) bool. A track re-anchored on the evidence every frame cannot drift off its object while the
    sensor sees it (its own extrapolation, trusted alone, does)."""
    if token_xy.shape[1] == 0:
        zeros = torch.zeros(track_xy.shape[:2], dtype=torch.long, device=track_xy.device)
        return zeros, zeros.bool()
    distance = torch.cdist(track_xy, token_xy).masked_fill(~token_ok[:, None], float("inf"))  # (B, I, T)
    nearest = distance.min(-1)
    return nearest.indices, track_valid & (nearest.values <= gate_m)


def _prior_bias(layer: nn.Linear) -> nn.Linear:
    nn.init.constant_(layer.bias, FOCAL_PRIOR_BIAS)
    return layer


class ObstaclePerception(nn.Module):
    """Obstacle temporal decoder + detection & tracking head.

    Queries: the top-K_d scene memory queries, K_p queries proposed by the sensor tokens that score best
    as objects (two-stage DETR query selection: content from the token, reference at its position),
    N_d learnable queries, and the I track slots. Every layer is decoded by the shared heads and its
    centres become the next layer's references (iterative refinement; each layer is supervised)."""

    def __init__(self, config: SparseADConfig):
        super().__init__()
        self.config = config
        c, r = config.embed_dim, config.perception_range_m
        self.decoder = TemporalDecoder(c, config.num_heads, config.ffn_dim, config.det_decoder_layers, config.dropout,
                                       config, sampling_refs=1)
        self.proposal_head = _prior_bias(nn.Linear(c, NUM_AGENT_CLASSES))
        self.proposal_proj = MLP(c, c, c, 2)
        self.query_embed = nn.Embedding(config.det_num_queries, c)
        # learnable reference points (logits of the normalised BEV position)
        self.reference_logits = nn.Parameter(inverse_sigmoid(torch.rand(config.det_num_queries, 2) * 0.9 + 0.05))
        self.pos_encoder = BEVPositionalEncoding(c, r, config.pe_temperature)
        self.memory_mln = MotionAwareLayerNorm(c, config.memory_frames + 1)
        self.age_embed = nn.Embedding(config.memory_frames + 2, c)
        self.track_embed = nn.Parameter(torch.zeros(c))  # marks track queries
        self.cls_head = _prior_bias(nn.Linear(c, NUM_AGENT_CLASSES))
        self.reg_head = MLP(c, c, 8, 2)
        with torch.no_grad():
            last = self.reg_head.net[-1]
            last.weight.mul_(0.1)
            last.bias.zero_()
            last.bias[3] = 1.0  # cos yaw
            last.bias[4] = math.log(4.5)
            last.bias[5] = math.log(1.9)

    def _decode(self, x: Tensor, ref_xy: Tensor) -> tuple[Tensor, Tensor]:
        """Queries (B, Q, C) at references (B, Q, 2) -> class logits (B, Q, NC), box regression (B, Q, 8)."""
        r = self.config.perception_range_m
        reg = self.reg_head(x)
        centre = torch.sigmoid(inverse_sigmoid(normalize_xy(ref_xy, r)) + reg[..., 0:2]) * 2.0 * r - r
        return self.cls_head(x), torch.cat([centre, reg[..., 2:]], -1)

    def forward(
        self, tokens: SensorTokens, state: MemoryState, track_valid: Tensor, track_queries: Tensor, track_xy: Tensor
    ) -> DetectionOutput:
        """track_valid (B, I) bool, track_queries (B, I, C), track_xy (B, I, 2): the (possibly
        augmented) track queries of the last frame and their predicted positions."""
        cfg = self.config
        b = state.batch_size
        m, kd = cfg.memory_frames, cfg.det_memory_topk
        dev = track_xy.device
        r = cfg.perception_range_m

        # scene-level memory as keys
        ages = _memory_ages(m, kd, dev)  # (M*Kd,)
        mem_q = self.memory_mln(state.det_queries.reshape(b, m * kd, -1), ages.expand(b, -1))
        mem_xy = state.det_xy.reshape(b, m * kd, 2)
        mem_pos = self.pos_encoder(mem_xy) + self.age_embed(ages)[None]
        mem_pad = ~state.det_valid.reshape(b, m * kd)

        # Track slots anchor on the object-like token nearest their extrapolated position and read its features;
        # a token taken by a track is not proposed again (one query per tracked object).
        prop_logits = self.proposal_head(tokens.tokens)
        objectness = torch.sigmoid(prop_logits.detach()).max(-1).values.masked_fill(tokens.padding_mask, 0.0)
        anchor, anchored = anchor_tracks(track_xy, track_valid, tokens.positions,
                                         objectness > cfg.track_anchor_min_score, cfg.track_anchor_gate_m)
        track_xy = torch.where(anchored[..., None], gather_rows(tokens.positions, anchor), track_xy)
        # Only the tokens that become queries are projected (a few dozen of hundreds).
        anchor_q = self.proposal_proj(gather_rows(tokens.tokens, anchor))
        trk_q = track_queries + self.track_embed + anchor_q * anchored[..., None]
        taken = torch.zeros_like(tokens.padding_mask).scatter(1, anchor, anchored)
        # queries: top-K_d of the newest memory frame (stored sorted), token proposals, learnable, track slots
        prop_index, prop_valid = select_token_proposals(prop_logits, tokens.padding_mask | taken, cfg.det_token_proposals)
        prop_q = self.proposal_proj(gather_rows(tokens.tokens, prop_index))
        prop_xy = gather_rows(tokens.positions, prop_index)
        learn_q = self.query_embed.weight[None].expand(b, -1, -1)
        learn_xy = ((torch.sigmoid(self.reference_logits) * 2.0 - 1.0) * r)[None].expand(b, -1, -1)
        learn_pad = torch.zeros(b, cfg.det_num_queries, dtype=torch.bool, device=dev)
        x = torch.cat([mem_q[:, :kd], prop_q, learn_q, trk_q], 1)
        ref_xy = torch.cat([state.det_xy[:, 0], prop_xy, learn_xy, track_xy], 1)
        pad = torch.cat([~state.det_valid[:, 0], ~prop_valid, learn_pad, ~track_valid], 1)

        layers = []
        for layer in self.decoder.layers:
            x = layer(x, self.pos_encoder(ref_xy), pad, mem_q, mem_pos, mem_pad, tokens, ref_xy[:, :, None])
            logits, box_reg = self._decode(x, ref_xy)
            layers.append((logits, box_reg))
            last_ref, ref_xy = ref_xy, box_reg[..., 0:2].detach()
        yaw = torch.atan2(box_reg[..., 2], box_reg[..., 3])
        size = torch.exp(box_reg[..., 4:6].clamp(-3.0, 4.0))
        boxes = torch.cat([box_reg[..., 0:2], yaw[..., None], size, box_reg[..., 6:8]], -1)
        scores, labels = torch.sigmoid(logits).max(-1)
        scores = scores.masked_fill(pad, 0.0)
        return DetectionOutput(
            queries=x, padding=pad, reference_xy=last_ref, class_logits=logits, box_reg=box_reg, boxes=boxes,
            scores=scores, labels=labels, track_slot_start=cfg.track_slot_start, layers=tuple(layers),
            proposal_logits=prop_logits, proposal_index=prop_index,
        )


def apply_basis(basis: Tensor, points: Tensor) -> Tensor:
    """(B, N, S, K) weights and (B, N, K, 2) points -> (B, N, S, 2), each row's weighted sums of its own
    points. A broadcast multiply and sum: B * N products of (S x K) @ (K x 2) are too small for a
    batched matmul to pay on the CPU."""
    return (basis[..., None] * points[:, :, None]).sum(-2)


@functools.lru_cache(maxsize=8)  # a pure function of a frozen config: built once, not at every act
def class_bezier_bases(config: SparseADConfig, num_points: int) -> Tensor:
    """(NUM_MAP_CLASSES, num_points, Kc) piecewise Bezier basis of each map class (read-only: shared)."""
    return torch.stack([
        piecewise_bezier_basis(p, d, num_points, config.max_control_points)
        for p, d in zip(config.bezier_pieces_per_class, config.bezier_degree_per_class)
    ])


REFINE_RELATIVE_SCALE_M = 5.0  # token positions relative to a curve point are divided by this
REFINE_PADDING_FAR_M = 1.0e4  # where padding tokens sit for the neighbour search (beyond any real token)


class MapPointRefinement(nn.Module):
    """Every point sampled on a map query's curve attends to its `k` nearest sensor tokens (their
    features and where they lie relative to the point) and regresses how far to move, within
    `max_offset_m`: the sparse counterpart of sampling features around a reference point, which a single
    query vector attending to all tokens cannot do to sub-metre precision.

    One attention head over a handful of keys, half as wide as the queries: keys and values are
    projected once per token, then gathered for each point (a generic attention block over thousands
    of tiny sequences costs ten times as much; this is bound by memory traffic)."""

    RELATIVE_HIDDEN = 16  # width of the relative-position encoder's hidden layer

    def __init__(self, dim: int, num_points: int, k: int, max_offset_m: float, range_m: float = 51.2):
        super().__init__()
        self.k, self.max_offset_m, self.range_m = k, max_offset_m, range_m
        width = max(dim // 2, 8)
        self.query = nn.Linear(dim, width)
        self.point_embed = nn.Embedding(num_points, dim)
        self.key = nn.Linear(dim, width)
        self.value = nn.Linear(dim, width)
        self.relative_pe = MLP(2, self.RELATIVE_HIDDEN, width, 2)
        self.out = nn.Linear(width, dim)
        self.norm = nn.LayerNorm(dim)
        self.offset_head = MLP(dim, dim, 2, 2)
        with torch.no_grad():
            self.offset_head.net[-1].weight.mul_(0.1)
            self.offset_head.net[-1].bias.zero_()

    def _ring_offsets_m(self, feature_map: Tensor, like: Tensor) -> Tensor:
        """(k, 2) metres: the point itself and k - 1 locations evenly on a circle of half a feature cell around it."""
        cell_m = 0.5 * 2.0 * self.range_m / feature_map.shape[-1]
        angles = torch.arange(self.k - 1, device=like.device, dtype=like.dtype) * (2.0 * math.pi / max(self.k - 1, 1))
        ring = torch.stack([torch.cos(angles), torch.sin(angles)], -1) * cell_m
        return torch.cat([ring.new_zeros(1, 2), ring], 0)

    def forward(self, queries: Tensor, points: Tensor, tokens: SensorTokens) -> Tensor:
        """queries (B, No, C), points (B, No, S, 2) metres -> offsets (B, No, S, 2) metres. With a raster
        source's feature map, the point's k neighbours are not searched among the tokens but sampled on the
        map: at the point and around it on a ring of half a cell (`_ring_offsets_m`), a cost that does not grow
        with the map."""
        b, no, s, _ = points.shape
        c, width = queries.shape[-1], self.key.out_features
        flat = points.reshape(b, no * s, 2)
        if tokens.feature_map is not None:
            ring = self._ring_offsets_m(tokens.feature_map, flat)  # (k, 2)
            where = flat[:, :, None] + ring  # (B, P, k, 2)
            features = sample_feature_map(tokens.feature_map, where, self.range_m)  # (B, P, k, C)
            k = ring.shape[0]
            near_padding = torch.zeros(b, no * s, k, dtype=torch.bool, device=flat.device)
            rel = self.relative_pe((ring / REFINE_RELATIVE_SCALE_M)[None, None].expand(b, no * s, -1, -1))
            keys, values = self.key(features) + rel, self.value(features) + rel
        else:
            # Padding tokens are moved far away rather than their (P, T) distances filled afterwards: the
            # same neighbours, one pass over the distances fewer; a padding neighbour is masked below.
            searched = tokens.positions.masked_fill(tokens.padding_mask[..., None], REFINE_PADDING_FAR_M)
            distance = torch.cdist(flat, searched)
            k = min(self.k, distance.shape[-1])
            near = distance.topk(k, dim=-1, largest=False)  # (B, P, k), P = No * S
            index = near.indices.reshape(b, no * s * k)
            near_padding = torch.gather(tokens.padding_mask, 1, index).view(b, no * s, k)
            relative = (gather_rows(tokens.positions, index).view(b, no * s, k, 2) - flat[:, :, None]) / REFINE_RELATIVE_SCALE_M
            rel = self.relative_pe(relative)  # (B, P, k, C)
            keys = gather_rows(self.key(tokens.tokens), index).view(b, no * s, k, width) + rel
            values = gather_rows(self.value(tokens.tokens), index).view(b, no * s, k, width) + rel
        content = (queries[:, :, None] + self.point_embed.weight[None, None]).reshape(b, no * s, c)
        # Broadcast multiply-and-sum over the k neighbours: as einsums these are thousands of 1 x k matrix
        # products, which a batched matmul runs several times slower on the CPU.
        logits = (self.query(content)[:, :, None] * keys).sum(-1) / math.sqrt(width)
        weights = torch.softmax(logits.masked_fill(near_padding, -1e9), dim=-1)
        attended = (weights[..., None] * values).sum(2)
        x = self.norm(content + self.out(attended))
        return torch.tanh(self.offset_head(x)).view(b, no, s, 2) * self.max_offset_m


class MapPerception(nn.Module):
    """Map temporal decoder + piecewise-Bezier map head.

    Queries: the top-K_o map memory queries, K_p queries proposed by the sensor tokens that score best as
    the middle of a map element (their class, from the proposal head, picks the curve's pieces), and a
    few learnable queries per class. Each layer refines the control points of the last (on the logit
    scale, as deformable DETR refines boxes) and the next layer's queries are placed by the Curve PE of
    the points sampled on them."""

    def __init__(self, config: SparseADConfig):
        super().__init__()
        self.config = config
        c, r = config.embed_dim, config.perception_range_m
        self.decoder = TemporalDecoder(c, config.num_heads, config.ffn_dim, config.map_decoder_layers, config.dropout,
                                       config, sampling_refs=config.map_sample_points)
        self.proposal_head = _prior_bias(nn.Linear(c, NUM_MAP_CLASSES))
        self.proposal_proj = MLP(c, c, c, 2)
        n = sum(config.map_queries_per_class)
        self.query_embed = nn.Embedding(n, c)
        self.class_embed = nn.Embedding(NUM_MAP_CLASSES, c)
        prior = torch.cat([torch.full((k,), i, dtype=torch.long) for i, k in enumerate(config.map_queries_per_class)])
        self.register_buffer("query_prior_class", prior, persistent=False)
        # map queries "uniformly scattered on the driving plane": a grid per class
        refs = torch.cat([_grid_points(k) for k in config.map_queries_per_class]) if n else torch.zeros(0, 2)
        self.reference_logits = nn.Parameter(inverse_sigmoid(refs))
        self.pos_encoder = BEVPositionalEncoding(c, r, config.pe_temperature)
        self.curve_pe = CurvePositionalEncoding(c, config.map_sample_points, r)
        self.memory_mln = MotionAwareLayerNorm(c, config.memory_frames + 1)
        self.age_embed = nn.Embedding(config.memory_frames + 2, c)
        kc = config.max_control_points
        self.cls_head = _prior_bias(nn.Linear(c, NUM_MAP_CLASSES))
        self.ctrl_head = MLP(c, c, kc * 2, 2)
        with torch.no_grad():
            self.ctrl_head.net[-1].weight.mul_(0.1)
            self.ctrl_head.net[-1].bias.zero_()
        basis = class_bezier_bases(config, config.map_sample_points).clone()  # (NUM_MAP_CLASSES, S, Kc)
        self.register_buffer("bezier_basis", basis, persistent=False)
        n_ctrl = torch.tensor([p * d + 1 for p, d in zip(config.bezier_pieces_per_class, config.bezier_degree_per_class)])
        self.register_buffer("ctrl_valid_table", torch.arange(kc)[None] < n_ctrl[:, None], persistent=False)
        # Least-squares (min-norm) control point change that moves the sampled points by given offsets.
        self.register_buffer("basis_pinv", torch.stack([torch.linalg.pinv(bs) for bs in basis]), persistent=False)
        self.refinements = nn.ModuleList(
            MapPointRefinement(c, config.map_sample_points, config.map_refine_neighbours, config.map_refine_max_offset_m,
                               config.perception_range_m)
            for _ in range(config.map_decoder_layers if config.map_refine_neighbours > 0 else 0))

    def sample_curves(self, control_points: Tensor, prior_class: Tensor, num_points: int) -> Tensor:
        """Points (B, No, num_points, 2) evenly spaced in the curve parameter on each query's piecewise Bezier
        curve (control points (B, No, Kc, 2), classes (B, No) long): denser than the S used downstream."""
        basis = class_bezier_bases(self.config, num_points).to(control_points)
        return apply_basis(basis[prior_class], control_points)

    def forward(self, tokens: SensorTokens, state: MemoryState) -> MapOutput:
        cfg = self.config
        b = state.batch_size
        m, ko = cfg.memory_frames, cfg.map_memory_topk
        dev = state.map_points.device
        r = cfg.perception_range_m
        kc = cfg.max_control_points

        ages = _memory_ages(m, ko, dev)
        mem_q = self.memory_mln(state.map_queries.reshape(b, m * ko, -1), ages.expand(b, -1))
        mem_pts = state.map_points.reshape(b, m * ko, cfg.map_sample_points, 2)
        mem_pos = self.curve_pe(mem_pts) + self.age_embed(ages)[None]
        mem_pad = ~state.map_valid.reshape(b, m * ko)

        prop_logits = self.proposal_head(tokens.tokens)
        prop_index, prop_valid = select_token_proposals(prop_logits, tokens.padding_mask, cfg.map_token_proposals)
        prop_class = gather_rows(prop_logits.detach(), prop_index).argmax(-1)
        prop_q = self.proposal_proj(gather_rows(tokens.tokens, prop_index))
        prop_xy = gather_rows(tokens.positions, prop_index)
        n = sum(cfg.map_queries_per_class)
        learn_cls = self.query_prior_class[None].expand(b, -1)
        learn_q = self.query_embed.weight[None].expand(b, -1, -1)
        learn_xy = ((torch.sigmoid(self.reference_logits) * 2.0 - 1.0) * r)[None].expand(b, -1, -1)
        learn_pad = torch.zeros(b, n, dtype=torch.bool, device=dev)
        prior = torch.cat([state.map_classes[:, 0], prop_class, learn_cls], 1)
        x = torch.cat([mem_q[:, :ko], prop_q, learn_q], 1) + self.class_embed(prior)
        ref_xy = torch.cat([state.map_points[:, 0].mean(dim=2), prop_xy, learn_xy], 1)
        pad = torch.cat([~state.map_valid[:, 0], ~prop_valid, learn_pad], 1)
        basis = self.bezier_basis[prior]  # (B, No, S, Kc)

        pinv = self.basis_pinv[prior]  # (B, No, Kc, S)
        ctrl_logits = inverse_sigmoid(normalize_xy(ref_xy, r))[:, :, None].expand(-1, -1, kc, -1)
        query_pos = self.pos_encoder(ref_xy)
        refs = ref_xy[:, :, None].expand(-1, -1, cfg.map_sample_points, -1)  # where a raster source is sampled
        layers = []
        for i, layer in enumerate(self.decoder.layers):
            x = layer(x, query_pos, pad, mem_q, mem_pos, mem_pad, tokens, refs)
            ctrl = torch.sigmoid(ctrl_logits + self.ctrl_head(x).view(b, -1, kc, 2)) * 2.0 * r - r
            if i < len(self.refinements):  # move the sampled points onto the tokens near them
                offsets = self.refinements[i](x, apply_basis(basis, ctrl).detach(), tokens)
                ctrl = ctrl + apply_basis(pinv, offsets)
            points = apply_basis(basis, ctrl)
            logits = self.cls_head(x)
            layers.append((logits, points))
            ctrl_logits = inverse_sigmoid(normalize_xy(ctrl.detach(), r))
            query_pos = self.curve_pe(points.detach())
            refs = points.detach()
        scores, labels = torch.sigmoid(logits).max(-1)
        scores = scores.masked_fill(pad, 0.0)
        return MapOutput(
            queries=x, padding=pad, class_logits=logits, prior_class=prior, control_points=ctrl,
            control_valid=self.ctrl_valid_table[prior], points=points, scores=scores, labels=labels,
            layers=tuple(layers), proposal_logits=prop_logits, proposal_index=prop_index,
        )


def augment_track_queries(
    valid: Tensor, queries: Tensor, xy: Tensor, config: SparseADConfig, generator: torch.Generator
) -> tuple[Tensor, Tensor, Tensor]:
    """Training augmentation of track queries (paper: drop p=0.5, approximate negative p=0.2).

    Drops live track queries at random; with probability p per batch element copies its first live
    track query into its last free slot with the position jittered (an approximate negative sample).
    valid (B, I) bool, queries (B, I, C), xy (B, I, 2) -> the same, augmented.
    """
    b, i = valid.shape
    dev = valid.device
    keep = torch.rand(b, i, generator=generator).to(dev) >= config.track_query_drop_prob
    new_valid = valid & keep
    fp = (torch.rand(b, generator=generator) < config.track_query_false_positive_prob).to(dev)
    jitter = (torch.randn(b, 2, generator=generator) * config.track_query_false_positive_jitter_m).to(dev)
    src = valid.to(torch.int8).argmax(1)  # first live slot
    dst = i - 1 - (~valid).flip(1).to(torch.int8).argmax(1)  # last free slot
    rows = torch.nonzero(fp & valid.any(1) & (~valid).any(1)).flatten()
    queries, xy = queries.clone(), xy.clone()
    queries[rows, dst[rows]] = queries[rows, src[rows]]
    xy[rows, dst[rows]] = xy[rows, src[rows]] + jitter[rows].to(xy.dtype)
    new_valid[rows, dst[rows]] = True
    return new_valid, queries, xy
