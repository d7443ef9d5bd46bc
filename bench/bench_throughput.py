"""Episodes per minute of `sparsead run` on one machine: 1 against 2 local workers, the local executor
against a Ray one with the same workers, and lockstep batches (`--lockstep N`) against none, each a fresh
run directory (its expert references included), with the peak memory of a worker and a check of the records.

    .venv/bin/python bench/bench_throughput.py [--suite default] [--seeds 0-1] [--policy sparsead,constant-velocity]
        [--lockstep 4,8]

Prints, per configuration, episodes/min and the largest `worker_peak_rss_mb` of its records, then the
ratios 2 workers / 1, Ray / local (Ray's overhead is 1 - that ratio) and lockstep / none (2 local workers
each). The unbatched configurations must store the same records; a lockstep run's records equal them up
to float rounding of the batched plans (`sparsead.batched_act`), which closed loop can amplify: it prints
how many episodes have every metric within 1e-6 of the unbatched run's, and the largest score difference.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VOLATILE = {"wall_time_s", "act_time_s", "worker_pid", "worker_peak_rss_mb", "lockstep_batch"}
CONFIGS = (("local", 1, 1), ("local", 2, 1), ("ray", 2, 1))  # (executor, workers, lockstep)


def run(args: argparse.Namespace, executor: str, workers: int, lockstep: int, out: Path) -> tuple[float, dict]:
    cmd = [str(Path(sys.executable).with_name("sparsead")), "run", "--suite", args.suite, "--seeds", args.seeds,
           "--policy", args.policy, "--workers", str(workers), "--executor", executor, "--out", str(out),
           "--lockstep", str(lockstep)]
    start = time.perf_counter()
    done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    wall = time.perf_counter() - start  # the whole command: imports, Ray's start-up and shutdown too
    return wall, json.loads((out / "summary.json").read_text())


def comparable(summary: dict) -> dict:
    def value(v):
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    return {(e["policy"], e["scenario"], e["seed"], e["agents"]): {k: value(v) for k, v in e.items() if k not in VOLATILE}
            for e in summary["episodes"]}


def agreement(base: dict, other: dict) -> str:
    """How many episodes have every numeric field within 1e-6 of `base`'s (the rest equal), and the largest
    episode-score difference."""
    def close(a: dict, b: dict) -> bool:
        return all(math.isclose(v, b[k], rel_tol=0, abs_tol=1e-6) if isinstance(v, float) and isinstance(b[k], float)
                   else v == b[k] for k, v in a.items())

    keys = sorted(set(base) & set(other))
    agree = sum(close(base[k], other[k]) for k in keys)
    worst = max((abs(base[k]["episode_score"] - other[k]["episode_score"]) for k in keys
                 if isinstance(base[k]["episode_score"], float) and isinstance(other[k]["episode_score"], float)),
                default=0.0)
    return f"{agree} of {len(keys)} episodes agree to 1e-6 in every field, largest episode-score difference {worst:.2e}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="default")
    parser.add_argument("--seeds", default="0-1")
    parser.add_argument("--policy", default="sparsead,constant-velocity")
    parser.add_argument("--lockstep", default="4,8", help="lockstep batch sizes to run besides none (2 local workers)")
    parser.add_argument("--skip-ray", action="store_true", help="leave the Ray configuration out")
    args = parser.parse_args()
    configs = [c for c in CONFIGS if not (args.skip_ray and c[0] == "ray")]
    configs += [("local", 2, int(n)) for n in args.lockstep.split(",") if n and int(n) > 1]
    rows, records = [], {}
    with tempfile.TemporaryDirectory(prefix="throughput") as tmp:
        for executor, workers, lockstep in configs:
            wall, summary = run(args, executor, workers, lockstep, Path(tmp) / f"{executor}-{workers}-{lockstep}")
            episodes = len(summary["episodes"])
            rss = max(e.get("worker_peak_rss_mb") or 0.0 for e in summary["episodes"])
            rows.append((executor, workers, lockstep, episodes, wall, 60.0 * episodes / wall, rss))
            records[(executor, workers, lockstep)] = comparable(summary)
    print(f"suite {args.suite}, seeds {args.seeds}, policies {args.policy} (+ expert reference)")
    print(f"{'executor':>9} {'workers':>8} {'lockstep':>9} {'episodes':>9} {'wall s':>8} {'episodes/min':>13} "
          f"{'peak RSS of a worker, MB':>25}")
    for executor, workers, lockstep, episodes, wall, rate, rss in rows:
        print(f"{executor:>9} {workers:>8} {lockstep:>9} {episodes:>9} {wall:8.1f} {rate:13.1f} {rss:25.0f}")
    rate = {r[:3]: r[5] for r in rows}
    line = f"2 local workers / 1: {rate[('local', 2, 1)] / rate[('local', 1, 1)]:.2f}x"
    if ("ray", 2, 1) in rate:
        line += f"; Ray / local (2 workers): {rate[('ray', 2, 1)] / rate[('local', 2, 1)]:.2f}x"
    print(line)
    unbatched = [c for c in configs if c[2] == 1]
    same = all(records[c] == records[unbatched[0]] for c in unbatched)
    print("records identical across the unbatched configurations (all but wall time, act time, worker pid and RSS): "
          + ("yes" if same else "NO"))
    base = records[("local", 2, 1)]
    for config in (c for c in configs if c[2] > 1):
        print(f"lockstep {config[2]} / none (2 workers): {rate[config] / rate[('local', 2, 1)]:.2f}x; "
              + agreement(base, records[config]))


if __name__ == "__main__":
    main()
