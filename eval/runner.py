"""Suite x policies x seeds: episodes in parallel workers, each record stored as it ends.

The expert's run of each (scenario, seed) is the progress reference, so it runs first (once; it is
kept in the store like any other episode). Executors: local worker processes (default) or Ray.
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


@dataclass(frozen=True)
class EpisodeTask:
    scenario: str
    seed: int
    policy: str
    policy_options: tuple = ()  # (key, value) pairs, hashable so workers can cache policies
    agents: str = REACTIVE
    expert_progress_m: float | None = None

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
        env = _ENVS.get(task.scenario)
        if env is None:
            env = _ENVS[task.scenario] = ClosedLoopEnv(spec)
        policy_key = (task.policy, task.policy_options)
        policy = _POLICIES.get(policy_key)
        if policy is None:
            policy = _POLICIES[policy_key] = make_policy(task.policy, **dict(task.policy_options))
        result = rollout(env, policy, task.seed)
        record.update(steps=result.steps, end_reason=result.end_reason, act_time_s=result.act_time_s)
        if result.log is None:
            record["error"] = result.error
            _ENVS.pop(task.scenario, None)  # a failed simulator is not reused
        else:
            log = result.log
            record.update(ticks=log.num_ticks, sim_time_s=log.duration_s)
            record.update(compute_closed_loop_metrics(log, task.expert_progress_m))
            record["status"] = "ok"
    except Exception as err:
        record["error"] = f"{type(err).__name__}: {err}"
        _ENVS.pop(task.scenario, None)
    record["wall_time_s"] = time.perf_counter() - start
    return record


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

    def map(self, tasks: list[EpisodeTask], on_done: Callable[[dict], None]) -> None:
        if self.workers == 1:
            for task in tasks:
                on_done(run_episode(task))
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
                        in_flight[pool.submit(run_episode, task)] = task
                    done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                    for future in done:
                        task = in_flight.pop(future)
                        on_done(future.result())
            except BrokenProcessPool:
                for task in in_flight.values():
                    if attempts[task.key] >= self.MAX_ATTEMPTS:
                        on_done(failed_record(task, "worker process died during the episode"))
                    else:
                        pending.insert(0, task)
            finally:
                pool.shutdown(wait=False, cancel_futures=True)


class RayExecutor:
    """Episodes as Ray tasks, on a local Ray instance or a cluster at `address`."""

    def __init__(self, workers: int, address: str | None = None, temp_dir: str | None = None):
        self.workers, self.address, self.temp_dir = max(1, workers), address, temp_dir

    def map(self, tasks: list[EpisodeTask], on_done: Callable[[dict], None]) -> None:
        import ray

        started_here = not ray.is_initialized()
        if started_here:
            if self.address:
                ray.init(address=self.address, log_to_driver=False)
            else:
                ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False, _temp_dir=self.temp_dir)
        remote = ray.remote(max_retries=1)(run_episode)
        refs = {remote.remote(task): task for task in tasks}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    task = refs.pop(ref)
                    try:
                        on_done(ray.get(ref))
                    except Exception as err:  # the task's worker died
                        on_done(failed_record(task, f"ray task failed: {type(err).__name__}: {err}"))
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


def run(plan: RunPlan, store: ResultsStore, executor, progress: Callable[[int], Iterable] | None = None,
        on_record: Callable[[dict], None] | None = None) -> list[dict]:
    """Run every missing episode of `plan` into `store`; returns the records written now."""
    written: list[dict] = []

    def keep(record: dict) -> None:
        store.write(record)
        written.append(record)
        if on_record:
            on_record(record)

    references = [EpisodeTask(s, seed, REFERENCE_POLICY, plan.policy_options.get(REFERENCE_POLICY, ()))
                  for s in plan.scenarios for seed in plan.seeds]
    missing_refs = [t for t in references if not store.has(t.key)]
    if missing_refs:
        executor.map(missing_refs, keep)
    expert_progress = {(r["scenario"], r["seed"]): r.get("ego_progress_m")
                       for r in store.records(f"policy = '{REFERENCE_POLICY}' AND status = 'ok'")}
    tasks = []
    for policy in plan.policies:
        if policy == REFERENCE_POLICY:
            continue
        for scenario in plan.scenarios:
            for seed in plan.seeds:
                task = EpisodeTask(scenario, seed, policy, plan.policy_options.get(policy, ()),
                                   expert_progress_m=expert_progress.get((scenario, seed)))
                if not store.has(task.key):
                    tasks.append(task)
    if tasks:
        executor.map(tasks, keep)
    return written


def plan_keys(plan: RunPlan) -> set[tuple]:
    """Store keys of every episode the plan needs, the expert references included."""
    policies = set(plan.policies) | {REFERENCE_POLICY}
    return {(p, s, seed, REACTIVE) for p in policies for s in plan.scenarios for seed in plan.seeds}


def count_missing(plan: RunPlan, store: ResultsStore) -> int:
    return sum(not store.has(k) for k in plan_keys(plan))

