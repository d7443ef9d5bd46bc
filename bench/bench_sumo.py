"""Steps per second: raw libsumo (`simulationStep` only) against the SUMO backend.

The backend's tick is what the closed-loop env pays per simulation tick: `set_ego_control` + `tick`
(bicycle integration, `moveToXY`, the SUMO step, departures, collision and red-light checks) +
`ego_state` + `agents()`, plus the static-map scene pieces (map elements within the perception
range of the ego, every tick) and `traffic_lights()` at the 2 Hz planning rate.

Both loops run from the same reset state (same network, demand, seed and warm-up) on the 3 x 3
signalised urban grid, with seeded random trips dense enough for about 50 and about 200 vehicles.

    .venv/bin/python bench/bench_sumo.py [--ticks 500] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.sumo.backend import SumoBackend, libsumo  # noqa: E402
from scenarios.spec import ScenarioSpec  # noqa: E402

PERCEPTION_RANGE_M = 51.2
DENSITIES = {  # target vehicles -> random-trip period (s) and warm-up (s) on the urban grid
    50: (1.6, 90.0),
    200: (0.5, 120.0),
}


def grid_spec(period_s: float, warmup_s: float, duration_s: float) -> ScenarioSpec:
    return ScenarioSpec(
        name=f"bench-grid-{period_s}",
        family="sumo-grid",
        simulator="sumo",
        duration_s=duration_s,
        params={
            "network": "urban_grid",
            "ego_route": ["left1A1", "A1B1", "B1C1", "C1right1"],
            "ego_depart_lane": 0,
            "ego_depart_pos_m": 30.0,
            "ego_depart_speed_mps": 6.0,
            "warmup_s": warmup_s,
            "max_vehicles": 1000,
            "random_trips": {"period_s": period_s, "fringe_factor": 5.0, "min_distance_m": 200.0},
        },
    )


class MapInRange:
    """Map elements with a point within the perception range (what the env gathers per frame)."""

    def __init__(self, static_map):
        lines = static_map.polylines
        self.points = np.concatenate([p.points_xy_m for p in lines])
        self.owner = np.concatenate([np.full(len(p.points_xy_m), i) for i, p in enumerate(lines)])

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        near = ((self.points - xy) ** 2).sum(1) <= PERCEPTION_RANGE_M**2
        return np.unique(self.owner[near])


def bench(target: int, ticks: int, seed: int) -> dict[str, float]:
    period_s, warmup_s = DENSITIES[target]
    backend = SumoBackend(grid_spec(period_s, warmup_s, duration_s=ticks * 0.1 + 10.0))
    ls = libsumo()
    try:
        # raw libsumo from the reset state
        backend.reset(seed)
        counts = []
        t0 = time.perf_counter()
        for k in range(ticks):
            ls.simulationStep()
            if k % 50 == 0:
                counts.append(ls.vehicle.getIDCount())
        raw_s = time.perf_counter() - t0

        # the backend from the same reset state
        backend.reset(seed)
        in_range = MapInRange(backend.static_map())
        route = backend.route()
        ticks_per_plan = 5
        n_elements = n_agents = 0
        t0 = time.perf_counter()
        for k in range(ticks):
            backend.set_ego_control(0.0, 0.0)  # the grid route is straight: hold speed and heading
            backend.tick()
            ego = backend.ego_state()
            agents = backend.agents()
            n_elements += len(in_range(ego.xy))
            near = np.linalg.norm(agents.boxes[:, :2] - ego.xy, axis=1) <= PERCEPTION_RANGE_M
            n_agents += int(near.sum())
            if k % ticks_per_plan == 0:
                backend.traffic_lights()
                backend.simulator_collision()
                backend.ego_ran_red_light()
        ours_s = time.perf_counter() - t0
        assert route.length_m > 0
    finally:
        backend.close()
    return {
        "target": target,
        "vehicles": float(np.mean(counts)),
        "raw_steps_per_s": ticks / raw_s,
        "ours_ticks_per_s": ticks / ours_s,
        "agents_in_range": n_agents / ticks,
        "map_elements_in_range": n_elements / ticks,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"SUMO backend benchmark: {args.ticks} ticks of 0.1 s per run, seed {args.seed}, urban grid")
    print(f"{'vehicles':>9} {'raw steps/s':>12} {'backend ticks/s':>16} {'backend/raw':>12} {'agents<51m':>11} {'map elems<51m':>14}")
    for target in DENSITIES:
        r = bench(target, args.ticks, args.seed)
        print(f"{r['vehicles']:9.0f} {r['raw_steps_per_s']:12.0f} {r['ours_ticks_per_s']:16.0f} "
              f"{r['ours_ticks_per_s'] / r['raw_steps_per_s']:12.2f} {r['agents_in_range']:11.1f} "
              f"{r['map_elements_in_range']:14.1f}")


if __name__ == "__main__":
    main()
