"""Steps per second: raw libsumo (`simulationStep` only) against the SUMO backend.

The backend's tick is what the closed-loop env pays per simulation tick: `set_ego_control` + `tick`
(bicycle integration, `moveToXY`, the SUMO step, departures, collision and red-light checks) +
`ego_state` + `agents()` every tick, and at the 2 Hz planning rate, as the env, the scene's map
(`SceneBuilder.map_in_range`: the elements within the perception range, clipped and resampled) with
`traffic_lights()`.

Both loops run from the same reset state (same network, demand, seed and warm-up) on the 3 x 3
signalised urban grid, with seeded random trips dense enough for about 50 and about 200 vehicles; or,
with `--scenario`, on a shipped SUMO scenario (e.g. `sumo-berlin`: vehicles and pedestrians on a real map),
the ego driven along its route by SUMO's own driver (the autopilot: no `moveToXY`), so that the scene around
it is the one it meets on its way (holding its heading, it would leave a real map's road at the first bend).

    .venv/bin/python bench/bench_sumo.py [--ticks 500] [--seed 0] [--repeats 3] [--scenario NAME]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.sumo.backend import SumoBackend, libsumo  # noqa: E402
from envs.scene_builder import SceneBuilder  # noqa: E402
from scenarios.spec import ScenarioSpec  # noqa: E402

PERCEPTION_RANGE_M = 51.2
POINTS_PER_ELEMENT = 20  # ObservationConfig's default
TICKS_PER_PLAN = 5  # 10 Hz simulation, 2 Hz planning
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


def bench(spec: ScenarioSpec, ticks: int, seed: int, autopilot: bool = False) -> dict[str, float]:
    backend = SumoBackend(spec)
    ls = libsumo()
    try:
        # raw libsumo from the reset state
        backend.reset(seed)
        counts, person_counts = [], []
        t0 = time.perf_counter()
        for k in range(ticks):
            ls.simulationStep()
            if k % 50 == 0:
                counts.append(ls.vehicle.getIDCount())
                person_counts.append(ls.person.getIDCount())
        raw_s = time.perf_counter() - t0

        # the backend from the same reset state
        backend.reset(seed)
        backend.set_ego_autopilot(autopilot)
        route = backend.route()
        builder = SceneBuilder(backend.static_map(), route, PERCEPTION_RANGE_M, POINTS_PER_ELEMENT)
        n_elements = n_agents = 0
        t0 = time.perf_counter()
        for k in range(ticks):
            if not autopilot:
                backend.set_ego_control(0.0, 0.0)  # the grid route is straight: hold speed and heading
            backend.tick()
            ego = backend.ego_state()
            agents = backend.agents()
            near = np.linalg.norm(agents.boxes[:, :2] - ego.xy, axis=1) <= PERCEPTION_RANGE_M
            n_agents += int(near.sum())
            backend.simulator_collision()
            backend.ego_ran_red_light()
            if k % TICKS_PER_PLAN == 0:  # the scene's map and lights, at the planning rate as the env
                n_elements += len(builder.map_in_range(ego, backend.traffic_lights()).element_ids)
        ours_s = time.perf_counter() - t0
        assert route.length_m > 0
    finally:
        backend.close()
    return {
        "vehicles": float(np.mean(counts)),
        "persons": float(np.mean(person_counts)),
        "raw_steps_per_s": ticks / raw_s,
        "ours_ticks_per_s": ticks / ours_s,
        "agents_in_range": n_agents / ticks,
        "map_elements_in_range": n_elements / -(-ticks // TICKS_PER_PLAN),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="runs per density; the median ratio is printed")
    parser.add_argument("--scenario", help="a shipped SUMO scenario instead of the urban grid's two densities")
    args = parser.parse_args()
    duration_s = args.ticks * 0.1 + 10.0
    if args.scenario:
        from scenarios.catalog import get_scenario

        specs = [dataclasses.replace(get_scenario(args.scenario), duration_s=duration_s)]
    else:
        specs = [grid_spec(period_s, warmup_s, duration_s) for period_s, warmup_s in DENSITIES.values()]
    where = args.scenario or "urban grid"
    print(f"SUMO backend benchmark: {args.ticks} ticks of 0.1 s per run, seed {args.seed}, {where}")
    print(f"{'vehicles':>9} {'persons':>8} {'raw steps/s':>12} {'backend ticks/s':>16} {'backend/raw':>12} "
          f"{'agents<51m':>11} {'map elems<51m':>14}")
    for spec in specs:
        runs = [bench(spec, args.ticks, args.seed, autopilot=bool(args.scenario)) for _ in range(args.repeats)]
        r = sorted(runs, key=lambda x: x["ours_ticks_per_s"] / x["raw_steps_per_s"])[len(runs) // 2]
        print(f"{r['vehicles']:9.0f} {r['persons']:8.0f} {r['raw_steps_per_s']:12.0f} {r['ours_ticks_per_s']:16.0f} "
              f"{r['ours_ticks_per_s'] / r['raw_steps_per_s']:12.2f} {r['agents_in_range']:11.1f} "
              f"{r['map_elements_in_range']:14.1f}")


if __name__ == "__main__":
    main()
