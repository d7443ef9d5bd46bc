"""The `sparsead` command line."""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path

from scenarios.spec import ScenarioError

MAX_SEEDS = 100_000  # seeds in one --seeds argument (eval.runner bounds whole plans)


class UsageError(Exception):
    """A bad argument, found before anything runs (the message is one line naming it)."""


class OneLineParser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line on stderr (`--help` still shows the usage)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")


def parse_seeds(text: str) -> tuple[int, ...]:
    """'1-5' -> 1..5; '1,4,9' -> those; parts may mix: '0-2,7'. Bounded: at most `MAX_SEEDS` seeds,
    each in 0..`eval.runner.MAX_SEED`, counted before any range is built; any other string is an
    `argparse.ArgumentTypeError` (argparse names the argument)."""
    from eval.runner import MAX_SEED

    ranges = []
    for part in text.split(","):
        match = re.fullmatch(r"\s*([0-9]+)\s*(?:-\s*([0-9]+)\s*)?", part, re.ASCII)
        if match is None:
            raise argparse.ArgumentTypeError(f"expected e.g. '1-5' or '1,4,9' (seeds >= 0), got {text!r}")
        for digits in filter(None, match.groups()):
            if len(digits.lstrip("0")) > len(str(MAX_SEED)) or int(digits) > MAX_SEED:  # short before int()
                shown = digits if len(digits) <= 20 else f"{digits[:20]}..."
                raise argparse.ArgumentTypeError(f"seed {shown} is above the largest seed, {MAX_SEED}")
        lo = int(match.group(1))
        hi = lo if match.group(2) is None else int(match.group(2))
        if hi < lo:
            raise argparse.ArgumentTypeError(f"range {part.strip()!r} ends before it starts")
        ranges.append((lo, hi))
    if sum(hi - lo + 1 for lo, hi in ranges) > MAX_SEEDS:
        raise argparse.ArgumentTypeError(f"{text!r} names more than {MAX_SEEDS:,} seeds")
    return tuple(dict.fromkeys(s for lo, hi in ranges for s in range(lo, hi + 1)))


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def _policies_arg(text: str, flag: str = "--policy") -> tuple[str, ...]:
    """Comma-separated policies: built-in names, installed ones, or import paths package.module:factory."""
    from eval.policies import UnknownPolicyError, known_policy_names, policy_entry

    policies = tuple(dict.fromkeys(p.strip() for p in text.split(",") if p.strip()))
    if not policies:
        raise UsageError(f"{flag}: no policy named in {text!r}; known: {', '.join(known_policy_names())}")
    for p in policies:
        try:
            policy_entry(p)
        except UnknownPolicyError as err:
            raise UsageError(f"{flag}: {err}") from None
    return policies


def _agents_arg(text: str) -> tuple[str, ...]:
    from eval.runner import AGENTS_MODES

    agents = tuple(dict.fromkeys(a.strip() for a in text.split(",") if a.strip()))
    if not agents:
        raise UsageError(f"--agents: no agents mode named in {text!r}; known: {', '.join(AGENTS_MODES)}")
    for a in agents:
        if a not in AGENTS_MODES:
            raise UsageError(f"--agents: unknown agents mode {a!r}; known: {', '.join(AGENTS_MODES)}")
    return agents


def parse_policy_options(items: list[str] | None, policies: tuple[str, ...] | None = None) -> dict[str, tuple]:
    """['sparsead:checkpoint=a.safetensors', ...] -> {'sparsead': (('checkpoint', Path('a.safetensors')),)}:
    values parsed against the policy's options (`eval.policies.resolve_policy_options`); with
    `policies`, a policy outside them (and the expert) is an error, not ignored."""
    from eval.policies import PolicyOptionError, parse_policy_option, resolve_policy_options

    given: dict[str, dict] = {}
    try:
        for item in items or []:
            policy, key, value = parse_policy_option(item)
            if policies is not None and policy not in (*policies, "expert"):
                raise PolicyOptionError(f"{item!r}: policy {policy!r} is not in this run "
                                        f"(policies: {', '.join(dict.fromkeys((*policies, 'expert')))})")
            given.setdefault(policy, {})[key] = value
        return {p: resolve_policy_options(p, kv) for p, kv in given.items()}
    except PolicyOptionError as err:
        raise UsageError(f"--policy-option {err}") from None


def _nearest_existing(path: Path) -> Path:
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_writable(*paths: Path) -> None:
    """Every path is a directory we can write in, or can be created: checked before anything runs."""
    for path in paths:
        if path.exists() and not path.is_dir():
            raise UsageError(f"{path}: exists and is not a directory")
        target = _nearest_existing(path)
        if not target.is_dir():
            raise UsageError(f"{path}: cannot be created, {target} is not a directory")
        if not os.access(target, os.W_OK | os.X_OK):
            raise UsageError(f"{path}: not writable ({target} is read-only for this user)")
        for inside in (path / "episodes", path / "episodes" / "damaged"):
            if inside.is_dir() and not os.access(inside, os.W_OK | os.X_OK):
                raise UsageError(f"{inside}: not writable for this user")


def _executor(args: argparse.Namespace):
    from eval.runner import LocalExecutor, RayExecutor

    workers = args.workers or os.cpu_count() or 1
    if args.executor == "ray":
        import tempfile

        # Ray puts unix sockets under its temp dir, whose paths must stay under 107 bytes.
        return RayExecutor(workers, address=args.address, temp_dir=tempfile.mkdtemp(prefix="ray", dir="/tmp")), workers
    return LocalExecutor(workers), workers


def _prepare_run_dir(plan, out: Path, args: argparse.Namespace) -> dict[str, dict]:
    """Everything checked before the run directory is touched (writable, same policy options, or
    --fresh); returns the resolved options of the plan's policies."""
    from eval.runner import plan_policy_options
    from eval.store import OptionsConflictError, episode_file_count, options_conflict, reset_run_dir

    check_writable(out, *[Path(p) for p in (plan.expert_logs_dir if plan.needs_expert_logs else None,
                                             plan.record_dir) if p])
    options = plan_policy_options(plan)
    if args.fresh:
        if out.exists():
            print(f"--fresh: removing the {episode_file_count(out)} episode files, summary.json, the recorded "
                  f"policy options, package versions and scenario fingerprints of {out}", file=sys.stderr)
            reset_run_dir(out)
        return options
    try:
        conflict = options_conflict(out, options)
    except OptionsConflictError as err:
        conflict = str(err)
    if conflict:
        raise UsageError(conflict)
    return options


def _refuse_mixing(plan, out: Path, conflict) -> None:
    """Raise `UsageError` if `conflict(directory)` (a line, or None) finds a reason in `out` or in the plan's
    expert logs; expert logs outlive --fresh, so they are named to be removed."""
    found = conflict(out)
    if found:
        raise UsageError(f"{found}; pass --fresh to start it over, or choose another --out")
    if plan.needs_expert_logs:
        found = conflict(plan.expert_logs_dir)
        if found:
            raise UsageError(f"{found}; remove that directory (its expert logs are then recorded again), "
                             "or pass another --expert-logs")


def _check_software(plan, out: Path) -> dict[str, str]:
    """Refuse a run that would mix results of other package versions into `out` or into its expert logs
    (`eval.provenance`), before anything runs; returns this run's package versions. Checked after
    --fresh has emptied `out`."""
    from eval.provenance import package_versions, software_conflict

    packages = package_versions()
    _refuse_mixing(plan, out, lambda directory: software_conflict(directory, packages))
    return packages


def _check_scenarios(plan, out: Path) -> dict[str, str]:
    """Refuse a run onto episodes (in `out` or its expert logs) of a scenario whose file or network has
    changed since (`eval.provenance.scenarios_conflict`); returns the plan's scenario fingerprints."""
    from eval.provenance import scenario_fingerprint, scenarios_conflict
    from scenarios.catalog import get_scenario

    fingerprints = {name: scenario_fingerprint(get_scenario(name)) for name in plan.scenarios}
    _refuse_mixing(plan, out, lambda directory: scenarios_conflict(directory, fingerprints))
    return fingerprints


def _report_waiting(work, keep_failed: bool, console) -> None:
    """Say which episodes are not scored yet, and why (their expert reference is missing or failed)."""
    pairs = sorted({(t.scenario, t.seed) for t in work.waiting})
    why = [f"{s} seed {seed}: {work.reference_problems.get((s, seed), 'missing')}" for s, seed in pairs]
    shown = "; ".join(why[:3]) + (f"; and {len(why) - 3} more" if len(why) > 3 else "")
    retry = ("rerun without --keep-failed to retry the failed references" if keep_failed
             else "a rerun retries them and then runs these")
    console.print(f"{len(work.waiting)} episodes not scored yet, left out of the summary: the expert reference of "
                  f"{len(pairs)} (scenario, seed) pairs is missing or failed ({shown}); {retry}",
                  markup=False, highlight=False, soft_wrap=True)


def _execute(plan, out: Path, args: argparse.Namespace, console, suite_name: str) -> tuple[list[dict], dict]:
    """Run the plan's missing episodes with a progress bar; returns (records of the plan, summary)."""
    from tqdm import tqdm

    from envs.observation import ObservationConfig, observation_choices
    from eval.metrics.closed_loop import METRIC_CHOICES
    from eval.metrics.perception import PERCEPTION_CHOICES
    from eval.open_loop import OPEN_LOOP_CHOICES
    from eval.runner import ensure_expert_logs, missing_expert_logs, plan_keys, run, work_list
    from eval.provenance import claim_scenarios, claim_software, software
    from eval.store import ResultsStore
    from eval.summary import write_summary

    policy_options = _prepare_run_dir(plan, out, args)
    packages = _check_software(plan, out)
    fingerprints = _check_scenarios(plan, out)
    claim_software(out, packages)
    claim_scenarios(out, fingerprints)
    store = ResultsStore(out)  # damaged episode files are moved aside and named on stderr as they are found
    executor, workers = _executor(args)
    start = time.perf_counter()
    if plan.needs_expert_logs:
        need = missing_expert_logs(plan)
        if need:
            console.print(f"collecting {len(need)} expert logs into {plan.expert_logs_dir}")
            bar = tqdm(total=len(need), unit="log", dynamic_ncols=True)
            ensure_expert_logs(plan, executor, lambda r: bar.update(1))
            bar.close()
        claim_software(plan.expert_logs_dir, packages)
        claim_scenarios(plan.expert_logs_dir, fingerprints)
    before = work_list(plan, store, args.keep_failed)
    total = len(before.done) + len(before.to_run) + len(before.waiting)
    missing = total - len(before.done)
    retried = f" (of them {before.retried_failures} failed, run again)" if before.retried_failures else ""
    console.print(f"suite [bold]{suite_name}[/bold]: {len(plan.scenarios)} scenarios x {len(plan.seeds)} seeds; "
                  f"policies {', '.join(plan.policies)} (+ expert reference); agents {', '.join(plan.agents)}; "
                  f"plan: {total} episodes, {total - missing} already in {out}, {missing} to run{retried}; "
                  f"{args.executor} executor, {workers} workers"
                  + (f", up to {args.lockstep} highway-env episodes in lockstep per worker"
                     if getattr(args, "lockstep", 1) > 1 else ""))
    bar = tqdm(total=missing, unit="episode", dynamic_ncols=True, disable=missing == 0)

    def on_record(record: dict) -> None:
        bar.update(1)
        if record["status"] != "ok":
            bar.write(f"episode failed: {record['policy']} {record['scenario']} seed {record['seed']} "
                      f"({record['agents']}): {record['error']}")

    run(plan, store, executor, on_record=on_record, keep_failed=args.keep_failed, lockstep=getattr(args, "lockstep", 1))
    bar.close()
    after = work_list(plan, store, args.keep_failed)
    if after.waiting:
        _report_waiting(after, args.keep_failed, console)
    keys = plan_keys(plan) - after.waiting_keys  # an episode without its reference is not scored yet
    records = [r for key, r in after.stored.items() if key in keys]
    wall_s = time.perf_counter() - start
    ran = [r for key, r in after.stored.items() if key in keys and key not in before.done]
    rss = [r.get("worker_peak_rss_mb") for r in ran]
    throughput = {  # of this invocation: the episodes it ran over its whole wall time (references included)
        "episodes_run": len(ran), "wall_time_s": wall_s, "workers": workers, "executor": args.executor,
        "lockstep": getattr(args, "lockstep", 1),
        "episodes_per_min": 60.0 * len(ran) / wall_s if ran else 0.0,
        "worker_peak_rss_mb": max((x for x in rss if x is not None and x == x), default=None),
    }
    summary = write_summary(out / "summary.json", records, {
        "suite": suite_name, "seeds": list(plan.seeds), "policies": list(plan.policies), "agents": list(plan.agents),
        "metric_choices": METRIC_CHOICES, "open_loop_choices": OPEN_LOOP_CHOICES,
        "perception_choices": PERCEPTION_CHOICES, "observation_choices": observation_choices(ObservationConfig()),
        "wall_time_s": wall_s,
        "throughput": throughput,
        "software": software(),
        "expert_logs": plan.expert_logs_dir,
        "policy_options": policy_options,
        "not_scored_yet": [dict(zip(("policy", "scenario", "seed", "agents"), t.key)) for t in after.waiting],
    })
    return records, summary


def _cmd_run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from eval.runner import RunPlan
    from eval.seed_variance import print_pair_stability
    from eval.summary import print_table
    from scenarios.catalog import load_suite

    console = Console()
    suite = load_suite(args.suite)
    policies = _policies_arg(args.policy, "--policy")
    out = Path(args.out or Path("runs") / f"{suite.name}")
    agents = _agents_arg(args.agents)
    plan = RunPlan(scenarios=suite.scenarios, seeds=args.seeds or suite.seeds, policies=policies, agents=agents,
                   policy_options=parse_policy_options(args.policy_option, policies),
                   expert_logs_dir=args.expert_logs or str(out / "expert_logs"),
                   record_dir=str(out / "recordings") if args.record else None)
    records, summary = _execute(plan, out, args, console, suite.name)
    shown = list(policies) + [p for p in ("expert",) if p not in policies]
    for mode in agents:
        if mode == "open-loop":
            from eval.compare import print_open_loop_table

            print_open_loop_table(records, console)
        else:
            print_table(summary, shown, console, agents=mode)
            print_pair_stability(summary["seed_variance"]["pairs"], console, agents=mode)
    _print_throughput(summary["throughput"], console)
    console.print(f"store: {out / 'episodes'}  summary: {out / 'summary.json'}"
                  + (f"  recordings: {plan.record_dir}" if plan.record_dir else ""))
    return 0


def _print_throughput(throughput: dict, console) -> None:
    if not throughput["episodes_run"]:
        return
    rss = throughput["worker_peak_rss_mb"]
    console.print(f"ran {throughput['episodes_run']} episodes in {throughput['wall_time_s']:.0f} s "
                  f"({throughput['episodes_per_min']:.1f} episodes/min, {throughput['workers']} "
                  f"{throughput['executor']} workers)" + (f"; peak RSS of a worker {rss:.0f} MB" if rss else ""))


def _cmd_compare(args: argparse.Namespace) -> int:
    import json

    from rich.console import Console

    from eval.compare import (compare_summary, ground_truth_audit, print_audit, print_correlations, print_headline,
                              print_open_loop_table, print_pseudo_sim_table)
    from eval.correlation import best_predictors, correlation_table
    from eval.report import write_report
    from eval.runner import AGENTS_MODES, RunPlan
    from eval.seed_variance import print_pair_stability
    from eval.store import atomic_write_text
    from eval.summary import print_table, run_meta
    from scenarios.catalog import load_suite

    console = Console()
    suite = load_suite(args.suite)
    policies = _policies_arg(args.policies, "--policies")
    out = Path(args.out or Path("runs") / f"compare-{suite.name}")
    seeds = args.seeds or suite.seeds
    plan = RunPlan(scenarios=suite.scenarios, seeds=seeds, policies=policies, agents=AGENTS_MODES,
                   policy_options=parse_policy_options(args.policy_option, policies),
                   expert_logs_dir=args.expert_logs or str(out / "expert_logs"))
    records, summary = _execute(plan, out, args, console, suite.name)
    shown = list(policies) + [p for p in ("expert",) if p not in policies]
    print_open_loop_table(records, console)
    print_pseudo_sim_table(records, console)
    for mode in ("reactive", "non-reactive"):
        print_table(summary, shown, console, agents=mode)
    for mode in ("reactive", "non-reactive"):
        print_pair_stability(summary["seed_variance"]["pairs"], console, agents=mode)
    correlations = correlation_table(records, n_boot=args.bootstrap)
    print_correlations(correlations, console)
    best = best_predictors(correlations)
    print_headline(best, console)
    audit = ground_truth_audit(plan.expert_logs_dir, set(plan.scenarios), set(seeds))
    print_audit(audit, console)
    atomic_write_text(out / "compare.json", json.dumps({"correlations": correlations, "audit": audit,
                                                        "seed_variance": summary["seed_variance"],
                                                        "best_predictors": best,
                                                        **compare_summary(records)}, indent=1,
                                                       default=str, allow_nan=True))
    meta = run_meta(summary)
    report = write_report(out, records, correlations, audit, meta, _scene_pictures(plan.expert_logs_dir, records))
    console.print(f"comparison: {out / 'compare.json'}  report: {report}")
    return 0


def _scene_pictures(logs_dir: str | Path, records: list[dict]) -> list:
    """The report's scene pictures from the expert logs of the records' scenarios and seeds (none without logs)."""
    from eval.report.scenes import scene_pictures

    seeds: dict[str, set[int]] = {}
    for r in records:
        seeds.setdefault(r["scenario"], set()).add(int(r["seed"]))
    return scene_pictures(logs_dir, seeds) if Path(logs_dir).is_dir() else []


def _cmd_report(args: argparse.Namespace) -> int:
    import json

    from rich.console import Console

    from eval.compare import ground_truth_audit
    from eval.report import write_report
    from eval.store import ResultsStore
    from eval.summary import run_meta

    console = Console()
    run_dir = Path(args.run_dir)
    if not (run_dir / "episodes").is_dir():
        raise UsageError(f"{run_dir}: not a run directory (no episodes/ folder)")
    meta = {}
    if (run_dir / "summary.json").exists():
        try:
            summary = json.loads((run_dir / "summary.json").read_text())
            meta = run_meta(summary)
        except (ValueError, AttributeError) as err:  # e.g. cut short by an older version's in-place write
            print(f"warning: {run_dir / 'summary.json'} is unreadable ({type(err).__name__}: {err}); "
                  f"reporting the episodes without it (a rerun of the run writes it again)", file=sys.stderr)
    waiting = {tuple(e[k] for k in ("policy", "scenario", "seed", "agents")) for e in meta.get("not_scored_yet", [])}
    records = [r for r in ResultsStore(run_dir).records()
               if (r["policy"], r["scenario"], r["seed"], r["agents"]) not in waiting]
    logs = Path(meta.get("expert_logs") or run_dir / "expert_logs")
    audit = ground_truth_audit(logs) if (logs / "episodes").is_dir() else []
    path = write_report(run_dir, records, None, audit, meta, _scene_pictures(logs, records))
    console.print(f"report: {path}")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from eval.recording import RecordingError, view

    try:
        view(args.file)
    except (RecordingError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from eval.policies import UnknownPolicyError, known_policy_names, policy_entry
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
    for col in ("policy", "from", "description"):
        policies.add_column(col)
    for name in known_policy_names():
        try:
            entry = policy_entry(name)
            policies.add_row(name, entry.source, entry.description)
        except UnknownPolicyError as err:  # a broken or colliding installed policy: say so, list the rest
            policies.add_row(name, "-", f"[red]{err}[/red]")
    console.print(policies)
    console.print("Any importable factory runs too: --policy package.module:factory")
    return 0


def _cmd_collect(args: argparse.Namespace) -> int:
    from rich.console import Console
    from tqdm import tqdm

    from envs.perturbation import ControlNoise
    from eval.collect import collect_episode, failed_collect_record, plan_collection
    from eval.policies import PolicyOptionError, resolve_policy_options
    from eval.policies.expert import ExpertConfig
    from eval.runner import MAX_EPISODES_PER_PLAN, LocalExecutor
    from scenarios.catalog import get_scenario, load_suite
    from envs.shards import SOURCES, SPLITS, write_manifest

    console = Console()
    suite = load_suite(args.suite)
    out = Path(args.out)
    splits = {"train": args.train_seeds, "val": args.val_seeds, "test": args.test_seeds or suite.seeds}
    seen: dict[int, str] = {}
    for split, seeds in splits.items():
        for s in seeds:
            if s in seen and seen[s] != split:
                raise UsageError(f"seed {s} is in both the {seen[s]} and the {split} split; splits are by seed")
            seen[s] = split
    sources = tuple(dict.fromkeys(x.strip() for x in args.sources.split(",") if x.strip()))
    if not sources or any(x not in SOURCES for x in sources):
        raise UsageError(f"--sources: expected some of {', '.join(SOURCES)}, got {args.sources!r}")
    perturbed_splits = tuple(x.strip() for x in args.perturbed_splits.split(",") if x.strip())
    if any(x not in SPLITS for x in perturbed_splits):
        raise UsageError(f"--perturbed-splits: expected some of {', '.join(SPLITS)}, got {args.perturbed_splits!r}")
    driver = _policies_arg(args.driver, "--driver")
    if len(driver) != 1:
        raise UsageError(f"--driver: expected one policy, got {args.driver!r}")
    try:
        driver_options = resolve_policy_options(driver[0], {"checkpoint": args.driver_checkpoint}) \
            if args.driver_checkpoint else ()
    except PolicyOptionError as err:
        raise UsageError(f"--driver-checkpoint: {err}") from None
    size = sum(len(seeds) * (len(sources) if split in perturbed_splits else 1) for split, seeds in splits.items())
    if size * len(suite.scenarios) > MAX_EPISODES_PER_PLAN:
        raise UsageError(f"the collection has up to {size * len(suite.scenarios):,} episodes, more than the "
                         f"{MAX_EPISODES_PER_PLAN:,} one run may hold; collect fewer seeds")
    check_writable(out)
    simulator_of = {s: get_scenario(s).simulator for s in suite.scenarios}
    noise = ControlNoise(args.noise_accel, args.noise_steer, args.noise_tau)
    expert_options = (("use_autopilot", False),) if args.planner_labels_on_sumo else ()
    if args.planner_merge_headway is not None:
        try:
            ExpertConfig(merge_headway_s=args.planner_merge_headway)  # the expert's own check, before any episode
        except ValueError as err:
            raise UsageError(f"--planner-merge-headway: {err}") from None
        expert_options += (("merge_headway_s", args.planner_merge_headway),)
    tasks = []
    for split, seeds in splits.items():
        split_sources = sources if split in perturbed_splits else ("expert",)
        tasks += plan_collection(suite.scenarios, {split: seeds}, str(out), split_sources, noise, driver[0],
                                 driver_options, simulator_of=simulator_of, expert_options=expert_options,
                                 tag=args.tag, ego_history_at_start=args.ego_history_at_start)
    missing = [t for t in tasks if not t.path.exists()]
    console.print(f"collect [bold]{suite.name}[/bold] into {out}: {len(tasks)} episodes "
                  f"({len(tasks) - len(missing)} already there), sources {', '.join(sources)}")
    bar = tqdm(total=len(missing), unit="episode", dynamic_ncols=True, disable=not missing)
    failed = []

    def on_done(record: dict) -> None:
        bar.update(1)
        if record["status"] != "ok":
            failed.append(record)
            bar.write(f"episode failed: {record['key']}: {record['error']}")

    LocalExecutor(args.workers or os.cpu_count() or 1).map(missing, on_done, fn=collect_episode,
                                                           on_failure=failed_collect_record)
    bar.close()
    manifest = write_manifest(out)
    console.print(f"manifest: {out / 'manifest.json'}; frames by split {manifest['frames_by_split']}, "
                  f"episodes by split {manifest['episodes_by_split']}; {len(failed)} failed")
    return 0 if not failed else 1


def parse_model_options(items: list[str] | None) -> dict:
    """['ego_history_query=false', ...] -> {'ego_history_query': False}, typed by `SparseADConfig`'s fields;
    ValueError naming the bad item (unknown field, a field that cannot be given as text, a bad value)."""
    import dataclasses
    import typing

    from eval.policies import parse_value, settable
    from sparsead.config import SparseADConfig

    hints = typing.get_type_hints(SparseADConfig)
    names = {f.name for f in dataclasses.fields(SparseADConfig)} - {"name"}
    out = {}
    for item in items or []:
        key, eq, text = item.partition("=")
        if not eq or key not in names:
            raise ValueError(f"--model-option {item!r}: expected FIELD=VALUE with FIELD a SparseADConfig field")
        if not settable(hints[key]):
            raise ValueError(f"--model-option {item!r}: {key} ({hints[key]}) cannot be given on the command line")
        try:
            out[key] = parse_value(text, hints[key])
        except ValueError as err:
            raise ValueError(f"--model-option {item!r}: {err}") from None
    return out


def _cmd_train(args: argparse.Namespace) -> int:
    import json

    from rich.console import Console

    console = Console()
    out = Path(args.out)
    if args.model == "ego-mlp":
        from sparsead.training.train_ego import train_ego_mlp_on_dataset

        checkpoint = args.checkpoint or str(out / "ego_mlp.safetensors")
        rec = train_ego_mlp_on_dataset(args.data, checkpoint, tuple(args.sources.split(",")), args.epochs, args.seed)
        out.mkdir(parents=True, exist_ok=True)
        (out / "ego_mlp_history.json").write_text(json.dumps(rec, indent=1))
        console.print(f"ego-mlp: {rec['train_frames']} frames, val L2 {rec['final_val_l2_m']:.3f} m, "
                      f"{rec['wall_time_s']:.0f} s -> {checkpoint}")
        return 0
    from tqdm import tqdm

    from eval.metrics.open_loop import l2_errors
    from sparsead.training.train import TrainConfig, save_training_outputs, train

    given = {"steps": args.steps, "clips": args.clips, "burn_in_frames": args.burn_in, "train_frames": args.train_frames,
             "memoryless_clip_fraction": args.memoryless_clips, "drive_off_clip_weight": args.drive_off_weight,
             "ego_past_dropout": args.ego_past_dropout,
             "val_every_steps": args.val_every, "lr": args.lr,
             "planner_fraction": args.planner_fraction, "init_checkpoint": args.init_from,
             "warm_start_checkpoint": args.warm_start_from, "warm_lr_scale": args.warm_lr_scale}  # unset: TrainConfig's
    try:
        overrides = parse_model_options(args.model_option)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    cfg = TrainConfig(model=args.config, data_root=args.data, sources=tuple(args.sources.split(",")), seed=args.seed,
                      threads=args.threads, model_overrides=overrides,
                      **{k: v for k, v in given.items() if v is not None}, stop_after_steps=args.stop_after)
    checkpoint = args.checkpoint or str(out / f"sparsead_{args.config}.safetensors")
    bar = tqdm(total=min(cfg.steps, cfg.stop_after_steps or cfg.steps), unit="step", dynamic_ncols=True)

    def progress(step: int, row: dict) -> None:
        if "validation" in row:
            v = row["validation"]
            bar.write(f"step {v['step']}: val L2 avg {v['l2_avg__running_mean']:.3f} m (running_mean), "
                      f"{v['l2_avg__per_step']:.3f} m (per_step), {v['frames']} frames")
        else:
            bar.n = step + 1
            bar.set_postfix(loss=f"{row['total']:.2f}", plan=f"{row['plan_reg']:.3f}", epoch=row["epoch"])
            bar.refresh()

    result = train(cfg, progress, plan_metric=l2_errors)
    bar.close()
    record = save_training_outputs(result, cfg, out, checkpoint)
    v = record["validation"][-1]
    console.print(f"trained {args.config} on {result.train_frames} frames ({result.train_episodes} episodes) in "
                  f"{result.wall_time_s / 60:.1f} min, peak RSS {result.peak_rss_mb:.0f} MB; final val L2 avg "
                  f"{v['l2_avg__running_mean']:.3f} m running_mean / {v['l2_avg__per_step']:.3f} m per_step")
    if cfg.drive_off_clip_weight != 1.0:
        console.print(f"drive-off clips (weight {cfg.drive_off_clip_weight:g}): "
                      f"{100 * result.drive_off_clip_share:.1f} % of the drawn clips (expected)")
    if cfg.ego_past_dropout > 0.0:
        console.print(f"ego past dropout: {100 * cfg.ego_past_dropout:g} % of the trained frames (expected)")
    console.print(f"checkpoint: {checkpoint} ({Path(checkpoint).stat().st_size / 1e6:.1f} MB); "
                  f"curve: {out / 'training_curve.png'}")
    return 0


def _add_resume_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fresh", action="store_true",
                        help="start the run directory over: remove its episodes, summary.json, recorded policy "
                             "options and package versions first (expert logs and recordings stay)")
    parser.add_argument("--keep-failed", action="store_true",
                        help="keep failed episode records on resume instead of running those episodes again")


def build_parser() -> argparse.ArgumentParser:
    from envs.observation import EGO_HISTORY_AT_START, ObservationConfig
    from eval.runner import MAX_EPISODES_PER_PLAN, MAX_SEED

    parser = OneLineParser(prog="sparsead", description="Closed-loop evaluation of driving planners.")
    sub = parser.add_subparsers(dest="command", required=True)
    run_p = sub.add_parser("run", help="run a suite closed loop and summarise it")
    run_p.add_argument("--suite", default="smoke", help="suite name (see `sparsead list`) or a suite .toml")
    run_p.add_argument("--policy", default="expert", help="policy name, or several comma-separated")
    run_p.add_argument("--seeds", type=parse_seeds, default=None,
                       help=f"e.g. 1-5 or 1,4,9 (default: the suite's); at most {MAX_SEEDS:,} seeds, each at "
                            f"most {MAX_SEED}, and a plan holds at most {MAX_EPISODES_PER_PLAN:,} episodes")
    run_p.add_argument("--out", default=None,
                       help="run directory (default runs/<suite>); rerun to resume (refused if the policy options, "
                            "checkpoint content included, differ from those it was run with)")
    run_p.add_argument("--workers", type=positive_int, default=None, help="parallel episodes (default: number of cores)")
    run_p.add_argument("--lockstep", type=positive_int, default=1, metavar="N",
                       help="each worker steps up to N highway-env episodes of a policy at once, planning them in one "
                            "batched call (SparseAD, ego-MLP; others act one by one); records equal the default's "
                            "up to float rounding (default 1: one episode at a time)")
    run_p.add_argument("--executor", choices=("local", "ray"), default="local")
    run_p.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    run_p.add_argument("--agents", default="reactive",
                       help="agents modes, comma-separated: reactive, non-reactive (expert-log replay), open-loop")
    run_p.add_argument("--expert-logs", default=None, help="expert logs folder (default RUN_DIR/expert_logs)")
    run_p.add_argument("--record", action="store_true", help="write a rerun .rrd per closed-loop episode")
    run_p.add_argument("--policy-option", action="append", metavar="POLICY:KEY=VALUE",
                       help="an option for a policy's constructor, e.g. sparsead:checkpoint=my.safetensors or "
                            "sparsead:untrained=true; parsed against its signature (bool, int, float, path, choice)")
    _add_resume_flags(run_p)
    run_p.set_defaults(func=_cmd_run)
    cmp_p = sub.add_parser("compare", help="open loop vs closed loop (reactive, non-reactive) on the same scenarios")
    cmp_p.add_argument("--suite", default="smoke")
    cmp_p.add_argument("--policies", default="sparsead,ego-mlp,constant-velocity,sparsead-degraded")
    cmp_p.add_argument("--seeds", type=parse_seeds, default=None)
    cmp_p.add_argument("--out", default=None, help="run directory (default runs/compare-<suite>); rerun to resume")
    cmp_p.add_argument("--expert-logs", default=None, help="expert logs folder (default RUN_DIR/expert_logs)")
    cmp_p.add_argument("--policy-option", action="append", metavar="POLICY:KEY=VALUE",
                       help="an option for a policy's constructor (as for `run`)")
    cmp_p.add_argument("--bootstrap", type=positive_int, default=2000, help="bootstrap resamples for the intervals")
    cmp_p.add_argument("--workers", type=positive_int, default=None)
    _add_resume_flags(cmp_p)
    cmp_p.add_argument("--executor", choices=("local", "ray"), default="local")
    cmp_p.add_argument("--address", default=None)
    cmp_p.set_defaults(func=_cmd_compare)
    rep_p = sub.add_parser("report", help="write RUN_DIR/report.html (tables and plots, one self-contained file)")
    rep_p.add_argument("run_dir")
    rep_p.set_defaults(func=_cmd_report)
    view_p = sub.add_parser("view", help="open a .rrd recording in the rerun viewer")
    view_p.add_argument("file")
    view_p.set_defaults(func=_cmd_view)
    col = sub.add_parser("collect", help="record expert episodes into a training / open-loop dataset")
    col.add_argument("--suite", default="default", help="suite name or .toml: its scenarios are collected")
    col.add_argument("--train-seeds", type=parse_seeds, default=parse_seeds("100-129"))
    col.add_argument("--val-seeds", type=parse_seeds, default=parse_seeds("130-134"))
    col.add_argument("--test-seeds", type=parse_seeds, default=None, help="default: the suite's own seeds")
    col.add_argument("--sources", default="expert,dart",
                     help="expert, dart (perturbed expert) and/or dagger (--driver drives, the expert labels); "
                          "dart and dagger on highway-env only")
    col.add_argument("--driver", default="expert", help="the policy that drives dagger episodes")
    col.add_argument("--driver-checkpoint", default=None, help="checkpoint option for --driver")
    col.add_argument("--planner-labels-on-sumo", action="store_true",
                     help="dart / dagger on SUMO too, labelled by our planner instead of SUMO's driver")
    col.add_argument("--planner-merge-headway", type=float, default=None, metavar="S",
                     help="our planner, where it labels dart / dagger states, merges with traffic that joins its "
                          "path with this headway, s (ExpertConfig.merge_headway_s; default: yields to it as to "
                          "crossing traffic, as every shipped dataset was labelled)")
    col.add_argument("--perturbed-splits", default="train", help="splits that get the perturbed sources")
    col.add_argument("--ego-history-at-start", choices=tuple(EGO_HISTORY_AT_START),
                     default=ObservationConfig.ego_history_at_start,
                     help="the ego's past at an episode's first frames (envs.observation.ObservationConfig): "
                          "none (the default, as runs drive and every shipped dataset was recorded), or "
                          "steady motion up to its spawn state")
    col.add_argument("--tag", default="", help="a name for this round of dart / dagger episodes (e.g. round2): "
                     "their shards sit beside an earlier round's in the same dataset root")
    col.add_argument("--noise-accel", type=float, default=0.8, help="DART acceleration noise std, m/s^2")
    col.add_argument("--noise-steer", type=float, default=0.02, help="DART steering noise std, rad")
    col.add_argument("--noise-tau", type=float, default=1.0, help="DART noise correlation time, s")
    col.add_argument("--out", default="data/expert", help="dataset root; rerun to resume")
    col.add_argument("--workers", type=positive_int, default=None)
    col.set_defaults(func=_cmd_collect)
    tr = sub.add_parser("train", help="train SparseAD (or the ego-status MLP) on collected expert data")
    tr.add_argument("--model", choices=("sparsead", "ego-mlp"), default="sparsead")
    tr.add_argument("--config", default="small", help="SparseAD config: tiny, small, base")
    tr.add_argument("--model-option", action="append", metavar="FIELD=VALUE",
                    help="a SparseAD config field replaced, e.g. ego_history_query=false (the zero-history ablation)")
    tr.add_argument("--data", default="data/expert", help="dataset root written by `sparsead collect`")
    tr.add_argument("--sources", default="expert,dart", help="training sources (expert, dart, dagger)")
    tr.add_argument("--steps", type=int, default=None, help="SparseAD optimiser steps (default: TrainConfig's)")
    tr.add_argument("--clips", type=int, default=None, help="SparseAD clips per step, the batch size")
    tr.add_argument("--burn-in", type=int, default=None,
                    help="SparseAD frames per clip run without gradient to fill the memory")
    tr.add_argument("--train-frames", type=int, default=None,
                    help="SparseAD frames per clip trained, memory carried between them")
    tr.add_argument("--memoryless-clips", type=float, default=None, metavar="FRACTION",
                    help="SparseAD: fraction of clips whose memory starts empty at their first trained frame "
                         "(an episode's first frame with an ego past); default 0")
    tr.add_argument("--drive-off-weight", type=float, default=None, metavar="W",
                    help="SparseAD: clips with a frame where the ego stands and its label drives off are drawn W "
                         "times as often (behaviour cloning's inertia problem); default 1")
    tr.add_argument("--ego-past-dropout", type=float, default=None, metavar="P",
                    help="SparseAD: a trained frame's ego query sees no past (poses, motion memory) with probability "
                         "P (ChauffeurNet's past motion dropout, against behaviour cloning's inertia); default 0")
    tr.add_argument("--val-every", type=int, default=None, help="SparseAD steps between validations")
    tr.add_argument("--stop-after", type=int, default=None,
                    help="stop after this many steps on the full run's schedule (to check a rebuild reproduces)")
    tr.add_argument("--init-from", default=None, metavar="CHECKPOINT",
                    help="fine-tune: start SparseAD from these weights (their config and anchors), e.g. a DAgger round")
    tr.add_argument("--warm-start-from", default=None, metavar="CHECKPOINT",
                    help="SparseAD: start from this checkpoint's config (with --model-option applied, e.g. "
                         "token_source=raster) and every weight the new model shares with it; the rest fresh")
    tr.add_argument("--warm-lr-scale", type=float, default=None, metavar="S",
                    help="SparseAD warm start: the loaded weights train at S times the learning rate; default 0.25")
    tr.add_argument("--lr", type=float, default=None, help="SparseAD peak learning rate")
    tr.add_argument("--planner-fraction", type=float, default=None,
                    help="SparseAD: last fraction of the steps that trains the planner only (1: perception frozen)")
    tr.add_argument("--epochs", type=int, default=60, help="ego-MLP epochs")
    tr.add_argument("--threads", type=int, default=2)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--out", default="runs/train", help="history, curve and (default) checkpoint go here")
    tr.add_argument("--checkpoint", default=None, help="checkpoint path (default: in --out)")
    tr.set_defaults(func=_cmd_train)
    list_p = sub.add_parser("list", help="show suites, scenarios and policies")
    list_p.set_defaults(func=_cmd_list)
    return parser


def main(argv: list[str] | None = None) -> int:
    from eval.policies import PolicyOptionError
    from eval.runner import PlanError
    from eval.store import OptionsConflictError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ScenarioError, UsageError, PlanError, PolicyOptionError, OptionsConflictError) as err:
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    except KeyError as err:
        print(f"error: {err.args[0]}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
