"""SparseAD from rendered views: a small CNN over the `bev_raster` observation (`envs.render`).

`RasterTokenSource` turns the raster (B, C_in, S, S) into a feature map (B, C, h, w) at 1 / 2^(stages)
of its resolution. Its cells are the sensor tokens (at their centres) from which the decoders propose
queries and anchor tracks, and the feature map itself is what their layers sample around each query's
references (`sparsead.layers.DeformableSampling`) and the map refinement samples around each curve point:
sparse queries, no dense BEV queries, no attention over every cell. `DenseBevTokenSource` is the dense
variant it is compared with (`bench/bench_sparse_vs_dense.py`). Noise is not modelled here (the raster is what a renderer drew); `set_noise` refuses.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from envs.render import RASTER_CHANNELS
from sparsead.config import SparseADConfig
from sparsead.layers import AttentionBlock, BEVPositionalEncoding, DeformableSampling, FFNBlock
from sparsead.tokens import SensorTokens, TokenNoise

RASTER_KEY = "bev_raster"


def cell_centres_m(h: int, w: int, range_m: float, device: torch.device | str = "cpu") -> Tensor:
    """(h * w, 2) ego-frame x, y of a feature map's cells, row-major, laid out as `envs.render`'s raster (row 0
    the far front, column 0 the far left)."""
    x = range_m - (torch.arange(h, device=device, dtype=torch.float32) + 0.5) * (2.0 * range_m / h)
    y = range_m - (torch.arange(w, device=device, dtype=torch.float32) + 0.5) * (2.0 * range_m / w)
    xx, yy = torch.meshgrid(x, y, indexing="ij")
    return torch.stack([xx.flatten(), yy.flatten()], -1)


class RasterTokenSource(nn.Module):
    """Bird's-eye raster -> feature map and its cells as sensor tokens."""

    observation_keys = (RASTER_KEY,)

    def __init__(self, config: SparseADConfig):
        super().__init__()
        self.config = config
        c = config.embed_dim
        widths = (len(RASTER_CHANNELS), *config.raster_backbone_channels, c)
        stages: list[nn.Module] = []
        for a, b in zip(widths[:-1], widths[1:]):
            stages += [nn.Conv2d(a, b, 3, stride=2, padding=1), nn.ReLU(inplace=True)]
        self.backbone = nn.Sequential(*stages, nn.Conv2d(c, c, 1))
        self.noise = TokenNoise(in_train=False, in_eval=False)

    def set_noise(self, noise: TokenNoise) -> None:
        raise NotImplementedError("the raster token source models no token noise (perturb the raster instead)")

    def reseed(self, seed: int | None) -> None:
        """Nothing random here (the protocol's hook)."""

    def forward(self, batch_obs: Mapping[str, Tensor]) -> SensorTokens:
        if RASTER_KEY not in batch_obs:
            raise KeyError(f"the raster token source reads the {RASTER_KEY!r} observation "
                           "(envs.observation.ObservationConfig(bev_raster=True))")
        raster = batch_obs[RASTER_KEY].float() / 255.0  # (B, C_in, S, S)
        expected = round(2.0 * self.config.perception_range_m / self.config.raster_resolution_m_per_px)
        if raster.shape[1:] != (len(RASTER_CHANNELS), expected, expected):
            raise ValueError(f"{RASTER_KEY} has shape {tuple(raster.shape[1:])}, the config's raster is "
                             f"{(len(RASTER_CHANNELS), expected, expected)}")
        features = self.backbone(raster)  # (B, C, h, w)
        b, c, h, w = features.shape
        positions = cell_centres_m(h, w, self.config.perception_range_m, raster.device)[None].expand(b, -1, -1)
        tokens = features.flatten(2).transpose(1, 2)  # (B, h w, C), row-major as the centres
        padding = torch.zeros(b, h * w, dtype=torch.bool, device=raster.device)
        # The decoders sample the map and never attend to the tokens, so their PE would go unread: zeros (a view,
        # no work per cell); the dense variant, whose decoders do attend, encodes the positions itself.
        unread = tokens.new_zeros(1, 1, c).expand(b, h * w, c)
        return SensorTokens(tokens, unread, padding, positions, feature_map=features)


class DenseBevTokenSource(RasterTokenSource):
    """The dense-BEV variant (BEVFormer / UniAD style), for the sparse-against-dense comparison: the same
    backbone, then a grid of BEV queries, one per feature-map cell over the whole range, each layer a
    self-attention among all of them and a sampling of the image features around its cell; the BEV
    features are the tokens, which the decoders attend to in full (no sampling). Its cost grows with the
    grid, i.e. with the square of the range at a fixed m/px."""

    def __init__(self, config: SparseADConfig):
        super().__init__(config)
        c, cells = config.embed_dim, self._grid_cells()
        self.pos_encoder = BEVPositionalEncoding(c, config.perception_range_m, config.pe_temperature)
        self.bev_queries = nn.Parameter(torch.randn(cells, c) * 0.02)
        self.bev_self_attn = nn.ModuleList(AttentionBlock(c, config.num_heads, config.dropout)
                                           for _ in range(config.dense_bev_layers))
        self.bev_sampling = nn.ModuleList(
            DeformableSampling(c, 1, config.raster_sampling_points, config.perception_range_m,
                               config.raster_sampling_max_offset_m) for _ in range(config.dense_bev_layers))
        self.bev_ffn = nn.ModuleList(FFNBlock(c, config.ffn_dim, config.dropout) for _ in range(config.dense_bev_layers))

    def _grid_cells(self) -> int:
        px = round(2.0 * self.config.perception_range_m / self.config.raster_resolution_m_per_px)
        side = px // 2 ** (len(self.config.raster_backbone_channels) + 1)
        return side * side

    def forward(self, batch_obs: Mapping[str, Tensor]) -> SensorTokens:
        image = super().forward(batch_obs)  # the backbone's cells and feature map
        b = image.tokens.shape[0]
        pos = self.pos_encoder(image.positions)  # (B, G, C): every BEV query is attended to
        bev = self.bev_queries[None].expand(b, -1, -1)
        refs = image.positions[:, :, None]  # (B, G, 1, 2) each BEV query at its own cell
        for attn, sample, ffn in zip(self.bev_self_attn, self.bev_sampling, self.bev_ffn):
            bev = attn(bev, pos, bev, pos)
            bev = ffn(sample(bev, pos, refs, image.feature_map))
        return SensorTokens(bev, pos, image.padding_mask, image.positions, feature_map=None)
