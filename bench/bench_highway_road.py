"""highway-env's own simulation, our backend's road against upstream's: CPU time per simulated second.

One expert episode per scenario gives the ego controls (our env, as `bench_harness.py` runs it); then the
same episode is replayed on our backend, tick by tick, alternately with the road as it ships
(`RegulatedRoad`/`Road` and `RoadNetwork`) and with ours (`envs.highway.pruned_road`: the all-pairs
collision and neighbour loops pre-filtered, the closest-lane search bounded, the intersection's road rules
predicting each vehicle once per enforcement). Each replay is checked to end where the episode ended, so
both simulated the same thing. CPU time of this one-threaded process, not wall time: the machine's other
load moves it less. Prints medians and the ratio.

    .venv/bin/python bench/bench_highway_road.py [--scenarios highway,highway-dense,merge,roundabout,intersection]
                                                 [--seed 0] [--repeats 6]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_harness import ours_seconds_per_sim_second, replayed_seconds_per_sim_second  # noqa: E402

from scenarios.catalog import get_scenario  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenarios", default="highway,highway-dense,merge,roundabout,intersection")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=6, help="alternating replays of each road; medians")
    args = parser.parse_args()
    print(f"highway-env replays, CPU ms per simulated second (seed {args.seed}, medians of {args.repeats})")
    print(f"{'scenario':>20} {'upstream road':>14} {'our road':>9} {'speed-up':>9}")
    for name in args.scenarios.split(","):
        spec = get_scenario(name)
        _, _, controls, last_box = ours_seconds_per_sim_second(spec, args.seed)
        times = {True: [], False: []}
        for _ in range(args.repeats):
            for upstream in (True, False):
                times[upstream].append(replayed_seconds_per_sim_second(spec, args.seed, controls, last_box, upstream,
                                                                       clock=time.process_time))
        up, ours = float(np.median(times[True])), float(np.median(times[False]))
        print(f"{name:>20} {up * 1e3:14.1f} {ours * 1e3:9.1f} {up / ours:8.2f}x")


if __name__ == "__main__":
    main()
