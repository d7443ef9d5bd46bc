"""Sensor tokens: the swappable front end of SparseAD.

A `TokenSource` turns a batch of observations into sensor tokens F_t with positional encodings
and a padding mask. `GroundTruthTokenSource` builds them from the simulator's ground truth (one
token per observed agent, one per kept map polyline point, BEV PE), with configurable noise,
drop-out, false positives and range. A rendered-view image encoder plugs in behind the same
protocol later (image features + 3D PE instead).

Noise is set through the source's public API (`TokenNoise`, `GroundTruthTokenSource.noise` and
`set_noise`), which starts from the config's `noise_*` fields (the checkpoint's), so a policy never
reaches into the source's config to degrade its perception (`sparsead-degraded` does it this way).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Protocol, runtime_checkable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sparsead.config import NUM_AGENT_CLASSES, NUM_MAP_CLASSES, SparseADConfig
from sparsead.layers import MLP, BEVPositionalEncoding

NUM_TRAFFIC_LIGHT_STATES = 4  # envs.scene.TrafficLight
AGENT_TOKEN_FEATURES = 8 + NUM_AGENT_CLASSES  # x, y, sin, cos, log l, log w, vx, vy, class
MAP_TOKEN_FEATURES = 5 + NUM_MAP_CLASSES + NUM_TRAFFIC_LIGHT_STATES  # x, y, dir x, dir y, u, type, light


@dataclass(frozen=True, eq=False)
class SensorTokens:
    """Sensor tokens of one batch."""

    tokens: Tensor  # (B, T, C) features
    pos_embed: Tensor  # (B, T, C) positional encoding
    padding_mask: Tensor  # (B, T) bool, True = padding (no token)
    positions: Tensor  # (B, T, 2) BEV position of each token, ego frame, metres (0 for padding): where a
    # query proposed from a token starts
    feature_map: Tensor | None = None  # (B, C, h, w) a raster source's BEV features, which the decoders sample


def compact_tokens(tokens: SensorTokens) -> SensorTokens:
    """The real tokens first (in their order), and only as many slots as the fullest batch element
    needs: the observation's fixed-size padding (most map slots on a highway) costs attention nothing."""
    order = torch.argsort(tokens.padding_mask.to(torch.int8), dim=1, stable=True)
    keep = max(int((~tokens.padding_mask).sum(1).max()), 1) if tokens.padding_mask.numel() else 1
    index = order[:, :keep]

    def take(x: Tensor) -> Tensor:
        return torch.gather(x, 1, index.view(index.shape + (1,) * (x.dim() - 2)).expand(index.shape + x.shape[2:]))

    return SensorTokens(take(tokens.tokens), take(tokens.pos_embed), take(tokens.padding_mask), take(tokens.positions))


@dataclass(frozen=True)
class TokenNoise:
    """How far ground-truth tokens stray from the truth: standard deviations of Gaussian noise, drop and
    false-positive probabilities (per token, element, point or slot and frame), on while training
    (`in_train`) and / or evaluating (`in_eval`). The defaults are `SparseADConfig`'s."""

    in_train: bool = True
    in_eval: bool = False
    position_std_m: float = 0.3
    heading_std_rad: float = 0.05
    size_rel_std: float = 0.05  # of length and width, relative
    velocity_std_mps: float = 0.3
    agent_drop_prob: float = 0.05
    false_positive_prob: float = 0.1  # per false-positive slot (SparseADConfig.noise_false_positive_slots)
    map_position_std_m: float = 0.1
    map_element_drop_prob: float = 0.02
    map_point_drop_prob: float = 0.05

    def __post_init__(self) -> None:
        bad = [f.name for f in fields(self) if f.type != "bool" and not getattr(self, f.name) >= 0.0]
        bad += [f.name for f in fields(self) if f.name.endswith("_prob") and getattr(self, f.name) > 1.0]
        if bad:
            raise ValueError(f"TokenNoise fields out of range (std >= 0, 0 <= prob <= 1): {sorted(set(bad))}")

    @classmethod
    def from_config(cls, config: SparseADConfig) -> "TokenNoise":
        return cls(**{f.name: getattr(config, f"noise_{f.name}") for f in fields(cls)})


@runtime_checkable
class TokenSource(Protocol):
    """What the sparse perception needs from a sensor front end."""

    observation_keys: tuple[str, ...]  # the observation keys it reads (the model reads no others but its own)

    def __call__(self, batch_obs: Mapping[str, Tensor]) -> SensorTokens: ...

    def reseed(self, seed: int | None) -> None:
        """Reset the noise generator (called from the policy's `reset(seed)`)."""
        ...


class GroundTruthTokenSource(nn.Module):
    """Ground-truth objects and map points -> sensor tokens (noise driven by a seeded generator)."""

    # the observation keys it reads (envs.observation)
    observation_keys = ("agents", "agents_mask", "map_points", "map_types", "map_traffic_lights", "map_mask")

    def __init__(self, config: SparseADConfig):
        super().__init__()
        self.config = config
        c = config.embed_dim
        self.agent_encoder = MLP(AGENT_TOKEN_FEATURES, c, c, 2)
        self.map_encoder = MLP(MAP_TOKEN_FEATURES, c, c, 2)
        self.pos_encoder = BEVPositionalEncoding(c, config.perception_range_m, config.pe_temperature)
        self.noise = TokenNoise.from_config(config)
        self.generator = torch.Generator()
        self.generator.manual_seed(0)

    def set_noise(self, noise: TokenNoise) -> None:
        """Perturb the tokens with `noise` from now on (the config's noise until this is called)."""
        if not isinstance(noise, TokenNoise):
            raise TypeError(f"set_noise needs a TokenNoise, got {type(noise).__name__}")
        self.noise = noise

    def reseed(self, seed: int | None) -> None:
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(int(seed))

    @property
    def noise_active(self) -> bool:
        return self.noise.in_train if self.training else self.noise.in_eval

    # -- random helpers: drawn on the CPU generator, moved to the data's device ------------------
    def _randn(self, shape: tuple[int, ...], like: Tensor) -> Tensor:
        return torch.randn(shape, generator=self.generator).to(like.device, like.dtype)

    def _rand(self, shape: tuple[int, ...], like: Tensor) -> Tensor:
        return torch.rand(shape, generator=self.generator).to(like.device, like.dtype)

    def forward(self, batch_obs: Mapping[str, Tensor]) -> SensorTokens:
        agent_tok, agent_pe, agent_pad, agent_xy = self._agent_tokens(batch_obs)
        map_tok, map_pe, map_pad, map_xy = self._map_tokens(batch_obs)
        return compact_tokens(SensorTokens(
            tokens=torch.cat([agent_tok, map_tok], dim=1),
            pos_embed=torch.cat([agent_pe, map_pe], dim=1),
            padding_mask=torch.cat([agent_pad, map_pad], dim=1),
            positions=torch.cat([agent_xy, map_xy], dim=1),
        ))

    def _agent_tokens(self, obs: Mapping[str, Tensor]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        cfg = self.config
        agents = obs["agents"].float()  # (B, A, 8)
        valid = obs["agents_mask"] > 0.5  # (B, A)
        b, a, _ = agents.shape
        xy, yaw = agents[..., 0:2], agents[..., 2]
        size, vel = agents[..., 3:5].clamp_min(0.1), agents[..., 5:7]
        cls = agents[..., 7].round().long().clamp(0, NUM_AGENT_CLASSES - 1)
        nf = cfg.noise_false_positive_slots
        if self.noise_active:
            xy = xy + self.noise.position_std_m * self._randn((b, a, 2), xy)
            yaw = yaw + self.noise.heading_std_rad * self._randn((b, a), yaw)
            size = size * torch.exp(self.noise.size_rel_std * self._randn((b, a, 2), size))
            vel = vel + self.noise.velocity_std_mps * self._randn((b, a, 2), vel)
            valid = valid & (self._rand((b, a), xy) >= self.noise.agent_drop_prob)
            r = cfg.token_range_m
            fp_xy = (self._rand((b, nf, 2), xy) * 2.0 - 1.0) * r
            fp_yaw = (self._rand((b, nf), xy) * 2.0 - 1.0) * math.pi
            fp_size = torch.stack([3.5 + 2.0 * self._rand((b, nf), xy), 1.6 + 0.6 * self._rand((b, nf), xy)], -1)
            fp_vel = 2.0 * self._randn((b, nf, 2), xy)
            fp_valid = self._rand((b, nf), xy) < self.noise.false_positive_prob
        else:
            fp_xy = xy.new_zeros(b, nf, 2)
            fp_yaw = xy.new_zeros(b, nf)
            fp_size = xy.new_ones(b, nf, 2)
            fp_vel = xy.new_zeros(b, nf, 2)
            fp_valid = torch.zeros(b, nf, dtype=torch.bool, device=xy.device)
        xy = torch.cat([xy, fp_xy], 1)
        yaw = torch.cat([yaw, fp_yaw], 1)
        size = torch.cat([size, fp_size], 1)
        vel = torch.cat([vel, fp_vel], 1)
        cls = torch.cat([cls, torch.zeros_like(cls[:, :nf]) if nf else cls[:, :0]], 1)
        valid = torch.cat([valid, fp_valid], 1)
        valid = valid & (xy.abs() <= cfg.token_range_m).all(-1)

        r = cfg.perception_range_m
        feats = torch.cat(
            [
                xy / r,
                torch.sin(yaw)[..., None],
                torch.cos(yaw)[..., None],
                torch.log(size),
                vel / 10.0,
                F.one_hot(cls, NUM_AGENT_CLASSES).float(),
            ],
            dim=-1,
        )  # (B, A + nf, AGENT_TOKEN_FEATURES)
        vmask = valid[..., None].float()
        feats = torch.nan_to_num(feats) * vmask  # padding carries no value, even garbage
        tok = self.agent_encoder(feats)
        xy = torch.nan_to_num(xy) * vmask
        return tok, self.pos_encoder(xy), ~valid, xy

    def _map_tokens(self, obs: Mapping[str, Tensor]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        cfg = self.config
        pts = obs["map_points"].float()  # (B, M, P, 2)
        b, m, p, _ = pts.shape
        elem_valid = obs["map_mask"] > 0.5  # (B, M)
        types = obs["map_types"].round().long().clamp(0, NUM_MAP_CLASSES - 1)
        lights = obs["map_traffic_lights"].round().long().clamp(0, NUM_TRAFFIC_LIGHT_STATES - 1)
        idx = torch.arange(0, p, cfg.map_point_stride, device=pts.device)
        pts = pts[:, :, idx]  # (B, M, P', 2)
        pk = pts.shape[2]
        if self.noise_active:
            pts = pts + self.noise.map_position_std_m * self._randn((b, m, pk, 2), pts)
            elem_valid = elem_valid & (self._rand((b, m), pts) >= self.noise.map_element_drop_prob)
            pt_valid = self._rand((b, m, pk), pts) >= self.noise.map_point_drop_prob
        else:
            pt_valid = torch.ones(b, m, pk, dtype=torch.bool, device=pts.device)
        valid = elem_valid[..., None] & pt_valid & (pts.abs() <= cfg.token_range_m).all(-1)
        # Direction of the polyline at each kept point (central difference of kept points).
        nxt = torch.cat([pts[:, :, 1:], pts[:, :, -1:]], 2)
        prv = torch.cat([pts[:, :, :1], pts[:, :, :-1]], 2)
        d = nxt - prv
        d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        u = (idx.float() / max(p - 1, 1)).to(pts.dtype).view(1, 1, pk, 1).expand(b, m, pk, 1)
        r = cfg.perception_range_m
        feats = torch.cat(
            [
                pts / r,
                d,
                u,
                F.one_hot(types, NUM_MAP_CLASSES).float()[:, :, None].expand(b, m, pk, NUM_MAP_CLASSES),
                F.one_hot(lights, NUM_TRAFFIC_LIGHT_STATES).float()[:, :, None].expand(b, m, pk, NUM_TRAFFIC_LIGHT_STATES),
            ],
            dim=-1,
        ).reshape(b, m * pk, MAP_TOKEN_FEATURES)
        valid = valid.reshape(b, m * pk)
        vmask = valid[..., None].float()
        feats = torch.nan_to_num(feats) * vmask
        tok = self.map_encoder(feats)
        xy = torch.nan_to_num(pts.reshape(b, m * pk, 2)) * vmask
        return tok, self.pos_encoder(xy), ~valid, xy


def token_source_classes() -> dict[str, type[nn.Module]]:
    """`SparseADConfig.token_source` name -> its class."""
    from sparsead.raster_tokens import DenseBevTokenSource, RasterTokenSource

    return {"ground_truth": GroundTruthTokenSource, "raster": RasterTokenSource, "dense_bev": DenseBevTokenSource}


def make_token_source(config: SparseADConfig) -> nn.Module:
    """The token source `config.token_source` names."""
    classes = token_source_classes()
    if config.token_source not in classes:
        raise ValueError(f"unknown token source {config.token_source!r}; known: {sorted(classes)}")
    return classes[config.token_source](config)
