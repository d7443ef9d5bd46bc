"""Lockstep rollouts: a worker steps several highway-env episodes at once, planning them in one batched call."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.trajectory import PlannedTrajectory
from eval.policies import register_object, unregister_object
from eval.runner import (
    NON_REACTIVE,
    OPEN_LOOP,
    EpisodeTask,
    LocalExecutor,
    RunPlan,
    lockstep_groups,
    run,
    run_episode,
    run_episode_batch,
)
from eval.store import ResultsStore

METRICS = ("episode_score", "ego_progress_m", "collisions_total", "collisions_at_fault", "steps", "end_reason", "comfort")


def _metrics(record: dict) -> dict:
    return {k: record[k] for k in METRICS}


def test_lockstep_records_are_those_of_episodes_run_one_by_one():
    tasks = tuple(EpisodeTask("merge", seed, "sparsead", expert_progress_m=150.0) for seed in (0, 1, 2))
    alone = [run_episode(t) for t in tasks]
    together = run_episode_batch(tasks)
    assert [r["status"] for r in together] == ["ok"] * 3, [r["error"] for r in together]
    assert [r["lockstep_batch"] for r in together] == [3, 3, 3] and alone[0]["lockstep_batch"] == 1
    for a, b in zip(alone, together):
        assert a["seed"] == b["seed"]
        for key in METRICS:  # within float rounding of the batched plans (sparsead.batched_act), amplified a little
            if isinstance(a[key], float):
                assert math.isclose(a[key], b[key], abs_tol=1e-3), (a["seed"], key, a[key], b[key])
            else:
                assert a[key] == b[key], (a["seed"], key)


class _FailsOnSeed:
    """A lockstep-ready policy (straight on at 8 m/s) whose act raises in the episode of one seed: that episode
    leaves the batch at its first planning step."""

    name = "fails-on-seed"
    privileged = False

    def __init__(self, bad_seed: int, seed: int | None = None, store: ResultsStore | None = None):
        self.bad_seed, self.seed, self.batched_calls, self.store = bad_seed, seed, 0, store
        self.stored_seeds_seen: set[int] = set()  # seeds whose record the store held at a batched call

    def spawn(self):
        return _FailsOnSeed(self.bad_seed)

    def reset(self, seed):
        self.seed = seed

    def act(self, observation) -> PlannedTrajectory:
        if self.seed == self.bad_seed:
            raise RuntimeError(f"bad frame in the episode of seed {self.seed}")
        return PlannedTrajectory(waypoints_xy_m=np.stack([8.0 * 0.5 * np.arange(1, 7), np.zeros(6)], 1))

    def act_batch(self, observations, peers):
        self.batched_calls += 1
        if self.store is not None:
            self.stored_seeds_seen |= {r["seed"] for r in self.store.records()}
        return [peer.act(obs) for obs, peer in zip(observations, peers)]


def test_an_episode_that_fails_in_lockstep_fails_alone_is_stored_at_once_and_the_others_match_their_own_runs(tmp_path):
    store = ResultsStore(tmp_path / "run")
    policy = _FailsOnSeed(bad_seed=1, store=store)
    register_object("fails-on-seed", policy)
    try:
        tasks = tuple(EpisodeTask("highway", seed, "fails-on-seed", expert_progress_m=100.0) for seed in (0, 1, 2))
        together = run_episode_batch(tasks, store_dir=str(store.run_dir))
        alone = [run_episode(t) for t in tasks]
    finally:
        unregister_object("fails-on-seed")
    assert [r["status"] for r in together] == ["ok", "failed", "ok"]
    assert "bad frame in the episode of seed 1" in together[1]["error"]
    assert policy.batched_calls > 0
    # the failed episode was in the store while the others still ran (a kill then would not lose it)
    assert policy.stored_seeds_seen == {1}
    assert sorted(r["seed"] for r in store.records()) == [0, 1, 2]
    for a, b in ((alone[0], together[0]), (alone[2], together[2])):  # a plain policy: the very same episodes
        assert _metrics(a) == _metrics(b)


def test_groups_hold_one_policy_and_agents_mode_of_highway_env_closed_loop_only():
    tasks = [EpisodeTask("merge", s, "sparsead") for s in range(5)]
    tasks += [EpisodeTask("merge", 0, "ego-mlp"), EpisodeTask("merge", 0, "sparsead", agents=NON_REACTIVE)]
    tasks += [EpisodeTask("sumo-merge-light", 0, "sparsead"), EpisodeTask("merge", 9, "sparsead", agents=OPEN_LOOP)]
    groups = lockstep_groups(tasks, 2)
    assert sorted(len(g) for g in groups) == [1, 1, 1, 1, 1, 2, 2]
    assert sorted(t.key for g in groups for t in g) == sorted(t.key for t in tasks)  # each task once
    for group in groups:
        assert len({(t.policy, t.policy_options, t.agents) for t in group}) == 1
        if len(group) > 1:
            assert all(t.scenario == "merge" and t.agents != OPEN_LOOP for t in group)
    assert lockstep_groups(tasks, 1) == [(t,) for t in tasks]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_lockstep_run_stores_every_episode_once(tmp_path, workers):
    plan = RunPlan(scenarios=("merge", "sumo-merge-light"), seeds=(0, 1, 2), policies=("constant-velocity", "ego-mlp"))
    store = ResultsStore(tmp_path / "run")
    written = run(plan, store, LocalExecutor(workers), lockstep=2)
    keys = [(r["policy"], r["scenario"], r["seed"]) for r in written]
    assert len(keys) == len(set(keys)) == 2 * 3 * 3  # the expert's references and both policies
    assert all(r["status"] == "ok" for r in written), [r["error"] for r in written if r["status"] != "ok"]
    batches = {(r["policy"], r["scenario"]): r["lockstep_batch"] for r in written}
    assert batches[("ego-mlp", "merge")] in (1, 2) and batches[("ego-mlp", "sumo-merge-light")] == 1
