"""Building blocks shared by the decoders: MLP, masked attention, positional encodings, MLN.

Padding masks follow PyTorch's `key_padding_mask` convention: a bool tensor, True = padding.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class MLP(nn.Module):
    """Linear-ReLU stack: in -> hidden (x num_layers-1) -> out."""

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int, num_layers: int = 2):
        super().__init__()
        dims = [in_dim] + [hidden_dim] * (num_layers - 1) + [out_dim]
        layers: list[nn.Module] = []
        for i in range(num_layers):
            layers.append(nn.Linear(dims[i], dims[i + 1]))
            if i < num_layers - 1:
                layers.append(nn.ReLU(inplace=True))
        self.net = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class MultiHeadAttention(nn.Module):
    """Multi-head attention that honours a key padding mask and survives all-padded rows.

    A query whose keys are all padding gets a zero output (not NaN), so an empty memory or an
    empty scene is harmless.
    """

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0):
        super().__init__()
        self.num_heads = num_heads
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)
        self.dropout = dropout

    def forward(self, query: Tensor, key: Tensor, value: Tensor, key_padding_mask: Tensor | None = None) -> Tensor:
        """query (N, Lq, C), key/value (N, Lk, C), key_padding_mask (N, Lk) bool -> (N, Lq, C)."""
        n, lq, c = query.shape
        lk = key.shape[1]
        h = self.num_heads
        q = self.q_proj(query).view(n, lq, h, c // h).transpose(1, 2)
        k = self.k_proj(key).view(n, lk, h, c // h).transpose(1, 2)
        v = self.v_proj(value).view(n, lk, h, c // h).transpose(1, 2)
        attn_mask = None
        any_valid = None
        if key_padding_mask is not None:
            valid = ~key_padding_mask  # (N, Lk)
            any_valid = valid.any(dim=-1)  # (N,)
            # Rows with no valid key attend everywhere (finite) and are zeroed below.
            valid = valid | ~any_valid[:, None]
            attn_mask = valid[:, None, None, :]  # (N, 1, 1, Lk)
        p = self.dropout if self.training else 0.0
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask, dropout_p=p)
        out = out.transpose(1, 2).reshape(n, lq, c)
        out = self.out_proj(out)
        if any_valid is not None:
            out = out * any_valid[:, None, None].to(out.dtype)
        return out


class AttentionBlock(nn.Module):
    """Post-norm residual attention: x = LN(x + Attn(x + pos_q, kv + pos_k, kv))."""

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0):
        super().__init__()
        self.attn = MultiHeadAttention(dim, num_heads, dropout)
        self.norm = nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)

    def forward(
        self,
        x: Tensor,
        x_pos: Tensor | None,
        kv: Tensor,
        kv_pos: Tensor | None,
        key_padding_mask: Tensor | None = None,
    ) -> Tensor:
        q = x if x_pos is None else x + x_pos
        k = kv if kv_pos is None else kv + kv_pos
        return self.norm(x + self.drop(self.attn(q, k, kv, key_padding_mask)))


class FFNBlock(nn.Module):
    """Post-norm residual feed-forward."""

    def __init__(self, dim: int, hidden: int, dropout: float = 0.0):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(hidden, dim))
        self.norm = nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.norm(x + self.drop(self.net(x)))


def sine_embed(values: Tensor, num_feats: int, temperature: float = 10000.0) -> Tensor:
    """(..., D) values in [0, 1] -> (..., D * num_feats) sine/cosine features (num_feats even)."""
    scale = 2.0 * math.pi
    dim_t = torch.arange(num_feats // 2, dtype=values.dtype, device=values.device)
    dim_t = temperature ** (2.0 * dim_t / num_feats)
    x = values[..., None] * scale / dim_t  # (..., D, F/2)
    emb = torch.cat([x.sin(), x.cos()], dim=-1)  # (..., D, F)
    return emb.flatten(-2)


def normalize_xy(xy_m: Tensor, range_m: float) -> Tensor:
    """Ego-frame metres in [-R, R] -> [0, 1] (values outside are clamped softly by the caller)."""
    return (xy_m / range_m + 1.0) * 0.5


class BEVPositionalEncoding(nn.Module):
    """CMT-style BEV PE: sine features of the normalised (x, y) followed by an MLP."""

    def __init__(self, dim: int, range_m: float, temperature: float = 10000.0):
        super().__init__()
        self.range_m = range_m
        self.temperature = temperature
        self.num_feats = dim // 2
        self.mlp = MLP(dim, dim, dim, 2)

    def forward(self, xy_m: Tensor) -> Tensor:
        """(..., 2) metres -> (..., C)."""
        u = normalize_xy(xy_m, self.range_m).clamp(-0.5, 1.5)
        return self.mlp(sine_embed(u, self.num_feats, self.temperature))


class CurvePositionalEncoding(nn.Module):
    """The paper's Curve PE: an MLP over the flattened, normalised points sampled on a curve."""

    def __init__(self, dim: int, num_points: int, range_m: float):
        super().__init__()
        self.range_m = range_m
        self.mlp = MLP(num_points * 2, dim, dim, 2)

    def forward(self, points_m: Tensor) -> Tensor:
        """(..., S, 2) metres -> (..., C)."""
        return self.mlp((points_m / self.range_m).flatten(-2))


class MotionAwareLayerNorm(nn.Module):
    """MLN (StreamPETR) conditioned on the age of a memory entry only.

    StreamPETR also feeds the ego pose; here the condition is the frame age alone so that no ego
    motion reaches the queries (the planner must not see ego status).
    """

    def __init__(self, dim: int, max_age: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False)
        self.age_embed = nn.Embedding(max_age + 1, dim)
        self.gamma = nn.Linear(dim, dim)
        self.beta = nn.Linear(dim, dim)
        nn.init.zeros_(self.gamma.weight)
        nn.init.zeros_(self.gamma.bias)
        nn.init.zeros_(self.beta.weight)
        nn.init.zeros_(self.beta.bias)

    def forward(self, x: Tensor, age: Tensor) -> Tensor:
        """x (..., C), age (...) long frames -> (..., C)."""
        e = self.age_embed(age)
        return self.norm(x) * (1.0 + self.gamma(e)) + self.beta(e)


def inverse_sigmoid(x: Tensor, eps: float = 1e-4) -> Tensor:
    x = x.clamp(eps, 1.0 - eps)
    return torch.log(x / (1.0 - x))


INDEX_SELECT_MIN_ROWS = 256  # from this many gathered rows, one index_select beats torch.gather (measured)


def gather_rows(x: Tensor, index: Tensor) -> Tensor:
    """x (B, N, ...) and index (B, K) long -> (B, K, ...): the same values either way, by the faster
    kernel for the size (torch.gather of an expanded index for a few rows, an index_select of the
    flattened batch for many: several times faster at the refinement's and training's sizes)."""
    if index.numel() < INDEX_SELECT_MIN_ROWS or x.dim() < 3:
        view = index.shape + (1,) * (x.dim() - 2)
        return torch.gather(x, 1, index.view(view).expand(index.shape + x.shape[2:]))
    b, n = x.shape[:2]
    flat = (index + torch.arange(b, device=index.device)[:, None] * n).reshape(-1)
    return x.reshape((b * n,) + x.shape[2:]).index_select(0, flat).view(index.shape + x.shape[2:])


def sample_feature_map(feature_map: Tensor, locations_m: Tensor, range_m: float) -> Tensor:
    """Bilinear samples of a BEV feature map (B, C, h, w) over the ego-frame square [-range_m, range_m]^2
    (row 0 the far front, column 0 the far left, as `envs.render`'s raster) at locations (B, Q, N, 2)
    metres -> (B, Q, N, C), zeros off the map."""
    grid = torch.stack([-locations_m[..., 1], -locations_m[..., 0]], -1) / range_m  # (x: column, y: row)
    sampled = F.grid_sample(feature_map, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return sampled.permute(0, 2, 3, 1)  # (B, C, Q, N) -> (B, Q, N, C)


class DeformableSampling(nn.Module):
    """Sparse feature aggregation on a bird's-eye feature map (the paper's sampling around anchors, with BEV
    features in place of camera features): each query samples `points` locations around each of its R
    reference points (learned offsets of at most `max_offset_m`), bilinearly, and adds their weighted sum
    (softmax weights, learned per query) to itself, post-norm as `AttentionBlock`. Its cost grows with the
    queries and points, not with the map's size.

    The map covers the ego-frame square [-range_m, range_m]^2 as `envs.render` lays out a raster: row 0 is
    the far front (x = +range_m), column 0 the far left (y = +range_m)."""

    def __init__(self, dim: int, refs: int, points: int, range_m: float, max_offset_m: float):
        super().__init__()
        self.refs, self.points, self.range_m, self.max_offset_m = refs, points, range_m, max_offset_m
        self.offsets = nn.Linear(dim, refs * points * 2)
        self.weights = nn.Linear(dim, refs * points)
        self.out = nn.Linear(dim, dim)
        self.norm = nn.LayerNorm(dim)
        with torch.no_grad():  # start at the references themselves, weighted alike
            self.offsets.weight.zero_()
            self.offsets.bias.zero_()
            self.weights.weight.zero_()
            self.weights.bias.zero_()

    def locations(self, query: Tensor, refs_m: Tensor) -> Tensor:
        """query (B, Q, C), refs_m (B, Q, R, 2) -> sampling locations (B, Q, R, P, 2), ego-frame metres."""
        b, q, r, _ = refs_m.shape
        offsets = torch.tanh(self.offsets(query)).view(b, q, r, self.points, 2) * self.max_offset_m
        return refs_m[:, :, :, None] + offsets

    def sample(self, feature_map: Tensor, locations_m: Tensor) -> Tensor:
        """feature_map (B, C, h, w), locations (B, Q, N, 2) metres -> (B, Q, N, C), zeros outside the map."""
        return sample_feature_map(feature_map, locations_m, self.range_m)

    def forward(self, x: Tensor, x_pos: Tensor | None, refs_m: Tensor, feature_map: Tensor) -> Tensor:
        """x (B, Q, C), refs_m (B, Q, R, 2) metres, feature_map (B, C, h, w) -> (B, Q, C)."""
        query = x if x_pos is None else x + x_pos
        b, q, r, _ = refs_m.shape
        loc = self.locations(query, refs_m).reshape(b, q, r * self.points, 2)
        features = self.sample(feature_map, loc)  # (B, Q, R P, C)
        weights = torch.softmax(self.weights(query), dim=-1)  # (B, Q, R P)
        return self.norm(x + self.out((weights[..., None] * features).sum(2)))
