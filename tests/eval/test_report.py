import math
import re

import numpy as np
import pytest

from eval.correlation import correlation_table
from eval.report import write_report

EVIL = "<script>alert('x')</script>"
POLICIES = ("expert", "constant-velocity", EVIL)
SCENARIOS = (("highway-dense", "highway", "highway-env"), ("intersection-4way", "intersection", "sumo"))
HORIZONS = ("1s", "2s", "3s", "avg")


def synthetic_records(policies=POLICIES, scenarios=SCENARIOS, seeds=(0, 1)) -> list[dict]:
    """policies x scenarios x seeds x (open-loop, reactive, non-reactive), the record layout of the store."""
    rng = np.random.default_rng(0)
    records = []
    for pi, policy in enumerate(policies):
        for scenario, family, simulator in scenarios:
            for seed in seeds:
                base = {"policy": policy, "scenario": scenario, "seed": seed, "family": family,
                        "simulator": simulator, "status": "ok", "error": None}
                ol = {**base, "agents": "open-loop", "frames": 40, "min_ade_m": math.nan, "min_fde_m": math.nan,
                      "miss_rate": math.nan, "epa": math.nan}
                for conv in ("per_step", "running_mean"):
                    for h in HORIZONS:
                        ol[f"l2_{h}__{conv}"] = 0.4 * pi + 0.1 * rng.random()
                        ol[f"obj_col_{h}__{conv}"] = 0.002 * pi * rng.random()
                        ol[f"obj_box_col_{h}__{conv}"] = 0.01 * pi * rng.random()
                        ol[f"sparse_col_{h}__{conv}"] = 0.005 * pi * rng.random()
                        ol[f"sparse_col_unmasked_{h}__{conv}"] = 0.006 * pi * rng.random()
                records.append(ol)
                for agents in ("reactive", "non-reactive"):
                    at_fault = float(rng.integers(0, 2)) * pi
                    score = max(0.0, 1.0 - 0.3 * pi - 0.05 * rng.random()) * (at_fault == 0)
                    records.append({**base, "agents": agents, "episode_score": score,
                                    "no_at_fault_collision": float(at_fault == 0), "drivable_area_compliance": 1.0,
                                    "driving_direction_compliance": 1.0, "making_progress": 1.0,
                                    "progress": 1.0 - 0.2 * pi, "ttc_within_bound": 1.0, "speed_limit_compliance": 1.0,
                                    "comfort": 1.0, "route_completion": 1.0 - 0.1 * pi, "driving_score": score,
                                    "collisions_total": at_fault, "collisions_at_fault": at_fault,
                                    "collisions_per_km": at_fault * 2.0, "time_to_first_collision_s": math.nan,
                                    "min_ttc_s": 2.0, "distance_driven_m": 200.0, "ego_progress_m": 180.0})
    records.append({"policy": "constant-velocity", "scenario": "highway-dense", "seed": 7, "agents": "reactive",
                    "family": "highway", "simulator": "highway-env", "status": "failed",
                    "error": "RuntimeError: <boom> & co"})
    return records


AUDIT = [
    {"simulator": "highway-env", "metric": "obj_box_col_avg__running_mean", "rate": 0.061, "frames": 400},
    {"simulator": "highway-env", "metric": "sparse_col_avg__running_mean", "rate": 0.0, "frames": 400},
    {"simulator": "sumo", "metric": "obj_box_col_avg__running_mean", "rate": 0.103, "frames": 350},
    {"simulator": "sumo", "metric": "sparse_col_avg__running_mean", "rate": math.nan, "frames": 350},
]
META = {"suite": "default", "seeds": [0, 1], "policies": list(POLICIES),
        "metric_choices": {"at_fault": "front strike, stopped agent, lateral while changing lanes",
                           "l2": "both per_step and running_mean"}}


def _external_refs(text: str) -> list[str]:
    return re.findall(r"""(?:src|href)\s*=\s*["']?\s*(?:https?:)?//|url\(\s*["']?(?:https?:)?//|@import""", text)


def test_report_is_self_contained_and_complete(tmp_path):
    records = synthetic_records()
    correlations = correlation_table(records, ["l2_avg__running_mean", "obj_box_col_avg__running_mean", "epa"],
                                     ["episode_score", "collisions_at_fault"], n_boot=200)
    path = write_report(tmp_path, records, correlations, AUDIT, META,
                        scatter_open=("l2_avg__running_mean", "obj_box_col_avg__running_mean"))
    assert path == tmp_path / "report.html" and path.is_file()
    text = path.read_text(encoding="utf-8")

    # Figures: one scatter grid per closed-loop agents mode, one distribution figure, one seed-spread figure.
    images = re.findall(r'<img [^>]*src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(images) == 4
    assert all(len(b) > 1000 for b in images)
    assert _external_refs(text) == []

    for heading in ("Leaderboard", "Open loop against closed loop", "Distributions per scenario family",
                    "Per-scenario outcomes", "Seed variance and ranking stability", "Ground-truth audit",
                    "Correlation table"):
        assert heading in text
    # Seed stability: every pair of the 3 policies, 2 metrics, 2 agents modes; the choices named. The headline:
    # the best predictor of the score in each agents mode (the other 2 rows of that cell).
    assert text.count("<td class='name'><code>episode_score</code></td>") == 3 * 2 + 2
    assert "Which tier predicts closed loop best" in text
    assert "seeds to separate" in text and "50 % power" in text
    assert text.count("<table") >= 6
    # Escaping: the policy name never appears raw, only escaped.
    assert "<script>" not in text
    assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt;" in text
    assert "<boom>" not in text
    # Labels and values.
    assert "closed loop, reactive agents" in text and "non-reactive agents (log replay)" in text
    assert "l2_avg__running_mean" in text and "metric_choices" in text and "front strike" in text
    assert "10.30 %" in text and "\u2014" in text  # audit in %; NaN as an em dash
    # Correlation table: one block per (level, agents); epa has no values and is listed, not tabulated.
    block = "<tr class='fam'><td colspan='8'>level <code>{}</code>:"
    assert text.count(block.format("policy_scenario")) == 2 and text.count(block.format("policy")) == 2
    assert "Not shown, no paired values: <code>epa</code>" in text
    assert text.count("<td class='name'>l2_avg__running_mean</td>") == 2 * 2 * 2


def test_report_computes_correlations_when_not_given(tmp_path):
    records = [r for r in synthetic_records() if r["agents"] != "non-reactive"]
    for r in records:
        r.pop("progress", None)  # a missing column
    path = write_report(tmp_path, records, None, [], {})
    text = path.read_text(encoding="utf-8")
    assert len(re.findall(r'src="data:image/png;base64,', text)) == 3  # scatter, distributions, seed spread
    assert "No ground-truth audit" in text
    assert "level <code>policy</code>: one point per policy" in text and "closed loop with reactive agents" in text
    assert "non-reactive agents" not in text


def test_closed_loop_only_run(tmp_path):
    """What the runner writes today: reactive episodes only, None for absent values (DuckDB)."""
    records = [{**r, "min_ttc_s": None} for r in synthetic_records(seeds=(0,)) if r["agents"] == "reactive"]
    text = write_report(tmp_path, records, None, None, None).read_text(encoding="utf-8")
    assert "No open-loop records in this run" in text
    assert "No (policy, scenario) with both open-loop and closed-loop values" in text
    assert len(re.findall(r'src="data:image/png;base64,', text)) == 1  # the distributions only
    assert "two seeds or more: no spread" in text  # one seed
    assert "&lt;script&gt;" in text and "<script>" not in text


def test_empty_run(tmp_path):
    path = write_report(tmp_path / "run", [], [], [], {"suite": "smoke"})
    text = path.read_text(encoding="utf-8")
    assert "This run has no episodes" in text
    assert "<img" not in text and _external_refs(text) == []


def test_all_failed_run(tmp_path):
    records = [r for r in synthetic_records(seeds=(0,)) if r["status"] == "failed"]
    text = write_report(tmp_path, records, None, None, {}).read_text(encoding="utf-8")
    assert "No closed-loop episodes" in text and "Failed episodes (1)" in text
    assert "RuntimeError: &lt;boom&gt; &amp; co" in text and "<boom>" not in text
    assert "<img" not in text


def test_render_says_when_chromium_is_missing(tmp_path, monkeypatch):
    import pytest

    from eval import render

    monkeypatch.setattr(render.shutil, "which", lambda name: None)
    page = tmp_path / "r.html"
    page.write_text("<p>x</p>")
    with pytest.raises(render.ChromiumNotFound, match="apt-get install -y chromium"):
        render.render_html_to_png(page, tmp_path / "r.png")
    assert render.main([str(page), str(tmp_path / "r.png")]) == 1


def _with_accumulations(records):
    """constant-velocity's open-loop records get open_loop_accum (ours and published L2 sums); the expert's a
    perception accumulation; the others keep none (their open-loop cells fall back to episode means)."""
    import json

    from eval.metrics.perception import MapAccumulation, PerceptionAccumulation, TrackingSequence, detection_frame

    car = np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 5.0, 0.0]])
    out, k = [], 0
    for r in records:
        r = dict(r)
        if r["agents"] == "open-loop" and r["policy"] == "constant-velocity":
            sums, counts = (10.0, 10) if k == 0 else (3.0, 1)  # 1 m over 10 frames, then 3 m over 1 frame, x3
            k += 1
            r["open_loop_accum"] = json.dumps({"version": 1, "horizon": {
                "ours": {"l2": [[sums] * 6, [counts] * 6]}, "published": {"l2": [[2 * sums] * 6, [counts] * 6]}},
                "motion": {"ours": None, "published": None}})
            r["l2_avg__running_mean"] = sums / counts
            r["l2_avg__running_mean__published"] = 2 * sums / counts
        if r["agents"] == "open-loop" and r["policy"] == "expert":
            frame = detection_frame(car, [0.9], [0], car, [0])
            r["perception_accum"] = PerceptionAccumulation.of_frames(
                [frame], [MapAccumulation.empty()], [TrackingSequence.empty()]).encode()
        out.append(r)
    return out


def test_report_pools_open_loop_shows_conventions_perception_and_choices(tmp_path):
    from eval.metrics.perception import PERCEPTION_CHOICES
    from eval.open_loop import OPEN_LOOP_CHOICES
    from eval.report.tables import _ol_value

    records = _with_accumulations(synthetic_records())
    cv = [r for r in records if r["agents"] == "open-loop" and r["policy"] == "constant-velocity"]
    assert _ol_value(cv, "l2_avg__running_mean") == (pytest.approx((10.0 + 9.0) / 13), True)  # pooled, not 2.5
    ev = [r for r in records if r["agents"] == "open-loop" and r["policy"] == EVIL]
    assert _ol_value(ev, "l2_avg__running_mean")[1] is False  # no accumulation: the mean of episode rates
    meta = {**META, "open_loop_choices": OPEN_LOOP_CHOICES, "perception_choices": PERCEPTION_CHOICES}
    small = {"scatter_open": ("l2_avg__running_mean",), "scatter_closed": ("episode_score",)}  # fewer figures
    text = write_report(tmp_path, records, [], AUDIT, meta, **small).read_text(encoding="utf-8")
    for heading in ("Ours beside the published code", "Perception", "Metric choices", "Open-loop metric conventions",
                    "Reduction over episodes", "Perception choices"):
        assert heading in text
    assert "1.46" in text and "\u2020" in text  # pooled L2 of constant-velocity; daggers for the others
    # ours 19 / 13 beside published 38 / 13: the difference -1.46 m, the same in every resample
    assert "-1.46" in text and "2.92" in text
    assert "count_as_no_collision" in text and "planning_eval.py" in text and "ViP3D" in text
    assert "fifth TP term" in text and "mATE" in text  # NDS is shown with its note
    assert "This run's summary records no choices" not in text
    bare = write_report(tmp_path / "bare", [r for r in records if r["agents"] == "open-loop"], [], AUDIT,
                        META).read_text(encoding="utf-8")
    assert "This run's summary records no choices; shown are the current code's" in bare
    assert "open_loop_choices" not in _header_rows(text)  # tabulated in its own section, not in the run header


def _header_rows(text: str) -> str:
    start = text.index("<h2 id='meta'>")
    return text[start:text.index("<h2 id='leaderboard'>")]


def test_report_aggregates_per_scenario_tag(tmp_path):
    records = [r for r in synthetic_records(seeds=(0, 1)) if r["agents"] != "open-loop"]
    for r in records:
        r["tags"] = "critical,cut_in" if r["scenario"] == "highway-dense" else ""
    text = write_report(tmp_path, records, None, None, {}).read_text(encoding="utf-8")
    section = text.split("<h2 id='tags'>", 1)[1].split("<h2", 1)[0]
    assert "<code>critical</code>" in section and "<code>cut_in</code>" in section
    # expert, reactive, on the tagged scenario: the mean of its two seeds' scores, at-fault episodes counted.
    mine = [r for r in records if r["policy"] == "expert" and r["agents"] == "reactive" and r["tags"]]
    expected = f"{np.mean([r['episode_score'] for r in mine]):.2f}"
    faults = sum(r["collisions_at_fault"] > 0 for r in mine)
    assert f">{expected} <span class='note' title='episodes with an at-fault collision'>({faults})</span>" in section
    untagged = write_report(tmp_path / "u", [{**r, "tags": ""} for r in records], None, None, {})
    assert "No tagged scenarios in this run" in untagged.read_text(encoding="utf-8")
