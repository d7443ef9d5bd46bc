"""Suite x policies x seeds x agents modes: episodes in parallel workers, each record stored as it ends.

The expert's run of each (scenario, seed) is the progress reference, so it runs first (once; it is
kept in the store like any other episode). Agents modes: `reactive` (the simulator's traffic, the
default), `non-reactive` (the traffic replays the expert's logged run) and `open-loop` (the policy
plans along the expert's log and is scored against its future). The last two read expert logs
(`sparsead.dataset` shards), which are collected once per (scenario, seed) before they are needed.
Executors: local worker processes (default) or Ray.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Callable, Iterable

from eval.store import ResultsStore

REFERENCE_POLICY = "expert"
REACTIVE = "reactive"
NON_REACTIVE = "non-reactive"
OPEN_LOOP = "open-loop"
AGENTS_MODES = (REACTIVE, NON_REACTIVE, OPEN_LOOP)


@dataclass(frozen=True)
class EpisodeTask:
    scenario: str
    seed: int
    policy: str
    policy_options: tuple = ()  # (key, value) pairs, hashable so workers can cache policies
    agents: str = REACTIVE
    expert_progress_m: float | None = None
    expert_log: str | None = None  # shard of the expert's run (non-reactive and open-loop)
    record_dir: str | None = None  # write a rerun recording of the episode here (closed loop)

    @property
    def key(self) -> tuple:
        return (self.policy, self.scenario, self.seed, self.agents)


# Per worker process: envs by scenario and policies by (name, options), reused across episodes.
_ENVS: dict = {}
_POLICIES: dict = {}


def run_episode(task: EpisodeTask) -> dict:
    """Run one episode in this process and return its flat record (never raises)."""
    from envs.env import ClosedLoopEnv
    from eval.metrics.closed_loop import compute_closed_loop_metrics
    from eval.policies import make_policy
    from eval.rollout import rollout
    from scenarios.catalog import get_scenario

    record = failed_record(task, "")  # filled in as the episode gets along
    record["worker_pid"] = os.getpid()
    start = time.perf_counter()
    try:
        spec = get_scenario(task.scenario)
        record.update(family=spec.family, simulator=spec.simulator)
        policy_key = (task.policy, task.policy_options)
        policy = _POLICIES.get(policy_key)
        if policy is None:
            policy = _POLICIES[policy_key] = make_policy(task.policy, **dict(task.policy_options))
        if task.agents == OPEN_LOOP:  # no simulator: the policy plans along the expert's log
            record.update(_open_loop(task, policy))
            record["wall_time_s"] = time.perf_counter() - start
            return record
        env = _ENVS.get(task.scenario)
        if env is None:
            env = _ENVS[task.scenario] = ClosedLoopEnv(spec)
        options = None
        if task.agents == NON_REACTIVE:
            from envs.replay import LoggedAgents
            from sparsead.dataset import load_episode_log

            options = {"replay_log": LoggedAgents(load_episode_log(task.expert_log), scenario=task.scenario)}
        result = rollout(env, policy, task.seed, keep_plans=task.record_dir is not None, reset_options=options)
        record.update(steps=result.steps, end_reason=result.end_reason, act_time_s=result.act_time_s)
        if result.log is None:
            record["error"] = result.error
            _ENVS.pop(task.scenario, None)  # a failed simulator is not reused
        else:
            log = result.log
            record.update(ticks=log.num_ticks, sim_time_s=log.duration_s)
            record.update(compute_closed_loop_metrics(log, task.expert_progress_m))
            record["status"] = "ok"
            if task.record_dir is not None:
                record["recording"] = _record(task, env, result, spec.ticks_per_plan)
    except Exception as err:
        record["error"] = f"{type(err).__name__}: {err}"
        _ENVS.pop(task.scenario, None)
    record["wall_time_s"] = time.perf_counter() - start
    return record


def _open_loop(task: EpisodeTask, policy) -> dict:
    from eval.open_loop import open_loop_record
    from sparsead.dataset import load_episode

    rec = open_loop_record(load_episode(task.expert_log), task.policy, policy)
    return {k: v for k, v in rec.items() if k not in ("policy", "scenario", "seed", "agents")}


def _record(task: EpisodeTask, env, result, ticks_per_plan: int) -> str:
    """Write the episode's rerun recording; a failure is reported in the record, the episode stands."""
    from pathlib import Path

    from eval.recording import plan_times_for, record_episode
    from eval.store import episode_file_stem

    try:
        path = Path(task.record_dir) / f"{episode_file_stem(task.key)}.rrd"
        return str(record_episode(path, result.log, env.unwrapped.backend.static_map(), result.plans,
                                  plan_times_for(result.log, len(result.plans), ticks_per_plan),
                                  title=f"{task.policy} on {task.scenario} seed {task.seed} ({task.agents})"))
    except Exception as err:
        return f"failed: {type(err).__name__}: {err}"


def failed_record(task: EpisodeTask, error: str) -> dict:
    """The record of an episode that produced nothing (the base every record starts from)."""
    return {"policy": task.policy, "scenario": task.scenario, "seed": task.seed, "agents": task.agents,
            "family": "", "simulator": "", "status": "failed", "error": error, "end_reason": "error",
            "steps": 0, "ticks": 0, "sim_time_s": 0.0, "wall_time_s": 0.0, "act_time_s": 0.0,
            "expert_progress_m": math.nan if task.expert_progress_m is None else task.expert_progress_m,
            "worker_pid": -1}


# ----------------------------------------------------------------------------------------------
def _init_worker() -> None:
    # One BLAS / torch thread per worker: workers already use every core, and oversubscribed
    # OpenMP threads made a 25 ms SparseAD step take over a second.
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"


class LocalExecutor:
    """Worker processes on this machine; a worker that dies fails only the episode it ran."""

    MAX_ATTEMPTS = 2  # an episode in flight when a worker died is retried once

    def __init__(self, workers: int):
        self.workers = max(1, workers)

    def map(self, tasks: list, on_done: Callable[[dict], None], fn: Callable = run_episode,
            on_failure: Callable = failed_record) -> None:
        """Run `fn(task)` for every task (each has a `key`); `on_failure(task, message)` makes the
        record of a task whose worker died twice."""
        if self.workers == 1:
            for task in tasks:
                on_done(fn(task))
            return
        pending = list(tasks)
        attempts = {t.key: 0 for t in tasks}
        context = multiprocessing.get_context("spawn")  # fresh interpreters: libsumo and torch threads stay sane
        while pending:
            pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=context, initializer=_init_worker)
            in_flight = {}
            try:
                while pending or in_flight:
                    while pending and len(in_flight) < self.workers:
                        task = pending.pop(0)
                        attempts[task.key] += 1
                        in_flight[pool.submit(fn, task)] = task
                    done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                    for future in done:
                        task = in_flight.pop(future)
                        on_done(future.result())
            except BrokenProcessPool:
                for task in in_flight.values():
                    if attempts[task.key] >= self.MAX_ATTEMPTS:
                        on_done(on_failure(task, "worker process died during the episode"))
                    else:
                        pending.insert(0, task)
            finally:
                pool.shutdown(wait=False, cancel_futures=True)


class RayExecutor:
    """Episodes as Ray tasks, on a local Ray instance or a cluster at `address`."""

    def __init__(self, workers: int, address: str | None = None, temp_dir: str | None = None):
        self.workers, self.address, self.temp_dir = max(1, workers), address, temp_dir

    def map(self, tasks: list, on_done: Callable[[dict], None], fn: Callable = run_episode,
            on_failure: Callable = failed_record) -> None:
        import ray

        started_here = not ray.is_initialized()
        if started_here:
            if self.address:
                ray.init(address=self.address, log_to_driver=False)
            else:
                ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False, _temp_dir=self.temp_dir)
        remote = ray.remote(max_retries=1)(fn)
        refs = {remote.remote(task): task for task in tasks}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    task = refs.pop(ref)
                    try:
                        on_done(ray.get(ref))
                    except Exception as err:  # the task's worker died
                        on_done(on_failure(task, f"ray task failed: {type(err).__name__}: {err}"))
        finally:
            if started_here:
                ray.shutdown()


# ----------------------------------------------------------------------------------------------
@dataclass
class RunPlan:
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    policies: tuple[str, ...]
    policy_options: dict[str, tuple] = field(default_factory=dict)
    agents: tuple[str, ...] = (REACTIVE,)
    expert_logs_dir: str | None = None  # where expert logs are read / collected (needed by non-reactive, open-loop)
    record_dir: str | None = None  # rerun recordings of closed-loop episodes

    def __post_init__(self) -> None:
        bad = [a for a in self.agents if a not in AGENTS_MODES]
        if bad:
            raise ValueError(f"unknown agents mode(s) {bad}; known: {AGENTS_MODES}")
        if self.needs_expert_logs and not self.expert_logs_dir:
            raise ValueError("agents modes non-reactive / open-loop need expert_logs_dir")

    @property
    def needs_expert_logs(self) -> bool:
        return any(a != REACTIVE for a in self.agents)


def expert_log_path(logs_dir: str, scenario: str, seed: int) -> str:
    from sparsead.dataset import shard_path

    return str(shard_path(logs_dir, f"{scenario}__seed{seed}__expert"))


def applicable(policy: str, scenario: str, agents: str) -> bool:
    """Open loop needs a policy that plans from observations; SUMO's expert is SUMO's own driver,
    which cannot see replayed agents, so it has no non-reactive run."""
    if agents == OPEN_LOOP:
        return not _is_privileged(policy)
    if agents == NON_REACTIVE and policy == REFERENCE_POLICY:
        from scenarios.catalog import get_scenario

        return get_scenario(scenario).simulator != "sumo"
    return True


def _is_privileged(policy: str) -> bool:
    from eval.policies import POLICIES

    return POLICIES[policy][2] if policy in POLICIES else False


def ensure_expert_logs(plan: RunPlan, executor, on_done: Callable[[dict], None] | None = None) -> list[dict]:
    """Collect the expert log of every (scenario, seed) that lacks one; returns their status records."""
    from pathlib import Path

    from eval.collect import CollectTask, collect_episode, failed_collect_record
    from sparsead.dataset import write_manifest

    tasks = [CollectTask(s, seed, "test", "expert", plan.expert_logs_dir) for s in plan.scenarios for seed in plan.seeds]
    missing = [t for t in tasks if not t.path.exists()]
    done: list[dict] = []

    def keep(record: dict) -> None:
        done.append(record)
        if on_done:
            on_done(record)

    if missing:
        executor.map(missing, keep, fn=collect_episode, on_failure=failed_collect_record)
    if Path(plan.expert_logs_dir, "episodes").exists():
        write_manifest(plan.expert_logs_dir)
    return done


def run(plan: RunPlan, store: ResultsStore, executor, progress: Callable[[int], Iterable] | None = None,
        on_record: Callable[[dict], None] | None = None) -> list[dict]:
    """Run every missing episode of `plan` into `store`; returns the records written now."""
    written: list[dict] = []

    def keep(record: dict) -> None:
        store.write(record)
        written.append(record)
        if on_record:
            on_record(record)

    references = [EpisodeTask(s, seed, REFERENCE_POLICY, plan.policy_options.get(REFERENCE_POLICY, ()),
                              record_dir=plan.record_dir) for s in plan.scenarios for seed in plan.seeds]
    missing_refs = [t for t in references if not store.has(t.key)]
    if missing_refs:
        executor.map(missing_refs, keep)
    expert_progress = {(r["scenario"], r["seed"]): r.get("ego_progress_m")
                       for r in store.records(f"policy = '{REFERENCE_POLICY}' AND status = 'ok' AND agents = '{REACTIVE}'")}
    if plan.needs_expert_logs:
        ensure_expert_logs(plan, executor)
    tasks = [t for t in plan_tasks(plan, expert_progress) if not store.has(t.key)]
    if tasks:
        executor.map(tasks, keep)
    return written


def plan_tasks(plan: RunPlan, expert_progress: dict | None = None) -> list[EpisodeTask]:
    """Every episode of the plan except the reactive expert references."""
    expert_progress = expert_progress or {}
    tasks = []
    for agents in plan.agents:
        for policy in plan.policies:
            if policy == REFERENCE_POLICY and agents == REACTIVE:
                continue
            for scenario in plan.scenarios:
                if not applicable(policy, scenario, agents):
                    continue
                for seed in plan.seeds:
                    log = expert_log_path(plan.expert_logs_dir, scenario, seed) if agents != REACTIVE else None
                    tasks.append(EpisodeTask(scenario, seed, policy, plan.policy_options.get(policy, ()), agents,
                                             expert_progress.get((scenario, seed)), log,
                                             plan.record_dir if agents != OPEN_LOOP else None))
    return tasks


def plan_keys(plan: RunPlan) -> set[tuple]:
    """Store keys of every episode the plan needs, the expert references included."""
    refs = {(REFERENCE_POLICY, s, seed, REACTIVE) for s in plan.scenarios for seed in plan.seeds}
    return refs | {t.key for t in plan_tasks(plan)}


def count_missing(plan: RunPlan, store: ResultsStore) -> int:
    return sum(not store.has(k) for k in plan_keys(plan))

