"""Agents modes through the runner and `sparsead compare` end to end, on real simulators."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from eval.cli import main
from eval.provenance import package_versions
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
    # one scene picture per scenario, from its expert log, captioned with the road users it shows
    assert html.count("<figure class='scene'><img") == 2
    assert "merge, seed 0, t = " in html and "sumo-merge-light, seed 0, t = " in html
    # The conventions, the perception table and the choices: printed, saved and reported.
    for title in ("beside the published code's conventions", "Perception on the expert logs", "NDS here"):
        assert title in text
    assert {"open_loop_choices", "perception_choices", "observation_choices", "conventions", "perception",
            "open_loop"} <= set(saved)
    assert set(saved["open_loop"]) == {"pooled_over_frames", "mean_of_episode_rates"}
    assert saved["software"]["packages"] == package_versions()  # the versions these numbers came from
    assert saved["open_loop_choices"]["reduction"]["used"] == "pooled_over_frames"
    assert "fifth" in saved["perception_choices"]["nds"]
    assert {a["reduction"] for a in saved["audit"]} == {"pooled_over_frames"}
    assert any(a["metric"].endswith("__published") for a in saved["audit"])
    assert all(math.isnan(v) for k, v in saved["perception"]["constant-velocity"].items() if k.startswith("det_"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["open_loop_choices"] == saved["open_loop_choices"]
    # Seed variance: printed, in compare.json and summary.json; one seed, so no interval and no estimate.
    assert "Seed stability, reactive agents" in text and "Seed stability, non-reactive agents" in text
    assert saved["seed_variance"] == summary["seed_variance"]
    pairs = {(r["agents"], r["metric"], r["policy_a"], r["policy_b"]): r for r in saved["seed_variance"]["pairs"]}
    pair = pairs[("reactive", "episode_score", "brake", "constant-velocity")]
    assert pair["seeds"] == 1 and pair["seeds_to_separate"] is None and not pair["separated"]
    assert ("reactive", "episode_score", "brake", "expert") in pairs  # the reference is a policy like the others
    assert "Seed variance and ranking stability" in html
    # Pseudo-simulation: the open-loop plans PDM-scored; printed, saved, reported and correlated
    assert "Pseudo-simulation on the expert logs" in text and "Pseudo-simulation" in html
    pdms = saved["pseudo_simulation"]["means"]
    assert set(pdms) == {"constant-velocity", "brake"} and all(0.0 <= m["pdms"] <= 1.0 for m in pdms.values())
    assert pdms["brake"]["pdms_ep"] < pdms["constant-velocity"]["pdms_ep"]  # braking makes no progress
    assert "ep_reference" in saved["pseudo_simulation"]["choices"]
    assert any(c["open_metric"] == "pdms" and c["n"] for c in saved["correlations"])
    assert all(0.0 <= m["epdms"] <= 1.0 for m in pdms.values()) and "extended PDM score" in text
    assert "epdms" in saved["pseudo_simulation"]["choices"] and "EPDMS" in html
    assert any(c["open_metric"] == "epdms" and c["n"] for c in saved["correlations"])
    assert "Which tier predicts closed loop best here" in text
    assert {(b["agents"], b["closed_metric"]) for b in saved["best_predictors"]} <= {
        (m, c) for m in ("reactive", "non-reactive") for c in ("episode_score", "collisions_at_fault")}
    assert summary["perception_choices"] == saved["perception_choices"]
    for heading in ("Ours beside the published code", "Metric choices", "Open-loop metric conventions",
                    "Perception choices", "No perception output in this run"):
        assert heading in html
    records = ResultsStore(out).records()
    assert {r["agents"] for r in records} == {"reactive", "non-reactive", "open-loop"}
    # rerunning resumes: nothing new to run, same records
    assert main(["compare", "--suite", str(suite), "--policies", "constant-velocity,brake", "--out", str(out),
                 "--workers", "1", "--bootstrap", "200"]) == 0
    assert len(ResultsStore(out).records()) == len(records)
    assert main(["report", str(out)]) == 0


# ---- reductions, conventions and perception from records: hand-computed ---------------------------
def _record(policy, l2_sums, l2_counts, pub_sums=None, ade=None, matched=None, seed=0, perception=""):
    """An ok open-loop record whose open_loop_accum holds these per-waypoint L2 sums / counts and motion totals."""
    def motion(total, n):
        return None if total is None else {"sum_min_ade_m": total, "sum_min_fde_m": total, "num_matched": n,
                                           "num_misses": 0, "num_hits": n, "num_false_positives": n, "num_gt": n}
    pub = pub_sums if pub_sums is not None else l2_sums
    accum = {"version": 1, "horizon": {"ours": {"l2": [[l2_sums] * 6, [l2_counts] * 6]},
                                       "published": {"l2": [[pub] * 6, [l2_counts] * 6]}},
             "motion": {"ours": motion(ade, matched), "published": motion(ade, matched)}}
    own = l2_sums / l2_counts
    return {"policy": policy, "scenario": "s", "seed": seed, "agents": "open-loop", "status": "ok",
            "l2_avg__running_mean": own, "l2_avg__per_step": own, "l2_avg__running_mean__published": pub / l2_counts,
            "min_ade_m": math.nan if ade is None else ade / matched, "open_loop_accum": json.dumps(accum),
            "perception_accum": perception}


def test_open_loop_rates_pooled_over_frames_and_as_the_mean_of_episode_rates():
    from eval.compare import open_loop_means

    # Episode A: 1 frame, 1 m at every waypoint; episode B: 2 frames, 3 m each (sums 6 of 2).
    records = [_record("p", 1.0, 1, ade=1.0, matched=1), _record("p", 6.0, 2, ade=6.0, matched=2, seed=1)]
    pooled = open_loop_means(records)["p"]
    assert pooled["l2_avg__running_mean"] == pytest.approx(7.0 / 3) and pooled["episodes"] == 2
    assert pooled["min_ade_m"] == pytest.approx(7.0 / 3)  # (1 + 6) m over 3 matched agents
    mean = open_loop_means(records, "mean_of_episode_rates")["p"]
    assert mean["l2_avg__running_mean"] == pytest.approx(2.0) and mean["min_ade_m"] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="unknown reduction"):
        open_loop_means(records, "median")
    # A record without open_loop_accum (an older store) cannot be pooled: the policy falls back, named; failed
    # records never count.
    old = open_loop_means([{**records[0], "open_loop_accum": None}, records[1]])["p"]
    assert old["reduction"] == "mean_of_episode_rates" and old["l2_avg__running_mean"] == pytest.approx(2.0)
    assert open_loop_means(records)["p"]["reduction"] == "pooled_over_frames"
    assert open_loop_means(records + [{**records[0], "status": "failed"}])["p"]["episodes"] == 2


def test_conventions_rows_with_a_paired_bootstrap_interval():
    from eval.compare import convention_rows

    # The published L2 is 1 m larger at every waypoint of every frame: ours - published = -1 in every resample.
    records = [_record("p", 1.0, 1, pub_sums=2.0), _record("p", 6.0, 2, pub_sums=8.0, seed=1)]
    rows = {r["metric"]: r for r in convention_rows(records, n_boot=200)}
    r = rows["l2_avg__running_mean"]
    assert (r["ours"], r["published"]) == pytest.approx((7.0 / 3, 10.0 / 3))
    assert (r["difference"], r["difference_lo"], r["difference_hi"]) == pytest.approx((-1.0, -1.0, -1.0))
    assert r["differs"] and not r["same"] and r["reduction"] == "pooled_over_frames"
    assert r["ours_episode_mean"] == pytest.approx(2.0) and r["published_episode_mean"] == pytest.approx(3.0)
    # Same numbers under both conventions, and metrics nobody has (motion without predictions).
    same = {m["metric"]: m for m in convention_rows([_record("p", 1.0, 1), _record("p", 2.0, 1, seed=1)], 50)}
    assert same["l2_avg__per_step"]["same"] and not same["l2_avg__per_step"]["differs"]
    assert same["min_ade_m"]["undefined"]


def test_perception_pooled_per_policy():
    from eval.compare import perception_pooled
    from eval.metrics.perception import MapAccumulation, PerceptionAccumulation, TrackingSequence, detection_frame

    car = np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 5.0, 0.0]])
    far = car + [20.0, 0, 0, 0, 0, 0, 0]

    def accum(pred, score):
        frame = detection_frame(pred, [score], [0], car, [0])
        return PerceptionAccumulation.of_frames([frame], [MapAccumulation.empty()], [TrackingSequence.empty()]).encode()

    # A TP (0.9) in one episode, a FP (0.95) in the other, one car each: pooled AP 8.2 / 81 (see the metric tests).
    records = [_record("sparse", 1.0, 1, perception=accum(car, 0.9)),
               _record("sparse", 1.0, 1, perception=accum(far, 0.95), seed=1), _record("cv", 1.0, 1)]
    pooled = perception_pooled(records)
    assert pooled["sparse"]["det_ap_vehicle"] == pytest.approx(8.2 / 81)
    assert pooled["sparse"]["episodes"] == 2 and pooled["sparse"]["frames"] == 2
    assert pooled["cv"]["episodes"] == 0 and math.isnan(pooled["cv"]["det_map"])  # absent, not zero


def test_the_audit_pools_over_frames_or_averages_episode_rates():
    from eval.compare import reduce_audit
    from eval.metrics.open_loop import HorizonSums

    def sums(collisions, frames):  # one collision count at every waypoint
        h = HorizonSums(np.full(6, float(collisions)), np.full(6, frames))
        return {c: {"gt_obj_col": h, "gt_obj_box_col": h, "gt_sparse_col": h} for c in ("ours", "published")}

    # Episode A: 1 collision in 10 frames; B: 0 in 30. Pooled 1 / 40; the mean of episode rates (0.1 + 0) / 2.
    rows = reduce_audit({"sim": [(sums(1, 10), 10), (sums(0, 30), 30)]})
    box = next(r for r in rows if r["metric"] == "obj_box_col_avg__per_step")
    assert box["rate"] == box["rate_pooled"] == pytest.approx(0.025) and box["rate_episode_mean"] == pytest.approx(0.05)
    assert box["frames"] == 40 and box["episodes"] == 2
    mean_rows = reduce_audit({"sim": [(sums(1, 10), 10), (sums(0, 30), 30)]}, "mean_of_episode_rates")
    assert next(r for r in mean_rows if r["metric"] == "obj_box_col_avg__per_step")["rate"] == pytest.approx(0.05)
