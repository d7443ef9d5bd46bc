"""A libsumo failure in the middle of one episode fails that episode only; the run goes on."""

import libsumo

from envs.sumo.backend import SumoBackend
from eval.runner import LocalExecutor, RunPlan, run
from eval.store import ResultsStore


def test_libsumo_dying_mid_episode_marks_only_that_episode_failed(tmp_path, monkeypatch):
    original_tick = SumoBackend.tick
    state = {"episode_ticks": 0, "resets": 0}
    original_reset = SumoBackend.reset

    def reset(self, seed):
        state["resets"] += 1
        state["episode_ticks"] = 0
        return original_reset(self, seed)

    def tick(self):
        state["episode_ticks"] += 1
        if state["resets"] == 2 and state["episode_ticks"] == 15:
            libsumo.close()  # the simulation dies behind the backend's back, mid-episode
        return original_tick(self)

    monkeypatch.setattr(SumoBackend, "reset", reset)
    monkeypatch.setattr(SumoBackend, "tick", tick)
    store = ResultsStore(tmp_path)
    plan = RunPlan(scenarios=("sumo-merge-light",), seeds=(0, 1, 2), policies=("expert",))
    records = run(plan, store, LocalExecutor(1))
    assert len(records) == 3
    failed = [r for r in records if r["status"] == "failed"]
    assert len(failed) == 1 and failed[0]["seed"] == 1
    assert "SimulatorError" in failed[0]["error"] and failed[0]["steps"] >= 1
    assert all(r["status"] == "ok" and r["ticks"] > 15 for r in records if r["seed"] != 1)
    assert len(store.records()) == 3
