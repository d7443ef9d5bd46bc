"""Sparse against dense perception on the same raster and planner: ms per act and peak memory as the range
doubles at a fixed m/px.

For each range (51.2 m and 102.4 m at 0.8 m/px: 128 and 256 px rasters) and each variant of the `small`
config (untrained weights; the cost does not depend on them):
- `raster` (SparseAD's sparse queries sample the backbone's feature map around their references);
- `dense_bev` (a grid of BEV queries over the whole range, each layer a full self-attention among them and
  a sampling of the features at its cell, then the decoders attend to every BEV cell: BEVFormer / UniAD style).
It prints the median ms of the perception stage after the backbone (the token source less its backbone,
obstacle decoder, map decoder) and of the whole `act`, and the peak resident memory the acts add to the
process (each configuration in a fresh process: `ru_maxrss` after the acts less before the first), then
the ratios 102.4 m / 51.2 m per variant and dense / sparse per range. The paper's claim: sparse cost stays
about flat when the range doubles, dense grows about 4x.

    .venv/bin/python bench/bench_sparse_vs_dense.py [--frames 8] [--agents 50] [--backbone-channels 32]

`--backbone-channels` sets `raster_backbone_channels` (default the config's 32,64: stride 8; the shipped
`sparsead-raster` has 32: stride 4, four times the cells).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RANGES_M = (51.2, 102.4)
VARIANTS = ("raster", "dense_bev")
RESOLUTION_M_PER_PX = 0.8


def measure(variant: str, range_m: float, frames: int, agents: int, channels: tuple[int, ...]) -> dict:
    """One configuration in this process: stage and act medians (ms) and the peak RSS the acts add (MB)."""
    import torch

    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "bench"))
    from bench_sparsead_act import synthetic_observation
    from sparsead.config import get_config
    from sparsead.model import SparseAD
    from sparsead.policy import SparseADPolicy

    torch.set_num_threads(1)
    cfg = get_config("small", token_source=variant, perception_range_m=range_m, token_range_m=range_m,
                     raster_resolution_m_per_px=RESOLUTION_M_PER_PX, raster_backbone_channels=channels)
    torch.manual_seed(0)
    policy = SparseADPolicy(SparseAD(cfg))
    rng = np.random.default_rng(0)
    px = round(2 * range_m / RESOLUTION_M_PER_PX)
    observations = []
    for _ in range(frames + 1):
        obs = synthetic_observation(rng, agents)
        obs["bev_raster"] = ((rng.random((9, px, px)) < 0.05) * 255).astype(np.uint8)
        observations.append(obs)
    spent: dict[str, list[float]] = defaultdict(list)
    started: dict[str, float] = {}
    model = policy.model
    for name in ("token_source", "token_source.backbone", "obstacles", "map_perception"):
        module = model.get_submodule(name)
        module.register_forward_pre_hook(lambda m, i, name=name: started.__setitem__(name, time.perf_counter()))
        module.register_forward_hook(lambda m, i, o, name=name: spent[name].append(time.perf_counter() - started[name]))
    policy.reset(0)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    policy.act(observations[0])  # warm-up
    spent.clear()
    acts = []
    for obs in observations[1:]:
        t0 = time.perf_counter()
        policy.act(obs)
        acts.append(time.perf_counter() - t0)
    rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    stage = (np.array(spent["token_source"]) - np.array(spent["token_source.backbone"])
             + np.array(spent["obstacles"]) + np.array(spent["map_perception"]))
    return {"variant": variant, "range_m": range_m, "raster_px": px, "cells": len(model.token_source(
        {"bev_raster": torch.as_tensor(observations[0]["bev_raster"][None])}).positions[0]),
            "stage_ms": float(np.median(stage) * 1e3), "act_ms": float(np.median(acts) * 1e3),
            "peak_rss_added_mb": (rss_after - rss_before) / 1024.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--agents", type=int, default=50)
    parser.add_argument("--backbone-channels", default="32,64", help="raster_backbone_channels, comma-separated")
    parser.add_argument("--one", nargs=2, metavar=("VARIANT", "RANGE_M"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:  # a child: one configuration, JSON on stdout
        channels = tuple(int(c) for c in args.backbone_channels.split(","))
        print(json.dumps(measure(args.one[0], float(args.one[1]), args.frames, args.agents, channels)))
        return
    rows = {}
    for range_m in RANGES_M:
        for variant in VARIANTS:
            out = subprocess.run([sys.executable, __file__, "--frames", str(args.frames), "--agents", str(args.agents),
                                  "--backbone-channels", args.backbone_channels, "--one", variant, str(range_m)], capture_output=True, text=True, check=True)
            rows[(variant, range_m)] = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"SparseAD small, untrained, one thread, {args.agents} agents, medians of {args.frames} acts, "
          f"{RESOLUTION_M_PER_PX} m/px, backbone channels {args.backbone_channels}")
    print(f"{'variant':>10} {'range m':>8} {'raster px':>10} {'cells':>6} {'stage ms':>9} {'act ms':>8} "
          f"{'peak RSS added MB':>18}")
    for (variant, range_m), r in rows.items():
        print(f"{variant:>10} {range_m:8.1f} {r['raster_px']:10d} {r['cells']:6d} {r['stage_ms']:9.1f} {r['act_ms']:8.1f} "
              f"{r['peak_rss_added_mb']:18.1f}")
    lo, hi = RANGES_M
    for variant in VARIANTS:
        a, b = rows[(variant, lo)], rows[(variant, hi)]
        print(f"{variant}: {hi:g} m / {lo:g} m: stage {b['stage_ms'] / a['stage_ms']:.2f}x, act "
              f"{b['act_ms'] / a['act_ms']:.2f}x, peak RSS added {b['peak_rss_added_mb'] / max(a['peak_rss_added_mb'], 1e-9):.2f}x")
    for range_m in RANGES_M:
        s, d = rows[("raster", range_m)], rows[("dense_bev", range_m)]
        print(f"{range_m:g} m: dense / sparse: stage {d['stage_ms'] / s['stage_ms']:.2f}x, act {d['act_ms'] / s['act_ms']:.2f}x")


if __name__ == "__main__":
    main()
