"""The report page: the header, the sections in order, and writing run_dir/report.html."""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Sequence

from eval.compare import EPDMS_TABLE, perception_pooled, pseudo_sim_means
from eval.correlation import CLOSED_LOOP_MODES, OPEN_LOOP, best_predictors, correlation_table
from eval.report.markup import DAGGER, DASH, MODE_TITLES, _e, _kv_table, _meta_value, _modes, _page, _policies
from eval.report.scenes import ScenePicture
from eval.report.plots import DEFAULT_SCATTER_CLOSED, DEFAULT_SCATTER_OPEN, _distributions, _img, _scatter, _seed_spread
from eval.report.tables import (CHOICE_KEYS, _audit, _choices, _conventions, _corr_table, _failures, _leaderboard,
                                _headline, _open_detail, _per_scenario, _per_tag, _perception, _pseudo_sim,
                                _seed_pairs)
from eval.seed_variance import SEED_VARIANCE_CHOICES, seed_variance_summary


def _header(run_dir: Path, records: list[dict], meta: dict) -> str:
    policies = _policies(records, meta)
    scenarios = sorted({str(r.get("scenario")) for r in records})
    seeds = sorted({r.get("seed") for r in records if r.get("seed") is not None}, key=lambda s: (str(type(s)), s))
    failed = sum(r.get("status", "ok") != "ok" for r in records)
    rows = [
        ("run dir", str(run_dir)),
        ("suite", meta.get("suite", DASH)),
        ("seeds", meta.get("seeds", seeds) or DASH),
        ("policies", meta.get("policies", policies) or DASH),
        ("scenarios", f"{len(scenarios)}: " + ", ".join(scenarios) if scenarios else DASH),
        ("episodes", f"{len(records)} ({failed} failed); by agents mode: " + ", ".join(
            f"{m} {sum(r.get('agents') == m for r in records)}" for m in [OPEN_LOOP, *CLOSED_LOOP_MODES])),
        ("generated", _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")),
    ]
    shown = {"suite", "seeds", "policies", *CHOICE_KEYS}
    rows += [(k, v) for k, v in meta.items() if k not in shown]
    body = "".join(f"<tr><td class='key'>{_e(k)}</td><td>{_meta_value(v)}</td></tr>" for k, v in rows)
    return f"<table class='meta'>{body}</table>"


def render_report(run_dir: str | Path, records: Sequence[dict], correlations: Sequence[dict] | None = None,
                  audit: Sequence[dict] | None = None, meta: dict | None = None,
                  scenes: Sequence[ScenePicture] | None = None,
                  scatter_open: Sequence[str] = DEFAULT_SCATTER_OPEN,
                  scatter_closed: Sequence[str] = DEFAULT_SCATTER_CLOSED) -> str:
    """The report as an HTML string (see write_report)."""
    run_dir = Path(run_dir)
    records = [dict(r) for r in (records or [])]
    meta = dict(meta or {})
    title = f"sparsead report: {meta.get('suite') or run_dir.name}"
    parts = [f"<h1>{_e(title)}</h1>"]
    if not records:
        parts.append(_header(run_dir, records, meta))
        parts.append("<div class='empty'><b>This run has no episodes.</b> Nothing has finished in "
                     f"<code>{_e(run_dir)}</code> yet (or the selection matched no records), so there is no "
                     "leaderboard, plot or correlation to show.</div>")
        return _page(title, "".join(parts))

    import matplotlib

    policies = _policies(records, meta)
    modes = _modes(records)
    if correlations is None:
        correlations = correlation_table(records)
    correlations = list(correlations)
    nav = [("meta", "Run"), ("leaderboard", "Leaderboard"), ("conventions", "Conventions"),
           ("perception", "Perception"), ("pseudo", "Pseudo-simulation"), ("scatter", "Open vs closed"),
           ("families", "Per family"), ("scenarios", "Per scenario"), ("tags", "Per tag"), ("scenes", "Scenes"),
           ("seeds", "Seed variance"),
           ("audit", "Ground-truth audit"),
           ("headline", "Best predictor"), ("correlations", "Correlation table"), ("choices", "Metric choices")]
    perception = perception_pooled(records)
    parts.append("<nav>" + "".join(f"<a href='#{k}'>{_e(v)}</a>" for k, v in nav) + "</nav>")
    parts.append(f"<h2 id='meta'>Run</h2>{_header(run_dir, records, meta)}")

    parts.append("<h2 id='leaderboard'>Leaderboard</h2><p class='note'>Open loop: pooled over the frames of a "
                 f"policy's ok episodes ({DAGGER}: mean of episode rates, for records without open_loop_accum); "
                 "closed loop: means over ok episodes; policies sorted "
                 f"by {_e(modes[0] if modes else '')} episode score. Open-loop L2 and collision rates are given "
                 "in both conventions where named (<code>per_step</code>: UniAD; "
                 "<code>running_mean</code>: ST-P3 / VAD); "
                 "collision rates in %; METRICS.md conventions (the published code's are under Conventions). "
                 "Perception pooled per policy. Closed-loop columns are split by agents mode. Failed episodes in "
                 "red.</p>")
    parts.append(_leaderboard(records, policies, modes, perception))
    parts.append("<h3>Open loop in detail</h3><p class='note'>Pooled over the frames of each policy's episodes "
                 f"({DAGGER}: mean of episode rates); L2 in m, collision rates in %. <code>obj_col</code> / "
                 "<code>obj_box_col</code>: occupancy grid, unrotated ego box, frames where the expert's own log "
                 "collides excluded; <code>sparse_col</code>: oriented boxes, the same mask; unmasked: without it.</p>")
    parts.append(_open_detail(records, policies, modes))
    parts.append("<h2 id='conventions'>Ours beside the published code</h2><p class='note'>Each open-loop metric "
                 "under our conventions (METRICS.md) and under the published code's (ST-P3 / UniAD / VAD / "
                 "SparseDrive for planning, ViP3D for motion, as we understand that code; the choices are tabulated "
                 "under Metric choices), wherever the two differ. Interval: paired bootstrap over episodes, 95 % "
                 "percentile; <i>differs</i> when it excludes 0.</p>")
    parts.append(_conventions(records))
    parts.append("<h2 id='perception'>Perception</h2><p class='note'>Detection and tracking: nuScenes protocols; "
                 "map: MapTR protocol (AP over Chamfer thresholds 0.5 / 1.0 / 1.5 m); pooled over each policy's "
                 "open-loop frames. &mdash;: not defined (no perception output, or the class is absent from the "
                 "ground truth).</p>")
    parts.append(_perception(perception, policies))
    parts.append("<h2 id='pseudo'>Pseudo-simulation</h2><p class='note'>NAVSIM v1's PDM score: every open-loop plan "
                 "executed non-reactively from the logged state over its 3 s (NAVSIM: 4 s) by the harness's "
                 "controller and vehicle model, the other agents as logged; PDMS = NC &middot; DAC &middot; (5 TTC + "
                 "5 EP + 2 C) / 12 per frame, means over episodes. EP's reference is the expert's own drive. The "
                 "choices are under Metric choices (open-loop harness, <code>pseudo_simulation</code>).</p>")
    pseudo_means = pseudo_sim_means(records)
    parts.append(_pseudo_sim(pseudo_means, policies))
    parts.append("<p class='note'>NAVSIM v2's extended PDM score on the same stretches: EPDMS = NC &middot; DAC "
                 "&middot; DDC &middot; TLC &middot; (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16 (EC undefined on an "
                 "episode's first frame: / 14), with the human filter (a term the expert's logged drive also fails "
                 "is dropped; <i>no filter</i>: the score without it). Lanes, lights and the route come from the "
                 "logged observations. The choices are under Metric choices (<code>pseudo_simulation.epdms</code>)."
                 "</p>")
    parts.append(_pseudo_sim(pseudo_means, policies, EPDMS_TABLE))

    parts.append("<h2 id='scatter'>Open loop against closed loop</h2><p class='note'>One point per (policy, scenario): "
                 "mean over seeds. Titles: Spearman ρ and Kendall τ-b at this level with paired-bootstrap 95 % "
                 "percentile intervals. A good open-loop metric would sort policies like the closed-loop one.</p>")
    with matplotlib.rc_context({"font.family": "DejaVu Sans"}):
        for mode in modes:
            b64 = _scatter(records, correlations, policies, mode, scatter_open, scatter_closed)
            parts.append(f"<h3>{_e(MODE_TITLES.get(mode, mode))}</h3>")
            parts.append(_img(b64, f"open vs closed loop, {mode}") if b64 else
                         "<p class='note'>No (policy, scenario) with both open-loop and closed-loop values.</p>")
        if not modes:
            parts.append("<p class='note'>No closed-loop episodes.</p>")

        parts.append("<h2 id='families'>Distributions per scenario family</h2><p class='note'>Boxes: quartiles over "
                     "episodes; line: median; diamond: mean.</p>")
        b64 = _distributions(records, policies, modes)
        parts.append(_img(b64, "distributions per family") if b64 else "<p class='note'>No closed-loop episodes.</p>")

    parts.append("<h2 id='scenarios'>Per-scenario outcomes</h2><p class='note'>Mean episode score over seeds; "
                 "R: reactive agents, NR: non-reactive (log replay); ✗n: failed episodes.</p>")
    parts.append(_per_scenario(records, policies, modes))
    parts.append("<h2 id='tags'>Per scenario tag</h2><p class='note'>Scenario types (<code>[scenario] tags</code>, "
                 "as nuPlan's): mean episode score over the ok episodes of the scenarios that carry the tag; in "
                 "brackets, the episodes with an at-fault collision. A tag spans families and scenarios.</p>")
    parts.append(_per_tag(records, policies, modes))
    parts.append(_failures(records))
    parts.append("<h2 id='scenes'>Scenes</h2><p class='note'>One bird's-eye view per scenario from the expert's "
                 "logged run of its lowest seed, at the tick with the most road users within &plusmn;51.2 m: the "
                 "ego (green) heading up, the drivable area, lanes, crossings; vehicles blue, every other class "
                 "(pedestrians, cyclists, parked and queued cars: STATIC) orange, pedestrians also marked by a "
                 "yellow dot and cyclists by a cyan one. Logs keep no light states and no plans, so neither is "
                 "drawn.</p>")
    parts.append(_scenes(scenes))

    seeds = seed_variance_summary(records)
    parts.append("<h2 id='seeds'>Seed variance and ranking stability</h2><p class='note'>How far a result moves "
                 "with the seed, and whether the seeds at hand tell two policies apart. Pairs: the difference "
                 "policy a &minus; policy b seed by seed (each seed's mean over the scenarios both completed); "
                 "<i>flip rate</i>: the fraction of single seeds that order the two against the mean over all "
                 "seeds; <i>seeds to separate</i>: how many seeds the 95 % t interval of the mean difference "
                 "needs to exclude 0 at the spread measured here (a planning estimate, 50 % power).</p>")
    with matplotlib.rc_context({"font.family": "DejaVu Sans"}):
        b64 = _seed_spread(seeds["spreads"], policies, modes)
    parts.append(_img(b64, "seed spread per scenario") if b64 else
                 "<p class='note'>No scenario has closed-loop episodes of two seeds or more: no spread.</p>")
    parts.append(_seed_pairs(seeds["pairs"], modes))
    parts.append(f"<h3>Choices</h3>{_kv_table(SEED_VARIANCE_CHOICES)}")

    parts.append("<h2 id='audit'>Ground-truth audit</h2><p class='note'>The expert's logged trajectory scored as if "
                 "it were a plan: how often each open-loop collision metric calls the log itself a collision. "
                 "On nuScenes the occupancy metric gives about 10.3 % and the sparse metric 0.58 % (SparseAD "
                 "appendix); this much of a policy's collision rate is metric artefact. Reduced as the policies' "
                 "rates (pooled over frames); <code>__published</code>: the published code's convention.</p>")
    parts.append(_audit(list(audit or [])))

    parts.append("<h2 id='headline'>Which tier predicts closed loop best</h2><p class='note'>Per agents mode and "
                 "closed-loop metric, the open-loop or pseudo-simulation metric with the largest |Spearman ρ| across "
                 "(policy, scenario) pairs, its paired-bootstrap 95 % interval, and the runner-up; <i>clear lead</i> "
                 "when the best's |ρ| interval lies above the runner-up's |ρ|.</p>")
    parts.append(_headline(best_predictors(correlations)))
    parts.append("<h2 id='correlations'>Correlation table</h2><p class='note'>Every open-loop metric against every "
                 "closed-loop metric. level <code>policy</code>: one point per policy (mean over its episodes); "
                 "<code>policy_scenario</code>: one point per (policy, scenario) (mean over seeds). Intervals: "
                 "paired-bootstrap percentile 95 % (pairs resampled; replicates where a column is constant dropped). "
                 "With a handful of points the percentile bootstrap is unreliable: a perfectly ordered sample gives "
                 "a collapsed interval such as [1.00, 1.00]. p-values are scipy's: Kendall's exact for small n "
                 "without ties, Spearman's from the t approximation, which overstates significance below about "
                 "10 points.</p>")
    parts.append(_corr_table(correlations))
    parts.append(f"<h2 id='choices'>Metric choices</h2>{_choices(meta)}")
    return _page(title, "".join(parts))


def _scenes(scenes: Sequence[ScenePicture] | None) -> str:
    if not scenes:
        return ("<p class='note'>No expert logs in this run (<code>sparsead compare</code>, or <code>run "
                "--agents non-reactive</code>, collects them), so no scene pictures.</p>")
    cells = []
    for pic in scenes:
        title = f"{pic.scenario}, seed {pic.seed}"
        if pic.error:
            cells.append(f"<figure class='scene'><figcaption>{_e(title)}: no picture ({_e(pic.error)})</figcaption>"
                         "</figure>")
            continue
        counts = ", ".join(f"{n} {name}" for name, n in pic.agents_by_class.items()) or "no road users"
        cells.append(f"<figure class='scene'><img alt='{_e(title)}' src='data:image/png;base64,{pic.png_b64}'>"
                     f"<figcaption>{_e(title)}, t = {pic.time_s:.1f} s: {_e(counts)}</figcaption></figure>")
    return "<div class='scenes'>" + "".join(cells) + "</div>"


def write_report(run_dir: str | Path, records: Sequence[dict], correlations: Sequence[dict] | None = None,
                 audit: Sequence[dict] | None = None, meta: dict | None = None,
                 scenes: Sequence[ScenePicture] | None = None, **options) -> Path:
    """Write ``run_dir/report.html`` (one self-contained file) and return its path.

    ``correlations``: rows of ``eval.correlation.correlation_table`` (None: computed with its default
    metrics); ``audit``: [{simulator, metric, rate, frames}]; ``meta``: free-form, its items are shown in
    the header (suite, seeds, policies, metric_choices, ...); ``scenes``: pictures of
    ``eval.report.scenes.scene_pictures`` (None: the section says there are none). ``options``: ``scatter_open`` /
    ``scatter_closed``, the metric lists of the scatter grid. An empty ``records`` writes a report that
    says so.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "report.html"
    text = render_report(run_dir, records, correlations, audit, meta, scenes, **options)
    tmp = path.with_suffix(".html.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path
