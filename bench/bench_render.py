"""Milliseconds per bird's-eye-view raster (`envs.render.BevRenderer.raster`, the default 128 x 128) against
the simulator's time per tick, measured in the same run on the same scenes.

The ego drives at constant velocity along its heading; every planning step the env is stepped (timed, divided
by its ticks) and the scene is rendered (timed). Run: `.venv/bin/python bench/bench_render.py` (about a minute).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.env import ClosedLoopEnv  # noqa: E402
from envs.render import BevRenderer  # noqa: E402
from scenarios.catalog import get_scenario  # noqa: E402

SCENARIOS = ("highway-dense", "roundabout", "intersection-dense", "sumo-grid-dense", "sumo-roundabout-dense")


def measure(scenario: str, steps: int, seed: int) -> tuple[float, float, float]:
    """(median ms per raster, min ms per raster, median ms per simulator tick)."""
    spec = get_scenario(scenario)
    env = ClosedLoopEnv(spec)
    obs, _ = env.reset(seed=seed)
    renderer = BevRenderer(env.backend.static_map())
    t = 0.5 * np.arange(1, 7)
    render_s, tick_s = [], []
    for _ in range(steps):
        start = time.perf_counter()
        renderer.raster(env.scene)
        render_s.append(time.perf_counter() - start)
        plan = np.stack([max(float(obs["ego_status"][0]), 1.0) * t, np.zeros(6)], axis=1)
        start = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(plan)
        tick_s.append((time.perf_counter() - start) / spec.ticks_per_plan)
        if terminated or truncated:
            break
    env.close()
    return 1e3 * float(np.median(render_s)), 1e3 * float(np.min(render_s)), 1e3 * float(np.median(tick_s))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--steps", type=int, default=30, help="planning steps per scenario")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"{'scenario':24s} {'raster ms (median / min)':>26s} {'sim ms per tick':>16s} {'raster / tick':>14s}")
    for scenario in args.scenarios.split(","):
        med, low, tick = measure(scenario, args.steps, args.seed)
        print(f"{scenario:24s} {med:17.2f} / {low:5.2f} {tick:16.2f} {med / tick:14.2f}")


if __name__ == "__main__":
    main()
