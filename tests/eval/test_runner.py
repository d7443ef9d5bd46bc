import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest

from eval.runner import EpisodeTask, LocalExecutor, RunPlan, failed_record, run, run_episode
from eval.store import ResultsStore

VOLATILE = {"wall_time_s", "act_time_s", "worker_pid", "worker_peak_rss_mb"}


def _same(a: dict, b: dict) -> bool:
    for key in a:
        if key in VOLATILE:
            continue
        x, y = a[key], b[key]
        if isinstance(x, float) and math.isnan(x):
            if not (isinstance(y, float) and math.isnan(y)):
                return False
        elif x != y:
            return False
    return True


def test_same_scenario_policy_seed_give_identical_records():
    task = EpisodeTask("intersection", 4, "expert")
    a, b = run_episode(task), run_episode(task)
    assert a["status"] == "ok", a["error"]
    assert _same(a, b)
    c = run_episode(EpisodeTask("intersection", 5, "expert"))
    assert not _same(a, c)


def test_failed_episode_is_recorded_and_the_run_goes_on(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text(
        '[scenario]\nname = "broken"\nfamily = "intersection"\nsimulator = "highway-env"\nduration_s = 3.0\n'
        '[params]\nlayout = "intersection"\nconfig = { destination = "nowhere" }\n'
    )
    store = ResultsStore(tmp_path / "run")
    plan = RunPlan(scenarios=(str(broken), "merge"), seeds=(0,), policies=("constant-velocity",))
    records = run(plan, store, LocalExecutor(1))
    by_scenario = {}
    for r in records:
        by_scenario.setdefault(r["scenario"], []).append(r)
    assert [(r["policy"], r["status"]) for r in by_scenario[str(broken)]] == [("expert", "failed")]
    assert "nowhere" in by_scenario[str(broken)][0]["error"]
    assert all(r["status"] == "ok" for r in by_scenario["merge"])
    assert len(store.records()) == 3  # expert reference + policy on merge; the broken one's reference
    # The policy's episode on the broken scenario has no reference to be scored against: it waits.
    from eval.runner import work_list

    waiting = work_list(plan, store).waiting
    assert [t.key for t in waiting] == [("constant-velocity", str(broken), 0, "reactive")]


def test_progress_uses_the_expert_reference(tmp_path):
    store = ResultsStore(tmp_path)
    run(RunPlan(scenarios=("merge",), seeds=(1,), policies=("brake",)), store, LocalExecutor(1))
    expert, brake = (store.records(f"policy = '{p}'")[0] for p in ("expert", "brake"))
    assert brake["expert_progress_m"] == pytest.approx(expert["ego_progress_m"])
    assert brake["progress"] == pytest.approx(min(1.0, max(brake["ego_progress_m"], 2) / max(expert["ego_progress_m"], 2)))
    assert brake["progress"] < 0.5 and expert["progress"] == 1.0


def test_killed_run_resumes_without_redoing_finished_episodes(tmp_path):
    suite = tmp_path / "suite.toml"
    suite.write_text('[suite]\nname = "t"\nscenarios = ["merge"]\nseeds = [0, 1, 2, 3, 4, 5]\n')
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "eval.cli", "run", "--suite", str(suite), "--policy", "constant-velocity",
           "--out", str(out), "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    episodes = out / "episodes"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(episodes.glob("*.parquet"))) < 2:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = {p.name: p.stat().st_mtime_ns for p in episodes.glob("*.parquet")}
    assert 2 <= len(done_before) < 12
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = {p.name: p.stat().st_mtime_ns for p in episodes.glob("*.parquet")}
    assert len(after) == 12  # 6 seeds x (expert reference + policy)
    assert all(after[name] == mtime for name, mtime in done_before.items())  # kept, not redone
    assert (out / "summary.json").exists()
    assert not list(episodes.glob("*.tmp*"))


def test_ray_executor_gives_the_same_records(tmp_path):
    ray = pytest.importorskip("ray")
    from eval.runner import RayExecutor

    import shutil
    import tempfile

    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # Ray's socket paths must stay under 107 bytes
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=temp_dir)
    try:
        tasks = [EpisodeTask("merge", s, "constant-velocity") for s in (0, 1)]
        got = []
        RayExecutor(2).map(tasks, got.append)
    finally:
        ray.shutdown()
        shutil.rmtree(temp_dir, ignore_errors=True)
    local = [run_episode(t) for t in tasks]
    got.sort(key=lambda r: r["seed"])
    assert len(got) == 2 and all(_same(a, b) for a, b in zip(local, got))


# ------------------------------------------------------------------ worker deaths lose no task
@dataclass(frozen=True)
class CountTask:
    """A trivial task for the executor; `die` names what kills its worker process."""

    index: int
    marker: str  # a file: a task that dies 'once' dies only while the file is absent
    die: str = ""  # '', 'once' or 'always'

    @property
    def key(self) -> tuple:
        return ("count", self.index)


def count_task(task: CountTask) -> dict:
    if task.die == "always" or (task.die == "once" and not os.path.exists(task.marker)):
        open(task.marker, "w").close()
        os._exit(1)  # the worker process dies mid-task, as a segfaulting simulator would
    return {"index": task.index, "status": "ok", "pid": os.getpid()}


def count_failed(task: CountTask, message: str) -> dict:
    return {"index": task.index, "status": "failed", "error": message}


def _map_counting(tasks) -> list[dict]:
    records = []
    LocalExecutor(2).map(tasks, records.append, fn=count_task, on_failure=count_failed)
    return sorted(records, key=lambda r: r["index"])


def test_a_worker_dying_once_loses_no_task(tmp_path):
    marker = str(tmp_path / "died")
    records = _map_counting([CountTask(i, marker, "once" if i == 2 else "") for i in range(6)])
    assert os.path.exists(marker)  # task 2 did kill its worker
    assert [r["index"] for r in records] == list(range(6))  # every task exactly once
    assert all(r["status"] == "ok" for r in records)  # task 2 was run again and went through


def test_a_task_that_always_kills_its_worker_is_recorded_failed_and_only_it(tmp_path):
    marker = str(tmp_path / "died")
    records = _map_counting([CountTask(i, marker, "always" if i == 2 else "") for i in range(6)])
    assert [r["index"] for r in records] == list(range(6))
    assert [r["index"] for r in records if r["status"] == "failed"] == [2]  # not the tasks beside it
    assert "worker process died" in records[2]["error"]


# ------------------------------------------------------------------ the expert reference
ONE_MERGE = RunPlan(scenarios=("merge",), seeds=(1,), policies=("brake",))
EXPERT_KEY, BRAKE_KEY = ("expert", "merge", 1, "reactive"), ("brake", "merge", 1, "reactive")


def _ran_once(path) -> ResultsStore:
    store = ResultsStore(path)
    run(ONE_MERGE, store, LocalExecutor(1))
    return store


def _lose_the_reference(store: ResultsStore) -> None:
    """What a worker dying during the expert's episode leaves: a failed reference, no brake episode."""
    store.write(failed_record(EpisodeTask("merge", 1, "expert"), "worker process died during the episode"))
    store._path(BRAKE_KEY).unlink()


def test_a_failed_reference_is_run_again_before_its_episodes_are_scored(tmp_path):
    store = _ran_once(tmp_path)
    _lose_the_reference(store)
    run(ONE_MERGE, store, LocalExecutor(1))
    expert, brake = (store.records(f"policy = '{p}'")[0] for p in ("expert", "brake"))
    assert expert["status"] == "ok"
    assert brake["expert_progress_m"] == expert["ego_progress_m"]
    assert brake["progress"] < 0.5


def test_episodes_wait_while_their_reference_is_failed_and_run_once_it_is_there(tmp_path):
    from eval.runner import work_list

    store = _ran_once(tmp_path)
    _lose_the_reference(store)
    assert run(ONE_MERGE, store, LocalExecutor(1), keep_failed=True) == []  # nothing scored against no reference
    assert not store.has(BRAKE_KEY)
    work = work_list(ONE_MERGE, store, keep_failed=True)
    assert [t.key for t in work.waiting] == [BRAKE_KEY]
    assert work.reference_problems[("merge", 1)].startswith("failed: worker process died")
    written = run(ONE_MERGE, store, LocalExecutor(1))  # a resume retries the reference, then scores the episode
    assert [(r["policy"], r["status"]) for r in written] == [("expert", "ok"), ("brake", "ok")]
    assert written[1]["expert_progress_m"] == written[0]["ego_progress_m"]
    assert work_list(ONE_MERGE, store).waiting == ()


def test_an_episode_stored_without_its_reference_is_scored_again_on_resume(tmp_path):
    store = _ran_once(tmp_path)
    # The episode as it was stored when the expert's episode was lost: no reference, progress 1.0.
    unreferenced = run_episode(EpisodeTask("merge", 1, "brake"))
    assert math.isnan(unreferenced["expert_progress_m"]) and unreferenced["progress"] == 1.0
    store.write(unreferenced)
    run(ONE_MERGE, store, LocalExecutor(1))
    expert, brake = (store.records(f"policy = '{p}'")[0] for p in ("expert", "brake"))
    assert brake["expert_progress_m"] == expert["ego_progress_m"] and brake["progress"] < 0.5


def test_the_expert_runs_on_a_sumo_env_reused_after_another_sumo_scenario():
    # A worker keeps one env per scenario, and libsumo is one simulation per process: in between,
    # another scenario's env took the simulator over (as in any worker given tasks of two SUMO scenarios).
    first = run_episode(EpisodeTask("sumo-merge-light", 0, "expert"))
    other = run_episode(EpisodeTask("sumo-roundabout-light", 0, "constant-velocity"))
    again = run_episode(EpisodeTask("sumo-merge-light", 1, "expert"))
    assert [r["status"] for r in (first, other, again)] == ["ok", "ok", "ok"], again["error"]
    from eval import runner

    runner._ENVS.clear()
    assert _same(again, run_episode(EpisodeTask("sumo-merge-light", 1, "expert")))  # as on a fresh env


def test_an_expert_log_recorded_with_another_ego_past_is_recorded_again(tmp_path):
    """Open loop plans on the expert log's observations: one recorded with an ego past at the start other
    than the env's (an older run directory's, or one collected by hand) is collected again; a current
    one is kept as it is."""
    from eval.collect import CollectTask, collect_episode
    from eval.runner import ensure_expert_logs, expert_log_is_current
    from envs.observation import EGO_HISTORY_AT_START, ObservationConfig
    from envs.shards import load_episode

    current = ObservationConfig.ego_history_at_start
    other = next(choice for choice in EGO_HISTORY_AT_START if choice != current)
    logs = tmp_path / "expert_logs"
    plan = RunPlan(scenarios=("merge",), seeds=(1, 2), policies=("constant-velocity",), agents=("open-loop",),
                   expert_logs_dir=str(logs))
    stale = CollectTask("merge", 1, "test", "expert", str(logs), ego_history_at_start=other)
    assert collect_episode(stale)["status"] == "ok" and not expert_log_is_current(stale.path)
    assert not expert_log_is_current(logs / "episodes" / "missing.npz")
    done = ensure_expert_logs(plan, LocalExecutor(1))
    assert sorted(r["seed"] for r in done) == [1, 2] and all(r["status"] == "ok" for r in done)
    assert load_episode(stale.path).meta.ego_history_at_start == current and expert_log_is_current(stale.path)
    kept = stale.path.stat().st_mtime_ns
    assert ensure_expert_logs(plan, LocalExecutor(1)) == [] and stale.path.stat().st_mtime_ns == kept


def test_one_worker_gives_the_records_of_two(tmp_path):
    """In-process (1 worker) episodes run on one torch thread as pool workers do; on two threads the shipped
    SparseAD drives another distance on this episode (float reductions, amplified in closed loop)."""
    import torch

    task = EpisodeTask("sumo-roundabout-dense", 9, "sparsead")
    torch.set_num_threads(2)
    one, two = [], []
    LocalExecutor(1).map([task], one.append)
    assert torch.get_num_threads() == 2  # the caller's thread count is restored
    LocalExecutor(2).map([task], two.append)
    assert one[0]["status"] == "ok" and two[0]["status"] == "ok"
    assert one[0]["worker_pid"] == os.getpid() != two[0]["worker_pid"]
    assert _same(one[0], two[0])
