"""Harness overhead: wall time per simulated second of our env (expert policy, scene and observation
building, per-tick logging and collision checks, metrics) against raw highway-env stepping the same
configuration at the same simulator rate. Prints the ratios, with and without the expert's own planning
time (the harness overhead), from medians of alternating runs.

    .venv/bin/python bench/bench_harness.py [--scenario highway] [--seed 0] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from envs.env import ClosedLoopEnv
from envs.highway.backend import make_highway_env
from scenarios.highway_params import HighwayParams
from eval.metrics.closed_loop import compute_closed_loop_metrics
from eval.policies import make_policy
from eval.rollout import rollout
from scenarios.catalog import get_scenario


def raw_seconds_per_sim_second(spec, seconds: float, seed: int) -> float:
    env = make_highway_env(HighwayParams.from_spec(spec), spec.sim_hz, spec.duration_s)
    env.reset(seed=seed)
    ticks = int(seconds * spec.sim_hz)
    start = time.perf_counter()
    for _ in range(ticks):  # what highway-env's own step does per tick, with a constant action
        env.action_type.act(np.zeros(2))
        env.road.act()
        env.road.step(1.0 / spec.sim_hz)
    return (time.perf_counter() - start) / seconds


def ours_seconds_per_sim_second(spec, seconds: float, seed: int) -> tuple[float, float]:
    env = ClosedLoopEnv(spec)
    policy = make_policy("expert")
    start = time.perf_counter()
    result = rollout(env, policy, seed)
    compute_closed_loop_metrics(result.log, None)
    wall = time.perf_counter() - start
    return wall / result.log.duration_s, result.act_time_s / result.log.duration_s


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenario", default="highway")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="alternating runs of each; medians are printed")
    args = parser.parse_args()
    spec = get_scenario(args.scenario)
    ours, policy, raw = [], [], []
    for _ in range(args.repeats):
        o, p = ours_seconds_per_sim_second(spec, spec.duration_s, args.seed)
        ours.append(o), policy.append(p), raw.append(raw_seconds_per_sim_second(spec, spec.duration_s, args.seed))
    ours_s, policy_s, raw_s = (float(np.median(x)) for x in (ours, policy, raw))
    harness_s = float(np.median(np.subtract(ours, policy)))
    print(f"scenario {spec.name} ({spec.sim_hz:g} Hz simulation, {spec.plan_hz:g} Hz planning), "
          f"medians of {args.repeats} runs")
    print(f"raw highway-env : {raw_s * 1e3:8.1f} ms wall per simulated second")
    print(f"our env + expert: {ours_s * 1e3:8.1f} ms wall per simulated second (expert planning {policy_s * 1e3:.1f} ms of it)")
    print(f"ratio ours / raw: {ours_s / raw_s:.2f}x; without the expert's planning (harness overhead): "
          f"{harness_s / raw_s:.2f}x")


if __name__ == "__main__":
    main()
