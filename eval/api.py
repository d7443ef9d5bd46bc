"""Run a suite from Python (a notebook, a script): the same plan, run directory, resume, expert
reference and summary as `sparsead run`, returning the episode table.

    from eval.api import run_suite

    table = run_suite("smoke", ["constant-velocity", MyPlanner()], seeds=[0], out="runs/mine")
    table.to_pandas().groupby("policy").episode_score.mean()

A policy is a name `sparsead run --policy` takes (built in, installed, `package.module:factory`) or a
policy object (`reset(seed)`, `act(observation)`), run in this process under its `name` attribute
(or its class name); objects need `workers=1`, as they cannot be sent to worker processes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa

from envs.policy import Policy


@dataclass(frozen=True)
class ExecutionOptions:
    """How a run executes (the CLI's flags of the same names)."""

    workers: int = 1
    executor: str = "local"  # or "ray"
    address: str | None = None  # Ray cluster address
    fresh: bool = False  # start the run directory over
    keep_failed: bool = False  # keep failed episodes on resume instead of running them again


def _policy_name(policy: str | Policy) -> str:
    if isinstance(policy, str):
        return policy
    return str(getattr(policy, "name", None) or type(policy).__name__)


def run_suite(
    suite: str | Path = "smoke",
    policies: Sequence[str | Policy] = ("sparsead",),
    seeds: Sequence[int] | None = None,
    agents: Sequence[str] = ("reactive",),
    out: str | Path | None = None,
    policy_options: Mapping[str, Mapping[str, Any]] | None = None,
    workers: int = 1,
    fresh: bool = False,
    keep_failed: bool = False,
    quiet: bool = False,
) -> pa.Table:
    """Run `suite` (a name or a .toml) for `policies` on `seeds` (default: the suite's) and agents
    modes, into `out` (default runs/<suite>; rerun to resume), print the summary tables unless
    `quiet`, and return one row per episode of the plan (the expert reference included) with every
    metric, as in the run's Parquet files. `policy_options`: {policy name: {option: value or text}}.
    Bad input raises ValueError naming it."""
    from rich.console import Console

    from eval import runner
    from eval.cli import UsageError, _execute
    from eval.policies import UnknownPolicyError, policy_entry, register_object, unregister_object
    from eval.runner import PlanError, RunPlan
    from eval.summary import print_table
    from scenarios.catalog import load_suite

    names = [_policy_name(p) for p in policies]
    if len(set(names)) != len(names):
        raise ValueError(f"policies: a name appears twice in {names}")
    objects = {n: p for n, p in zip(names, policies) if not isinstance(p, str)}
    if objects and workers != 1:
        raise ValueError(f"policy objects ({', '.join(objects)}) run in this process only: pass workers=1, "
                         "or give them as import paths package.module:factory")
    console = Console(quiet=quiet)
    spec = load_suite(str(suite))
    out = Path(out) if out is not None else Path("runs") / spec.name
    try:
        for name, obj in objects.items():
            register_object(name, obj)
        for name in names:
            policy_entry(name)
        plan = RunPlan(scenarios=spec.scenarios, seeds=tuple(seeds) if seeds is not None else spec.seeds,
                       policies=tuple(names), agents=tuple(agents),
                       policy_options={p: tuple(dict(kv).items()) for p, kv in (policy_options or {}).items()},
                       expert_logs_dir=str(out / "expert_logs"))
        records, summary = _execute(plan, out, ExecutionOptions(workers, fresh=fresh, keep_failed=keep_failed),
                                    console, spec.name)
    except (UsageError, PlanError, UnknownPolicyError) as err:
        raise ValueError(str(err)) from None
    finally:
        for name in objects:
            unregister_object(name)
            runner.forget_policy(name)
    shown = names + [p for p in ("expert",) if p not in names]
    for mode in agents:
        if mode != "open-loop":
            print_table(summary, shown, console, agents=mode)
    return pa.Table.from_pylist(records)
