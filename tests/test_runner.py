import math
import os
import signal
import subprocess
import sys
import time

import pytest

from eval.runner import EpisodeTask, LocalExecutor, RunPlan, run, run_episode
from eval.store import ResultsStore

VOLATILE = {"wall_time_s", "act_time_s", "worker_pid"}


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
    assert all(r["status"] == "failed" for r in by_scenario[str(broken)])
    assert "nowhere" in by_scenario[str(broken)][0]["error"]
    assert all(r["status"] == "ok" for r in by_scenario["merge"])
    assert len(store.records()) == 4  # expert reference + policy, for each scenario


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
