"""Which comfort bound a policy breaks, when first, and whether only at the episode's start.

    .venv/bin/python examples/comfort_breakdown.py --policy sparsead --seeds 130-139
    .venv/bin/python examples/comfort_breakdown.py --policy expert --scenarios sumo-merge-dense --seeds 130-134

The policy drives each (scenario, seed) closed loop with reactive agents, as `sparsead run` does, and
the episode is scored by the harness's comfort metric (`eval.metrics.closed_loop.comfort`, nuPlan's
bounds). For every bound it breaks: the first time it is out of bounds, for how many ticks, and the
series' range. An episode fails "at the start only" when every out-of-bounds tick lies within the
first Savitzky-Golay window (15 ticks, 1.5 s in both simulators): the transient of the first plans, made
with an empty memory. One JSON line per episode, then the totals. One BLAS thread, as in `sparsead
run`'s workers.
"""

from __future__ import annotations

import os

os.environ["OMP_NUM_THREADS"] = "1"  # before torch is imported, as `eval.runner._init_worker`

import argparse  # noqa: E402
import json  # noqa: E402
from collections import Counter  # noqa: E402

import numpy as np  # noqa: E402

from envs.env import ClosedLoopEnv  # noqa: E402
from eval.cli import parse_seeds  # noqa: E402
from eval.metrics.closed_loop.comfort import Comfort  # noqa: E402
from eval.policies import make_policy  # noqa: E402
from eval.rollout import rollout  # noqa: E402
from scenarios.catalog import get_scenario, load_suite  # noqa: E402


def breakdown(comfort: Comfort, log) -> dict:
    """One episode's verdict, each broken bound's first time out of bounds (s), ticks out and range."""
    series = comfort.kinematics(log)
    row: dict = {"comfortable": True, "failed": {}, "start_only": False}
    last_bad_tick = -1
    for name, out in comfort.out_of_bounds(series).items():
        bad = np.flatnonzero(out)
        if not len(bad):
            continue
        last_bad_tick = max(last_bad_tick, int(bad[-1]))
        values = series[name]
        row["failed"][name] = {"first_s": round(float(bad[0] * log.dt_s), 2), "ticks": int(len(bad)),
                               "min": round(float(np.nanmin(values)), 2), "max": round(float(np.nanmax(values)), 2)}
    row["comfortable"] = not row["failed"]
    row["start_only"] = bool(row["failed"]) and last_bad_tick < comfort.window_ticks
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="sparsead")
    parser.add_argument("--scenarios", default=",".join(load_suite("default").scenarios))
    parser.add_argument("--seeds", type=parse_seeds, default=parse_seeds("130-139"))
    args = parser.parse_args()
    policy = make_policy(args.policy)
    comfort = Comfort()
    failed, start_only, bounds = Counter(), Counter(), Counter()
    episodes = 0
    for scenario in args.scenarios.split(","):
        env = ClosedLoopEnv(get_scenario(scenario))
        for seed in args.seeds:
            result = rollout(env, policy, seed)
            if result.log is None:
                print(json.dumps({"scenario": scenario, "seed": seed, "error": result.error}), flush=True)
                continue
            row = breakdown(comfort, result.log)
            print(json.dumps({"scenario": scenario, "seed": seed, **row}), flush=True)
            episodes += 1
            failed[scenario] += not row["comfortable"]
            start_only[scenario] += row["start_only"]
            bounds.update(row["failed"].keys())
        env.close()
    total_failed = sum(failed.values())
    print(f"{args.policy}: comfort passed in {episodes - total_failed} of {episodes} episodes; of the "
          f"{total_failed} that fail, {sum(start_only.values())} fail at the start only")
    print("failed / at the start only, by scenario: "
          + "; ".join(f"{s} {failed[s]} / {start_only[s]}" for s in failed if failed[s]))
    print("episodes breaking each bound: " + ", ".join(f"{k} {v}" for k, v in bounds.most_common()))


if __name__ == "__main__":
    main()
