"""Episodes per minute of `sparsead run` on one machine: 1 against 2 local workers, and the local executor
against a Ray one with the same workers, each a fresh run directory (its expert references included), with
the peak memory of a worker and a check that every configuration stored the same records.

    .venv/bin/python bench/bench_throughput.py [--suite default] [--seeds 0-1] [--policy sparsead,constant-velocity]

Prints, per configuration, episodes/min and the largest `worker_peak_rss_mb` of its records, then the
ratios 2 workers / 1 and Ray / local (Ray's overhead is 1 - that ratio).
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

VOLATILE = {"wall_time_s", "act_time_s", "worker_pid", "worker_peak_rss_mb"}
CONFIGS = (("local", 1), ("local", 2), ("ray", 2))  # (executor, workers)


def run(args: argparse.Namespace, executor: str, workers: int, out: Path) -> tuple[float, dict]:
    cmd = [str(Path(sys.executable).with_name("sparsead")), "run", "--suite", args.suite, "--seeds", args.seeds,
           "--policy", args.policy, "--workers", str(workers), "--executor", executor, "--out", str(out)]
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="default")
    parser.add_argument("--seeds", default="0-1")
    parser.add_argument("--policy", default="sparsead,constant-velocity")
    args = parser.parse_args()
    rows, records = [], {}
    with tempfile.TemporaryDirectory(prefix="throughput") as tmp:
        for executor, workers in CONFIGS:
            wall, summary = run(args, executor, workers, Path(tmp) / f"{executor}-{workers}")
            episodes = len(summary["episodes"])
            rss = max(e.get("worker_peak_rss_mb") or 0.0 for e in summary["episodes"])
            rows.append((executor, workers, episodes, wall, 60.0 * episodes / wall, rss))
            records[(executor, workers)] = comparable(summary)
    print(f"suite {args.suite}, seeds {args.seeds}, policies {args.policy} (+ expert reference)")
    print(f"{'executor':>9} {'workers':>8} {'episodes':>9} {'wall s':>8} {'episodes/min':>13} {'peak RSS of a worker, MB':>25}")
    for executor, workers, episodes, wall, rate, rss in rows:
        print(f"{executor:>9} {workers:>8} {episodes:>9} {wall:8.1f} {rate:13.1f} {rss:25.0f}")
    rate = {(r[0], r[1]): r[4] for r in rows}
    print(f"2 local workers / 1: {rate[('local', 2)] / rate[('local', 1)]:.2f}x; "
          f"Ray / local (2 workers): {rate[('ray', 2)] / rate[('local', 2)]:.2f}x")
    same = all(records[c] == records[CONFIGS[0]] for c in CONFIGS)
    print("records identical across configurations (all but wall time, act time, worker pid and RSS): "
          + ("yes" if same else "NO"))


if __name__ == "__main__":
    main()
