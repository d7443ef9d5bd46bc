"""The `sparsead` command line."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from scenarios.spec import ScenarioError


def parse_seeds(text: str) -> tuple[int, ...]:
    """'1-5' -> 1..5; '1,4,9' -> those; parts may mix: '0-2,7'."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds: expected e.g. '1-5' or '1,4,9', got {text!r}") from None
    if any(s < 0 for s in seeds):
        raise argparse.ArgumentTypeError("--seeds: seeds must be >= 0")
    return tuple(dict.fromkeys(seeds))


def _cmd_run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from tqdm import tqdm

    from eval.runner import LocalExecutor, RayExecutor, RunPlan, count_missing, plan_keys, run
    from eval.store import ResultsStore
    from eval.summary import print_table, write_summary
    from scenarios.catalog import load_suite

    console = Console()
    suite = load_suite(args.suite)
    seeds = args.seeds or suite.seeds
    policies = tuple(dict.fromkeys(p.strip() for p in args.policy.split(",") if p.strip()))
    from eval.policies import POLICIES

    for p in policies:
        if p not in POLICIES:
            console.print(f"[red]unknown policy {p!r}; known: {', '.join(POLICIES)}[/red]")
            return 2
    out = Path(args.out or Path("runs") / f"{suite.name}")
    store = ResultsStore(out)
    plan = RunPlan(scenarios=suite.scenarios, seeds=seeds, policies=policies)
    missing = count_missing(plan, store)
    total = len(plan_keys(plan))
    workers = args.workers or os.cpu_count() or 1
    if args.executor == "ray":
        import tempfile

        # Ray puts unix sockets under its temp dir, whose paths must stay under 107 bytes.
        executor = RayExecutor(workers, address=args.address, temp_dir=tempfile.mkdtemp(prefix="ray", dir="/tmp"))
    else:
        executor = LocalExecutor(workers)
    console.print(f"suite [bold]{suite.name}[/bold]: {len(plan.scenarios)} scenarios x {len(seeds)} seeds; "
                  f"policies {', '.join(policies)} (+ expert reference); {total - missing} of {total} episodes "
                  f"already in {out}; {args.executor} executor, {workers} workers")
    start = time.perf_counter()
    bar = tqdm(total=missing, unit="episode", dynamic_ncols=True, disable=missing == 0)

    def on_record(record: dict) -> None:
        bar.update(1)
        if record["status"] != "ok":
            bar.write(f"episode failed: {record['policy']} {record['scenario']} seed {record['seed']}: {record['error']}")

    run(plan, store, executor, on_record=on_record)
    bar.close()
    from eval.metrics.closed_loop import METRIC_CHOICES

    scenario_list = ", ".join(f"'{s}'" for s in plan.scenarios)
    policy_list = ", ".join(f"'{p}'" for p in set(policies) | {"expert"})
    seed_list = ", ".join(str(s) for s in seeds)
    records = store.records(f"scenario IN ({scenario_list}) AND policy IN ({policy_list}) AND seed IN ({seed_list})")
    summary = write_summary(out / "summary.json", records, {
        "suite": suite.name, "seeds": list(seeds), "policies": list(policies), "agents": "reactive",
        "metric_choices": METRIC_CHOICES, "wall_time_s": time.perf_counter() - start,
    })
    print_table(summary, list(policies) + [p for p in ("expert",) if p not in policies], console)
    console.print(f"store: {store.episode_dir}  summary: {out / 'summary.json'}")
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from eval.policies import POLICIES
    from scenarios.catalog import all_scenarios, load_suite, suite_names

    console = Console()
    suites = Table(title="Suites")
    for col in ("suite", "scenarios", "seeds", "description"):
        suites.add_column(col)
    for name in suite_names():
        s = load_suite(name)
        suites.add_row(name, ", ".join(s.scenarios), ",".join(map(str, s.seeds)), s.description)
    console.print(suites)
    scenarios = Table(title="Scenarios")
    for col in ("scenario", "family", "simulator", "duration", "description"):
        scenarios.add_column(col)
    for name, spec in sorted(all_scenarios().items()):
        scenarios.add_row(name, spec.family, spec.simulator, f"{spec.duration_s:g} s", spec.description)
    console.print(scenarios)
    policies = Table(title="Policies")
    policies.add_column("policy")
    policies.add_column("description")
    for name, (_, description) in POLICIES.items():
        policies.add_row(name, description)
    console.print(policies)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sparsead", description="Closed-loop evaluation of driving planners.")
    sub = parser.add_subparsers(dest="command", required=True)
    run_p = sub.add_parser("run", help="run a suite closed loop and summarise it")
    run_p.add_argument("--suite", default="smoke", help="suite name (see `sparsead list`) or a suite .toml")
    run_p.add_argument("--policy", default="expert", help="policy name, or several comma-separated")
    run_p.add_argument("--seeds", type=parse_seeds, default=None, help="e.g. 1-5 or 1,4,9 (default: the suite's)")
    run_p.add_argument("--out", default=None, help="run directory (default runs/<suite>); rerun to resume")
    run_p.add_argument("--workers", type=int, default=None, help="parallel episodes (default: number of cores)")
    run_p.add_argument("--executor", choices=("local", "ray"), default="local")
    run_p.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    run_p.set_defaults(func=_cmd_run)
    list_p = sub.add_parser("list", help="show suites, scenarios and policies")
    list_p.set_defaults(func=_cmd_list)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyError as err:
        print(f"error: {err.args[0]}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
