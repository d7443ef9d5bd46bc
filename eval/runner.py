"""Suite x policies x seeds x agents modes: episodes in parallel workers, each record stored as it ends.

The expert's run of each (scenario, seed) is the progress reference, so it runs first (once; it is
kept in the store like any other episode). Agents modes: `reactive` (the simulator's traffic, the
default), `non-reactive` (the traffic replays the expert's logged run) and `open-loop` (the policy
plans along the expert's log and is scored against its future). The last two read expert logs
(`envs.shards` shards), which are collected once per (scenario, seed) before they are needed.
Executors: local worker processes (default) or Ray; neither loses a task when a worker dies.

No closed-loop episode is scored against a missing reference: while the expert's reactive episode
of its (scenario, seed) is missing or failed, an episode waits (`WorkList.waiting`) and is neither
run nor stored; a resume runs it once the reference is there. On resume, failed episodes are run
again (unless `keep_failed`), and an episode stored against another reference is redone.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import os
import time
from collections import Counter, deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Callable, Iterable

from envs.policy import raster_config_of
from envs.provenance import peak_rss_mb
from eval.store import ResultsStore, episode_key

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
_PEERS: dict = {}  # policies by (name, options): the instance above and its spawns, for lockstep batches


def forget_policy(name: str) -> None:
    """Drop this process's built instances of policy `name` (a policy object that is unregistered)."""
    for cache in (_POLICIES, _PEERS):
        for key in [k for k in cache if k[0] == name]:
            del cache[key]


def _env_config(raster):
    """The env's config: the default, with the bird's-eye raster observation (`raster`, a RasterConfig)
    for a policy that reads it."""
    if raster is None:
        return None
    from envs.env import EnvConfig
    from envs.observation import ObservationConfig

    return EnvConfig(observation=ObservationConfig(bev_raster=True, raster=raster))


def run_episode(task: EpisodeTask) -> dict:
    """Run one episode in this process and return its flat record (never raises)."""
    from eval.rollout import rollout

    record = failed_record(task, "")  # filled in as the episode gets along
    start = time.perf_counter()
    try:
        spec, policy = _start(task, record)
        if task.agents == OPEN_LOOP:  # no simulator: the policy plans along the expert's log
            record.update(_open_loop(task, policy))
        else:
            env = _env_for(task, spec, policy)
            result = rollout(env, policy, task.seed, keep_plans=task.record_dir is not None,
                             reset_options=_reset_options(task))
            _finish(task, spec, record, env, result)
    except Exception as err:
        _fail(task, record, err)
    return _stamp(record, time.perf_counter() - start)


def run_episode_batch(tasks: tuple[EpisodeTask, ...], store_dir: str | None = None) -> list[dict]:
    """Closed-loop episodes of one policy and options in lockstep in this process, their plans made in one
    batched call per planning step (`eval.rollout.rollout_lockstep`); one record per task, in order
    (never raises). With `store_dir` each record is also written into that results store as its episode
    ends, so that a run killed mid-batch keeps the batch's finished episodes. A lone task, or a policy that
    cannot (`eval.rollout.lockstep_ready`), runs episode by episode. Each record's `lockstep_batch` says
    how many episodes its batch started with and its `wall_time_s` spans its own episode (they overlap)."""
    from eval.rollout import lockstep_ready, rollout_lockstep

    store = ResultsStore(store_dir) if store_dir is not None else None
    if len(tasks) == 1 or not lockstep_ready(_policy_for_or_none(tasks[0])):
        return [_stored(run_episode(t), store) for t in tasks]
    records = [failed_record(t, "") for t in tasks]
    ended: set[int] = set()
    start = time.perf_counter()
    try:
        specs = [_start(t, r)[0] for t, r in zip(tasks, records)]
        lead = _policy_for(tasks[0])
        peers = _peers(tasks[0], lead, len(tasks))
        envs = [_env_for(t, spec, lead, slot) for slot, (t, spec) in enumerate(zip(tasks, specs))]

        def on_end(i: int, result) -> None:
            ended.add(i)
            records[i]["lockstep_batch"] = len(tasks)
            _finish(tasks[i], specs[i], records[i], envs[i], result)
            _stored(_stamp(records[i], result.wall_time_s), store)

        rollout_lockstep(envs, peers, [t.seed for t in tasks], keep_plans=any(t.record_dir is not None for t in tasks),
                         reset_options=[_reset_options(t) for t in tasks], on_end=on_end)
    except Exception as err:  # outside the episodes (their own errors end them alone): the rest fail with it
        for i, (task, record) in enumerate(zip(tasks, records)):
            if i not in ended:
                _fail(task, record, err)
                _stored(_stamp(record, time.perf_counter() - start), store)
    return records


def _policy_for_or_none(task: EpisodeTask):
    try:
        return _policy_for(task)
    except Exception:  # run_episode records why
        return None


def _stored(record: dict, store: ResultsStore | None) -> dict:
    if store is not None:
        store.write(record)
    return record


def lockstep_groups(tasks: Iterable[EpisodeTask], size: int) -> list[tuple[EpisodeTask, ...]]:
    """The tasks in groups of at most `size` that can run in lockstep: closed loop on highway-env, one
    policy, options and agents mode per group, in the tasks' order. Every other task is a group of one:
    open loop has no simulator to step, and libsumo runs one simulation per process."""
    from scenarios.catalog import get_scenario

    groups: list[tuple[EpisodeTask, ...]] = []
    open_groups: dict[tuple, list[EpisodeTask]] = {}
    for task in tasks:
        if size <= 1 or task.agents == OPEN_LOOP or get_scenario(task.scenario).simulator != "highway-env":
            groups.append((task,))
            continue
        kind = (task.policy, task.policy_options, task.agents)
        group = open_groups.setdefault(kind, [])
        group.append(task)
        if len(group) == size:
            groups.append(tuple(group))
            del open_groups[kind]
    groups.extend(tuple(g) for g in open_groups.values())
    return groups


@dataclass(frozen=True)
class EpisodeGroup:
    """Tasks run together by `run_episode_batch` (one executor task); `store_dir`: the run directory its
    worker writes each record into as its episode ends (local workers, which share the run's disk)."""

    tasks: tuple[EpisodeTask, ...]
    store_dir: str | None = None

    @property
    def key(self) -> tuple:
        return tuple(t.key for t in self.tasks)

    @property
    def policy(self) -> str:
        return self.tasks[0].policy

    @property
    def policy_options(self) -> tuple:
        return self.tasks[0].policy_options


def run_group(group: EpisodeGroup) -> list[dict]:
    return run_episode_batch(group.tasks, group.store_dir)


def failed_group(group: EpisodeGroup, error: str) -> list[dict]:
    return [failed_record(t, error) for t in group.tasks]


def _peers(task: EpisodeTask, lead, count: int) -> list:
    """`lead` and its spawns, `count` in all (kept per worker and policy, as the policy is)."""
    peers = _PEERS.setdefault((task.policy, task.policy_options), [lead])
    while len(peers) < count:
        peers.append(lead.spawn())
    return peers[:count]


def _policy_for(task: EpisodeTask):
    """This worker's instance of the task's policy (built once per worker and options)."""
    from eval.policies import make_policy

    policy_key = (task.policy, task.policy_options)
    policy = _POLICIES.get(policy_key)
    if policy is None:
        policy = _POLICIES[policy_key] = make_policy(task.policy, **dict(task.policy_options))
    return policy


def _start(task: EpisodeTask, record: dict):
    """The task's scenario spec and policy, the record told which scenario it is."""
    from scenarios.catalog import get_scenario

    record["worker_pid"] = os.getpid()
    spec = get_scenario(task.scenario)
    record.update(family=spec.family, simulator=spec.simulator, tags=",".join(spec.tags))
    return spec, _policy_for(task)


def _env_for(task: EpisodeTask, spec, policy, slot: int = 0):
    """This worker's env for the task's scenario, the policy's raster and lockstep `slot` (reused)."""
    from envs.env import ClosedLoopEnv

    env_key = (task.scenario, raster_config_of(policy), slot)
    env = _ENVS.get(env_key)
    if env is None:
        env = _ENVS[env_key] = ClosedLoopEnv(spec, _env_config(env_key[1]))
    return env


def _reset_options(task: EpisodeTask) -> dict | None:
    if task.agents != NON_REACTIVE:
        return None
    from envs.replay import LoggedAgents
    from envs.shards import load_episode_log

    return {"replay_log": LoggedAgents(load_episode_log(task.expert_log), scenario=task.scenario)}


def _finish(task: EpisodeTask, spec, record: dict, env, result) -> None:
    """The record of a rollout: its metrics (or its error), the recording if asked for."""
    from eval.metrics.closed_loop import compute_closed_loop_metrics

    record.update(steps=result.steps, end_reason=result.end_reason, act_time_s=result.act_time_s)
    record["scenario_parameters"] = json.dumps(env.unwrapped.backend.scenario_parameters(), sort_keys=True)
    if result.log is None:
        record["error"] = result.error
        for key in [k for k, e in _ENVS.items() if e is env]:  # a failed simulator is not reused
            _ENVS.pop(key)
        return
    log = result.log
    record.update(ticks=log.num_ticks, sim_time_s=log.duration_s)
    record.update(compute_closed_loop_metrics(log, task.expert_progress_m))
    record["status"] = "ok"
    if task.record_dir is not None:
        record["recording"] = _record(task, env, result, spec.ticks_per_plan)


def _fail(task: EpisodeTask, record: dict, err: Exception) -> None:
    record["error"] = f"{type(err).__name__}: {err}"
    for key in [k for k in _ENVS if k[0] == task.scenario]:
        _ENVS.pop(key)


def _stamp(record: dict, wall_time_s: float) -> dict:
    record["wall_time_s"] = wall_time_s
    record["worker_peak_rss_mb"] = peak_rss_mb()
    return record


def _open_loop(task: EpisodeTask, policy) -> dict:
    from eval.open_loop import open_loop_record
    from envs.shards import load_episode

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
            "family": "", "simulator": "", "tags": "", "scenario_parameters": "{}", "status": "failed",
            "error": error, "end_reason": "error",
            "steps": 0, "ticks": 0, "sim_time_s": 0.0, "wall_time_s": 0.0, "act_time_s": 0.0,
            "expert_progress_m": math.nan if task.expert_progress_m is None else task.expert_progress_m,
            "worker_pid": -1, "worker_peak_rss_mb": 0.0, "lockstep_batch": 1}


# ----------------------------------------------------------------------------------------------
def _init_worker() -> None:
    # One BLAS / torch thread per worker: workers already use every core, and oversubscribed
    # OpenMP threads made a 25 ms SparseAD step take over a second.
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"


@contextlib.contextmanager
def _one_torch_thread():
    """Episodes run in this process on one torch thread, as `_init_worker` makes every worker's: float
    reductions differ with the thread count and closed loop amplifies that (the shipped SparseAD drives
    a different distance on sumo-roundabout-dense seed 9 on two threads), so one worker must give the
    records of many. The caller's thread count is restored afterwards."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _call(fn: Callable, task, on_failure: Callable) -> dict:
    try:
        return fn(task)
    except Exception as err:  # a task function that raises fails its task, not the run
        return on_failure(task, f"{type(err).__name__}: {err}")


class LocalExecutor:
    """Worker processes on this machine. No task is ever lost: every task ends in exactly one
    `on_done` call. When a worker dies, the pool breaks and every task then in flight is run again,
    alone, so that a death is charged to the task that caused it; a task whose worker dies while it
    runs alone `MAX_DEATHS` times is recorded failed (`on_failure`)."""

    MAX_DEATHS = 2  # a task whose worker died while it ran alone is retried once

    def __init__(self, workers: int):
        self.workers = max(1, workers)

    def map(self, tasks: list, on_done: Callable[[dict], None], fn: Callable = run_episode,
            on_failure: Callable = failed_record) -> None:
        """Run `fn(task)` for every task (each has a `key`); `on_failure(task, message)` makes the
        record of a task that could not run."""
        if self.workers == 1:
            with _one_torch_thread():  # as in every worker: the same records with 1 worker as with N
                for task in tasks:
                    on_done(_call(fn, task, on_failure))
            return
        pending = deque(tasks)
        deaths: Counter = Counter()
        suspects: set = set()  # keys of tasks in flight when a worker died: they run alone
        context = multiprocessing.get_context("spawn")  # fresh interpreters: libsumo and torch threads stay sane
        while pending:
            pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=context, initializer=_init_worker)
            in_flight: dict = {}
            try:
                while pending or in_flight:
                    while pending and self._may_submit(pending[0], in_flight, suspects):
                        future = pool.submit(fn, pending[0])  # a broken pool raises here: the task stays pending
                        in_flight[future] = pending.popleft()
                    done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                    for future in done:
                        record = self._result(future, in_flight[future], on_failure)  # raises BrokenProcessPool
                        del in_flight[future]  # only now: a task is in flight until its record is out
                        on_done(record)
            except BrokenProcessPool:
                self._after_worker_death(in_flight, pending, deaths, suspects, on_done, on_failure)
            finally:
                pool.shutdown(wait=False, cancel_futures=True)

    def _may_submit(self, task, in_flight: dict, suspects: set) -> bool:
        if any(t.key in suspects for t in in_flight.values()):
            return False
        if task.key in suspects:
            return not in_flight
        return len(in_flight) < self.workers

    @staticmethod
    def _result(future, task, on_failure: Callable) -> dict:
        try:
            return future.result()
        except BrokenProcessPool:
            raise
        except Exception as err:  # the task function raised, or its record did not come back
            return on_failure(task, f"{type(err).__name__}: {err}")

    def _after_worker_death(self, in_flight: dict, pending: deque, deaths: Counter, suspects: set,
                            on_done: Callable, on_failure: Callable) -> None:
        unfinished = []
        for future, task in in_flight.items():
            if future.done() and not future.cancelled() and future.exception() is None:
                on_done(future.result())  # it finished before the pool broke
            else:
                unfinished.append(task)
        alone = len(unfinished) == 1
        for task in reversed(unfinished):  # back at the head of the queue, in their order
            if alone:
                deaths[task.key] += 1
            if deaths[task.key] >= self.MAX_DEATHS:
                on_done(on_failure(task, f"worker process died during the episode ({deaths[task.key]} times)"))
            else:
                suspects.add(task.key)
                pending.appendleft(task)


def _ray_task(fn: Callable, task, keys: tuple = (), *blobs):
    """One task on a Ray worker: its checkpoints (`eval.weights.CheckpointBlob`s, resolved from the object
    store by Ray, one per option in `keys`) put on this node first, then `fn`."""
    from eval.weights import localize

    return fn(localize(task, dict(zip(keys, blobs))) if keys else task)


class _WeightRefs:
    """Each checkpoint file the tasks' policies load, put into Ray's object store once (`eval.weights`)."""

    def __init__(self, ray):
        self.ray, self.refs = ray, {}

    def of(self, task) -> list:
        """[options, *object refs] of the task's checkpoints (top-level arguments, so that Ray resolves the
        references); nothing for a task without a policy's options."""
        from eval.weights import checkpoint_options, read_blob

        if not hasattr(task, "policy_options"):
            return []
        paths = checkpoint_options(task.policy, task.policy_options)
        for path in paths.values():
            if str(path) not in self.refs:
                self.refs[str(path)] = self.ray.put(read_blob(path))
        return [tuple(paths), *(self.refs[str(p)] for p in paths.values())] if paths else []


class RayExecutor:
    """Episodes as Ray tasks, on a local Ray instance or a cluster at `address`; the checkpoints their
    policies load go to each node once, through the object store (`eval.weights`)."""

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
        remote = ray.remote(max_retries=1)(_ray_task)
        weights = _WeightRefs(ray)
        refs = {remote.remote(fn, task, *weights.of(task)): task for task in tasks}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    task = refs.pop(ref)
                    try:
                        record = ray.get(ref)
                    except Exception as err:  # the task's worker died
                        record = on_failure(task, f"ray task failed: {type(err).__name__}: {err}")
                    on_done(record)
        finally:
            if started_here:
                ray.shutdown()


# ----------------------------------------------------------------------------------------------
MAX_SEED = 2**31 - 1  # SUMO's --seed is a C int
MAX_EPISODES_PER_PLAN = 100_000  # 100 times the default comparison: more is a typo, not a plan


class PlanError(ValueError):
    """A plan that cannot run as given (the message says which field and why)."""


@dataclass
class RunPlan:
    """What to run. `policy_options` values may be text (parsed against the policy's signature,
    `eval.policies.resolve_policy_options`) or typed; they are stored typed."""

    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    policies: tuple[str, ...]
    policy_options: dict[str, tuple] = field(default_factory=dict)
    agents: tuple[str, ...] = (REACTIVE,)
    expert_logs_dir: str | None = None  # where expert logs are read / collected (needed by non-reactive, open-loop)
    record_dir: str | None = None  # rerun recordings of closed-loop episodes

    def __post_init__(self) -> None:
        from eval.policies import UnknownPolicyError, known_policy_names, policy_entry, resolve_policy_options

        bad = [a for a in self.agents if a not in AGENTS_MODES]
        if bad:
            raise PlanError(f"unknown agents mode(s) {bad}; known: {', '.join(AGENTS_MODES)}")
        if not self.agents:
            raise PlanError(f"no agents mode; known: {', '.join(AGENTS_MODES)}")
        if self.needs_expert_logs and not self.expert_logs_dir:
            raise PlanError("agents modes non-reactive / open-loop need expert_logs_dir")
        if not self.policies:
            raise PlanError(f"no policy to run; known: {', '.join(known_policy_names())}")
        for policy in self.policies:
            try:
                policy_entry(policy)
            except UnknownPolicyError as err:
                raise PlanError(str(err)) from None
        if not self.scenarios:
            raise PlanError("no scenario to run")
        if not self.seeds:
            raise PlanError("no seed to run")
        bad_seeds = [s for s in self.seeds if not (isinstance(s, int) and 0 <= s <= MAX_SEED)]
        if bad_seeds:
            raise PlanError(f"seeds must be integers in 0..{MAX_SEED}, got {bad_seeds[0]!r}")
        in_run = set(self.policies) | {REFERENCE_POLICY}
        strangers = sorted(set(self.policy_options) - in_run)
        if strangers:
            raise PlanError(f"options given for {strangers[0]!r}, which is not in this run "
                            f"(policies: {', '.join(sorted(in_run))})")
        self.policy_options = {p: resolve_policy_options(p, dict(kv)) for p, kv in self.policy_options.items()}
        size = plan_size(self)
        if size > MAX_EPISODES_PER_PLAN:
            raise PlanError(f"the plan has {size:,} episodes ({len(self.scenarios)} scenarios x {len(self.seeds)} "
                            f"seeds x policies and agents modes), more than the {MAX_EPISODES_PER_PLAN:,} one run "
                            f"may hold; run fewer seeds")

    @property
    def needs_expert_logs(self) -> bool:
        return any(a != REACTIVE for a in self.agents)

    def options_of(self, policy: str) -> tuple:
        return self.policy_options.get(policy, ())


def expert_log_path(logs_dir: str, scenario: str, seed: int) -> str:
    from envs.shards import shard_key, shard_path

    return str(shard_path(logs_dir, shard_key(scenario, seed, "expert")))


def applicable(policy: str, scenario: str, agents: str) -> bool:
    """Open loop needs a policy that plans from observations; SUMO's expert is SUMO's own driver,
    which cannot see replayed agents, so it has no non-reactive run."""
    if agents == OPEN_LOOP:
        return not _is_privileged(policy)
    if agents == NON_REACTIVE and policy == REFERENCE_POLICY:
        from envs.factory import capabilities
        from scenarios.catalog import get_scenario

        return not capabilities(get_scenario(scenario).simulator).expert_is_autopilot
    return True


def _is_privileged(policy: str) -> bool:
    from eval.policies import UnknownPolicyError, policy_entry

    try:
        return policy_entry(policy).privileged
    except UnknownPolicyError:
        return False


def is_reference(task: EpisodeTask) -> bool:
    return task.policy == REFERENCE_POLICY and task.agents == REACTIVE


def needs_reference(task: EpisodeTask) -> bool:
    """Closed-loop episodes are scored against the expert's reactive progress; open loop is not."""
    return task.agents != OPEN_LOOP and not is_reference(task)


def plan_size(plan: RunPlan) -> int:
    """How many episodes the plan has, the expert references included (nothing materialised)."""
    per_seed = len(plan.scenarios)  # the references
    for agents in plan.agents:
        for policy in plan.policies:
            if policy == REFERENCE_POLICY and agents == REACTIVE:
                continue
            per_seed += sum(applicable(policy, s, agents) for s in plan.scenarios)
    return per_seed * len(plan.seeds)


def plan_policy_options(plan: RunPlan) -> dict[str, dict]:
    """The resolved options of every policy the plan runs, the expert reference included."""
    from eval.policies import describe_policy_options

    return {p: describe_policy_options(p, plan.options_of(p)) for p in dict.fromkeys((REFERENCE_POLICY, *plan.policies))}


def expert_log_is_current(path) -> bool:
    """The expert log at `path` exists, reads, and was recorded with the env's ego past at the start:
    open loop plans on its observations, which must be those a closed-loop episode starts from."""
    from envs.observation import ObservationConfig
    from envs.shards import DatasetError, read_meta

    try:
        return read_meta(path).ego_history_at_start == ObservationConfig.ego_history_at_start
    except (DatasetError, FileNotFoundError):
        return False


def missing_expert_logs(plan: RunPlan) -> list:
    """The collection tasks of the plan's expert logs that are missing or stale (`expert_log_is_current`)."""
    from eval.collect import CollectTask

    tasks = [CollectTask(s, seed, "test", "expert", plan.expert_logs_dir) for s in plan.scenarios for seed in plan.seeds]
    return [t for t in tasks if not expert_log_is_current(t.path)]


def ensure_expert_logs(plan: RunPlan, executor, on_done: Callable[[dict], None] | None = None) -> list[dict]:
    """Collect the expert log of every (scenario, seed) that lacks a current one (`missing_expert_logs`;
    a stale one is recorded again); returns their status records."""
    from pathlib import Path

    from eval.collect import collect_episode, failed_collect_record
    from envs.shards import write_manifest

    missing = missing_expert_logs(plan)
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


def reference_tasks(plan: RunPlan) -> list[EpisodeTask]:
    """The expert's reactive episode of every (scenario, seed): the progress references."""
    return [EpisodeTask(s, seed, REFERENCE_POLICY, plan.options_of(REFERENCE_POLICY), record_dir=plan.record_dir)
            for s in plan.scenarios for seed in plan.seeds]


@dataclass(frozen=True)
class WorkList:
    """Where a plan stands against a store."""

    done: tuple[tuple, ...]  # keys whose stored records stand
    to_run: tuple[EpisodeTask, ...]  # missing, failed (unless kept), or stored against another reference
    waiting: tuple[EpisodeTask, ...]  # closed loop, their expert reference missing or failed: not scored yet
    reference_problems: dict  # (scenario, seed) -> why it has no reference ('failed: ...' or 'not run yet')
    retried_failures: int = 0  # failed records in to_run
    stored: dict = field(default_factory=dict)  # key -> record of everything in the store, in key order

    @property
    def waiting_keys(self) -> set[tuple]:
        return {t.key for t in self.waiting}


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def work_list(plan: RunPlan, store: ResultsStore, keep_failed: bool = False) -> WorkList:
    """Sort every episode of the plan into done, to run and waiting (for its expert reference)."""
    stored = {episode_key(r): r for r in store.records()}
    progress, problems = {}, {}
    for task in reference_tasks(plan):
        record = stored.get(task.key)
        where = (task.scenario, task.seed)
        if record is not None and record["status"] == "ok" and _finite(record.get("ego_progress_m")):
            progress[where] = float(record["ego_progress_m"])
        else:
            problems[where] = f"failed: {record['error']}" if record is not None else "not run yet"
    done, to_run, waiting, retried = [], [], [], 0
    for task in reference_tasks(plan) + plan_tasks(plan, progress):
        if needs_reference(task) and task.expert_progress_m is None:
            waiting.append(task)
            continue
        record = stored.get(task.key)
        if record is None:
            to_run.append(task)
        elif record["status"] != "ok":
            if keep_failed:
                done.append(task.key)
            else:
                to_run.append(task)
                retried += 1
        elif needs_reference(task) and record.get("expert_progress_m") != task.expert_progress_m:
            to_run.append(task)  # scored against a missing (NaN) or another reference: score it again
        else:
            done.append(task.key)
    return WorkList(tuple(done), tuple(to_run), tuple(waiting), problems, retried, stored)


def run(plan: RunPlan, store: ResultsStore, executor, progress: Callable[[int], Iterable] | None = None,
        on_record: Callable[[dict], None] | None = None, keep_failed: bool = False, lockstep: int = 1) -> list[dict]:
    """Run the plan's episodes that `store` lacks (failed ones again unless `keep_failed`), the expert
    references first; returns the records written now. Episodes whose reference is missing or failed
    wait (`work_list(...).waiting`). Refuses (`OptionsConflictError`) a store made with other options.
    `lockstep` > 1: each worker steps up to that many highway-env episodes of a policy at once, their
    plans made in one batched call (`run_episode_batch`; records equal up to float rounding, see
    `sparsead.batched_act`); local workers store each episode as it ends, a Ray worker's come back when
    its whole group ends (a killed run redoes at most those groups' finished episodes)."""
    store.claim_policy_options(plan_policy_options(plan))
    written: list[dict] = []

    def keep(record: dict) -> None:
        store.write(record)
        written.append(record)
        if on_record:
            on_record(record)

    references = [t for t in work_list(plan, store, keep_failed).to_run if is_reference(t)]
    if references:
        executor.map(references, keep)
    if plan.needs_expert_logs:
        ensure_expert_logs(plan, executor)
    tasks = [t for t in work_list(plan, store, keep_failed).to_run if not is_reference(t)]
    if tasks and lockstep > 1:
        store_dir = str(store.run_dir) if isinstance(executor, LocalExecutor) else None
        groups = [EpisodeGroup(g, store_dir) for g in lockstep_groups(tasks, lockstep)]
        executor.map(groups, lambda records: [keep(r) for r in records], fn=run_group, on_failure=failed_group)
    elif tasks:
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
                    tasks.append(EpisodeTask(scenario, seed, policy, plan.options_of(policy), agents,
                                             expert_progress.get((scenario, seed)), log,
                                             plan.record_dir if agents != OPEN_LOOP else None))
    return tasks


def plan_keys(plan: RunPlan) -> set[tuple]:
    """Store keys of every episode the plan needs, the expert references included."""
    refs = {(REFERENCE_POLICY, s, seed, REACTIVE) for s in plan.scenarios for seed in plan.seeds}
    return refs | {t.key for t in plan_tasks(plan)}


def count_missing(plan: RunPlan, store: ResultsStore) -> int:
    work = work_list(plan, store)
    return len(work.to_run) + len(work.waiting)
