"""Harness overhead: wall time per simulated second of our env (expert policy, scene and observation
building, per-tick logging and collision checks, metrics) against highway-env simulating the same
episode with nothing else. Prints the ratios, with and without the expert's own planning time (the
harness overhead), from medians of alternating runs.

Two baselines:
- **the same episode replayed** (the denominator of the harness overhead): our backend, reset with the
  same seed, is handed the ego controls our env applied, tick by tick, and ticks (highway-env's
  `road.act()` and `road.step()`, and on the intersection the traffic spawns highway-env's own env makes);
  no scene, observation, logging or metric. The bench checks that it ends where our episode ended, so the
  simulator did the same work in both.
- **raw highway-env at a constant action** (this bench's denominator before): `road.act()` and
  `road.step()` from the same reset with a zero action and no spawns. Its ego drives another episode than
  ours (straight on, not along the route), so highway-env's own cost differs: on the intersection its
  road rules check fewer conflicts, and no traffic enters. It runs highway-env as it ships; the replay
  runs our backend's road (`envs.highway.pruned_road`, `lane_search`, `road_rules`: the same answers,
  less work), and the bench also replays the episode on upstream's road: the simulator's own speed-up.

`--clock cpu` times everything in this one-threaded process's CPU time instead of wall time (the expert's
planning too): the machine's other load then moves the figures less.

    .venv/bin/python bench/bench_harness.py [--scenario highway] [--seed 0] [--repeats 3] [--clock wall|cpu]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork

from envs.env import ClosedLoopEnv
from envs.highway.backend import HighwayBackend, make_highway_env
from eval.metrics.closed_loop import compute_closed_loop_metrics
from eval.policies import make_policy
from eval.rollout import rollout
from scenarios.catalog import get_scenario
from scenarios.highway_params import HighwayParams


def restore_upstream_road(env) -> None:
    """highway-env's road as it ships: the intersection's road rules predicting each vehicle for every pair
    (ours once per enforcement, `envs.highway.road_rules`) and the closest-lane search over every lane (ours
    over those that can be the closest, `envs.highway.lane_search`) and its all-pairs collision and neighbour
    loops (ours pre-filtered, `envs.highway.pruned_road`): what raw highway-env costs."""
    if isinstance(env.road, RegulatedRoad):
        env.road.__class__ = RegulatedRoad
    elif isinstance(env.road, Road):
        env.road.__class__ = Road
    env.road.network.__class__ = RoadNetwork


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def constant_action_seconds_per_sim_second(spec, seconds: float, seed: int, clock=time.perf_counter) -> float:
    env = make_highway_env(HighwayParams.from_spec(spec), spec.sim_hz, spec.duration_s)
    env.reset(seed=seed)
    restore_upstream_road(env)
    ticks = int(seconds * spec.sim_hz)
    start = clock()
    for _ in range(ticks):  # what highway-env's own step does per tick, with a constant action
        env.action_type.act(np.zeros(2))
        env.road.act()
        env.road.step(1.0 / spec.sim_hz)
    return (clock() - start) / seconds


def ours_seconds_per_sim_second(spec, seed: int, clock=time.perf_counter
                                ) -> tuple[float, float, list[tuple[float, float]], np.ndarray]:
    """(all, expert planning) seconds of `clock` per simulated second, the ego controls applied per tick, the
    ego's last box."""
    env = ClosedLoopEnv(spec)
    policy = make_policy("expert")
    planning = [0.0]
    act = policy.act

    def timed_act(observation):
        start = clock()
        plan = act(observation)
        planning[0] += clock() - start
        return plan

    policy.act = timed_act
    controls: list[tuple[float, float]] = []
    apply_control = env.backend.set_ego_control

    def recorded(acceleration_mps2: float, steering_rad: float) -> None:
        controls.append((acceleration_mps2, steering_rad))
        apply_control(acceleration_mps2, steering_rad)

    env.backend.set_ego_control = recorded
    start = clock()
    result = rollout(env, policy, seed)
    compute_closed_loop_metrics(result.log, None)
    spent = clock() - start
    if result.log is None:
        raise RuntimeError(f"the expert's episode failed: {result.error}")
    return spent / result.log.duration_s, planning[0] / result.log.duration_s, controls, env.backend.ego_state().box


def replayed_seconds_per_sim_second(spec, seed: int, controls: list[tuple[float, float]],
                                    last_ego_box: np.ndarray, upstream: bool = False, clock=time.perf_counter) -> float:
    backend = HighwayBackend(spec)
    backend.reset(seed)
    if upstream:
        restore_upstream_road(backend.highway_env)
    start = clock()
    for acceleration_mps2, steering_rad in controls:
        backend.set_ego_control(acceleration_mps2, steering_rad)
        backend.tick()
    spent = clock() - start
    replayed = backend.ego_state().box
    if not np.array_equal(replayed, last_ego_box):
        raise RuntimeError(f"the replay ended elsewhere than our episode ({replayed} against {last_ego_box}): "
                           "it did not simulate the same episode")
    return spent / (len(controls) * backend.sim_dt_s)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenario", default="highway")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="alternating runs of each; medians are printed")
    parser.add_argument("--clock", choices=tuple(CLOCKS), default="wall")
    args = parser.parse_args()
    spec = get_scenario(args.scenario)
    clock = CLOCKS[args.clock]
    ours, policy, replayed, upstream, constant = [], [], [], [], []
    for _ in range(args.repeats):
        o, p, controls, last_box = ours_seconds_per_sim_second(spec, args.seed, clock)
        ours.append(o), policy.append(p)
        replayed.append(replayed_seconds_per_sim_second(spec, args.seed, controls, last_box, clock=clock))
        upstream.append(replayed_seconds_per_sim_second(spec, args.seed, controls, last_box, upstream=True, clock=clock))
        constant.append(constant_action_seconds_per_sim_second(spec, spec.duration_s, args.seed, clock))
    ours_s, policy_s, replayed_s, constant_s = (float(np.median(x)) for x in (ours, policy, replayed, constant))
    harness_s = float(np.median(np.subtract(ours, policy)))
    print(f"scenario {spec.name} ({spec.sim_hz:g} Hz simulation, {spec.plan_hz:g} Hz planning), "
          f"medians of {args.repeats} runs, ms ({args.clock} clock) per simulated second")
    print(f"our env + expert                      : {ours_s * 1e3:8.1f} (expert planning {policy_s * 1e3:.1f} of it)")
    print(f"highway-env, the same episode replayed: {replayed_s * 1e3:8.1f}")
    upstream_s = float(np.median(upstream))
    print(f"  the same, upstream's simulation     : {upstream_s * 1e3:8.1f} (highway-env's road as it ships; "
          f"ours {upstream_s / replayed_s:.2f}x faster)")
    print(f"highway-env at a constant action      : {constant_s * 1e3:8.1f} (upstream's simulation)")
    print(f"harness overhead (ours without the expert's planning / the replay): {harness_s / replayed_s:.2f}x; "
          f"ours / the replay: {ours_s / replayed_s:.2f}x")
    print(f"against the constant action (the bench before): harness overhead {harness_s / constant_s:.2f}x, "
          f"ours {ours_s / constant_s:.2f}x")


if __name__ == "__main__":
    main()
