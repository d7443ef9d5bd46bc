"""Agents modes through the runner and `sparsead compare` end to end, on real simulators."""

from __future__ import annotations

import json

import pytest

from eval.cli import main
from eval.recording import read_back_summary
from eval.runner import LocalExecutor, RunPlan, plan_tasks, run
from eval.store import ResultsStore

MINI_SUITE = '[suite]\nname = "mini"\ndescription = "d"\nscenarios = ["merge", "sumo-merge-light"]\nseeds = [0]\n'


def test_plan_skips_what_cannot_run():
    plan = RunPlan(("merge", "sumo-merge-light"), (0,), ("expert", "constant-velocity"),
                   agents=("reactive", "non-reactive", "open-loop"), expert_logs_dir="/tmp/unused")
    keys = {t.key for t in plan_tasks(plan)}
    assert ("expert", "merge", 0, "non-reactive") in keys
    assert ("expert", "sumo-merge-light", 0, "non-reactive") not in keys  # SUMO's driver cannot see replayed agents
    assert not any(k[0] == "expert" and k[3] == "open-loop" for k in keys)  # privileged: no open loop
    assert ("constant-velocity", "sumo-merge-light", 0, "open-loop") in keys
    with pytest.raises(ValueError, match="unknown agents mode"):
        RunPlan(("merge",), (0,), ("brake",), agents=("replay",))
    with pytest.raises(ValueError, match="expert_logs_dir"):
        RunPlan(("merge",), (0,), ("brake",), agents=("non-reactive",))


def test_runner_fills_every_mode_and_records_episodes(tmp_path):
    plan = RunPlan(("merge",), (1,), ("constant-velocity",), agents=("reactive", "non-reactive", "open-loop"),
                   expert_logs_dir=str(tmp_path / "logs"), record_dir=str(tmp_path / "rec"))
    store = ResultsStore(tmp_path / "run")
    run(plan, store, LocalExecutor(1))
    records = {r["agents"]: r for r in store.records("policy = 'constant-velocity'")}
    assert set(records) == {"reactive", "non-reactive", "open-loop"}
    assert all(r["status"] == "ok" for r in records.values()), [r["error"] for r in records.values()]
    assert records["open-loop"]["l2_avg__running_mean"] > 0 and records["open-loop"]["frames"] > 0
    assert records["non-reactive"]["episode_score"] is not None
    assert (tmp_path / "logs" / "episodes" / "merge__seed1__expert.npz").exists()
    rrd = records["reactive"]["recording"]
    summary = read_back_summary(rrd)
    assert summary["num_frames"] == records["reactive"]["ticks"]
    assert "open-loop" not in {p.name.split("__")[-1][:-4] for p in (tmp_path / "rec").glob("*.rrd")}


def test_compare_cli_writes_tables_correlations_audit_and_report(tmp_path, capsys):
    suite = tmp_path / "mini.toml"
    suite.write_text(MINI_SUITE)
    out = tmp_path / "cmp"
    assert main(["compare", "--suite", str(suite), "--policies", "constant-velocity,brake", "--out", str(out),
                 "--workers", "1", "--bootstrap", "200"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for title in ("Open loop on the expert logs", "reactive agents", "non-reactive agents", "Ground-truth audit"):
        assert title in text
    saved = json.loads((out / "compare.json").read_text())
    assert {a["simulator"] for a in saved["audit"]} == {"highway-env", "sumo"}
    assert all(0.0 <= a["rate"] <= 1.0 for a in saved["audit"])
    levels = {(c["level"], c["agents"]) for c in saved["correlations"]}
    assert ("policy_scenario", "reactive") in levels and ("policy", "non-reactive") in levels
    html = (out / "report.html").read_text()
    assert "Ground-truth audit" in html and html.count("data:image/png;base64") >= 2
    records = ResultsStore(out).records()
    assert {r["agents"] for r in records} == {"reactive", "non-reactive", "open-loop"}
    # rerunning resumes: nothing new to run, same records
    assert main(["compare", "--suite", str(suite), "--policies", "constant-velocity,brake", "--out", str(out),
                 "--workers", "1", "--bootstrap", "200"]) == 0
    assert len(ResultsStore(out).records()) == len(records)
    assert main(["report", str(out)]) == 0
