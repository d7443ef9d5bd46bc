"""Open loop against closed loop: the ground-truth audit, the printed tables, the saved comparison.

`sparsead compare` runs every policy open loop and closed loop (reactive and non-reactive) on
the same scenarios and seeds (`eval.runner`), then this module summarises the records: open-loop
rates per policy (both L2 conventions named), our metric conventions beside the published
code's with a bootstrap interval of the difference, the perception metrics pooled per policy,
the closed-loop summary per agents mode, rank correlations with bootstrap intervals
(`eval.correlation`), and the expert logs' own collision rates under every open-loop collision
metric (the SparseAD appendix's ground-truth audit).

Reductions (`eval.open_loop.REDUCTION_CHOICES`): policies' open-loop rates and the audit are
reduced the same way, ``pooled_over_frames`` by default (every frame of every episode in one
batch, exact from the records' ``open_loop_accum``); ``mean_of_episode_rates`` is offered beside
it (compare.json holds both).
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np

from eval.metrics.catalogue import COMPARE_EPDMS, COMPARE_OPEN_LOOP, COMPARE_PDMS, COMPARE_PERCEPTION, format_value
from eval.metrics.open_loop.common import PUBLISHED_SUFFIX

AUDIT_METRICS = ("obj_col_avg__running_mean", "obj_box_col_avg__running_mean", "sparse_col_avg__running_mean",
                 "obj_col_avg__per_step", "obj_box_col_avg__per_step", "sparse_col_avg__per_step")
OPEN_LOOP_TABLE = tuple((c.key, c.header) for c in COMPARE_OPEN_LOOP)  # (key, title) from the catalogue
# Ours beside the published code's, in the conventions table and compare.json.
CONVENTION_METRICS = (
    "l2_avg__running_mean", "l2_avg__per_step", "l2_3s__per_step", "obj_col_avg__running_mean",
    "obj_box_col_avg__running_mean", "obj_box_col_avg__per_step", "sparse_col_avg__running_mean",
    "sparse_col_unmasked_avg__running_mean", "min_ade_m", "min_fde_m", "miss_rate", "epa",
)
PERCEPTION_TABLE = tuple((c.key, c.header) for c in COMPARE_PERCEPTION)
KEY_PAIRS = (  # the correlations printed in the terminal; every pair is in compare.json and the report
    ("l2_avg__running_mean", "episode_score"), ("l2_avg__per_step", "episode_score"),
    ("obj_box_col_avg__running_mean", "collisions_at_fault"), ("sparse_col_avg__running_mean", "collisions_at_fault"),
    ("l2_avg__running_mean", "collisions_at_fault"), ("obj_box_col_avg__running_mean", "episode_score"),
    ("pdms", "episode_score"), ("pdms", "collisions_at_fault"),
    ("epdms", "episode_score"), ("epdms", "collisions_at_fault"),
)
PSEUDO_SIM_TABLE = tuple((c.key, c.title) for c in COMPARE_PDMS)
EPDMS_TABLE = tuple((c.key, c.title) for c in COMPARE_EPDMS)
PERCEPTION_TABLE_WIDTH = 200  # characters: the perception table's 17 columns unsqueezed
CONVENTIONS_BOOTSTRAP = 1000  # resamples of episodes for the interval of ours - published
CONVENTIONS_CONFIDENCE = 0.95
_SAME_TOL = 1e-12  # ours and published closer than this count as the same number


def _isnan(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _open_loop_ok(records: list[dict]) -> list[dict]:
    return [r for r in records if r.get("agents") == "open-loop" and r.get("status") == "ok"]


def _by_policy(records: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in _open_loop_ok(records):
        out.setdefault(r["policy"], []).append(r)
    return out


def parse_accum(record: dict) -> dict | None:
    """The record's parsed open_loop_accum, or None (an older record without it)."""
    text = record.get("open_loop_accum")
    if not text:
        return None
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return None


def split_metric(metric: str) -> tuple[str, str | None, str | None, str]:
    """'obj_box_col_avg__running_mean__published' -> ('obj_box_col', 'avg', 'running_mean', 'published');
    'epa' -> ('epa', None, None, 'ours')."""
    convention = "published" if metric.endswith(PUBLISHED_SUFFIX) else "ours"
    name = metric[: -len(PUBLISHED_SUFFIX)] if convention == "published" else metric
    head, _, conv = name.partition("__")
    if not conv:
        return head, None, None, convention
    base, _, horizon = head.rpartition("_")
    return base, horizon, conv, convention


def _horizon_values(means: np.ndarray, horizon: str, conv: str) -> np.ndarray:
    """(R, 6) per-waypoint means -> (R,) the value at `horizon` ('1s'..'3s', 'avg') in convention `conv`."""
    from eval.metrics.open_loop.common import HORIZONS_S, PER_STEP, horizon_index

    def at(t: int) -> np.ndarray:
        k = horizon_index(t)
        return means[:, k] if conv == PER_STEP else np.nanmean(means[:, : k + 1], axis=1)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if horizon == "avg":
            return np.nanmean(np.stack([at(t) for t in HORIZONS_S], axis=1), axis=1)
        return at(int(horizon.rstrip("s")))


def _episode_arrays(rows: list[dict], metric: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-episode (numerators, denominators) of `metric` from open_loop_accum, or None if none has it.

    Horizon metrics: (E, 6) sums and counts; motion: (E, 7) totals and a dummy (E, 0)."""
    from eval.metrics.open_loop.motion import MOTION_TOTALS

    base, horizon, conv, convention = split_metric(metric)
    accs = [a for a in (parse_accum(r) for r in rows) if a is not None]
    if horizon is None:
        totals = [a["motion"].get(convention) for a in accs if a.get("motion")]
        totals = [t for t in totals if t]
        if not totals:
            return None
        return np.array([[t[k] for k in MOTION_TOTALS] for t in totals], dtype=np.float64), np.zeros((len(totals), 0))
    pairs = [a["horizon"][convention][base] for a in accs if base in a.get("horizon", {}).get(convention, {})]
    if not pairs:
        return None
    return (np.array([p[0] for p in pairs], dtype=np.float64), np.array([p[1] for p in pairs], dtype=np.float64))


def _pooled_from_arrays(metric: str, num: np.ndarray, den: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(R, E) episode multiplicities -> (R,) pooled values of `metric` (R = 1 for the point estimate)."""
    from eval.metrics.open_loop.motion import MOTION_CONVENTIONS, MOTION_TOTALS, motion_from_totals

    base, horizon, conv, convention = split_metric(metric)
    if horizon is None:
        totals = weights @ num  # (R, 7)
        rows = [motion_from_totals(dict(zip(MOTION_TOTALS, t)), MOTION_CONVENTIONS[convention]) for t in totals]
        return np.array([r.get(base, math.nan) for r in rows])
    sums, counts = weights @ num, weights @ den  # (R, 6)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(counts > 0, sums / np.maximum(counts, 1e-300), np.nan)
    return _horizon_values(means, horizon, conv)


def pooled_value(rows: list[dict], metric: str) -> float:
    """`metric` over the episodes `rows`, pooled over frames (exact, from open_loop_accum); NaN if none has it."""
    arrays = _episode_arrays(rows, metric)
    if arrays is None:
        return math.nan
    num, den = arrays
    return float(_pooled_from_arrays(metric, num, den, np.ones((1, len(num))))[0])


def episode_mean(rows: list[dict], metric: str) -> float:
    vals = [r.get(metric) for r in rows]
    vals = [float(v) for v in vals if not _isnan(v)]
    return float(np.mean(vals)) if vals else math.nan


def open_loop_means(records: list[dict], reduction: str | None = None, metrics=None) -> dict[str, dict[str, float]]:
    """Per policy: each metric reduced over its ok open-loop episodes (`reduction`, default pooled_over_frames);
    ``row["reduction"]`` names the one used (pooling needs every record's open_loop_accum)."""
    from eval.open_loop import EPISODE_MEAN, POOLED, REDUCTIONS

    reduction = reduction or POOLED
    if reduction not in REDUCTIONS:
        raise ValueError(f"unknown reduction {reduction!r}; use one of {REDUCTIONS}")
    metrics = list(metrics or [m for m, _ in OPEN_LOOP_TABLE])
    out: dict[str, dict[str, float]] = {}
    for policy, mine in _by_policy(records).items():
        # Records without open_loop_accum (written before it existed) cannot be pooled: that policy falls back
        # to the mean of its episode rates, and says so in its row.
        used = reduction if reduction != POOLED or all(parse_accum(r) is not None for r in mine) else EPISODE_MEAN
        row = {m: (pooled_value(mine, m) if used == POOLED else episode_mean(mine, m)) for m in metrics}
        row["episodes"] = len(mine)
        row["reduction"] = used
        out[policy] = row
    return out


def convention_rows(records: list[dict], n_boot: int = CONVENTIONS_BOOTSTRAP, seed: int = 0,
                    metrics=CONVENTION_METRICS) -> list[dict]:
    """Ours beside the published code's convention, per policy and metric, pooled over frames.

    Each row: policy, metric, ours, published, difference (ours - published) with a paired
    bootstrap percentile interval over episodes (episodes resampled with replacement, both
    conventions from the same resample), ``differs`` (the interval excludes 0), ``same`` (equal
    values), ``undefined`` (NaN in both, e.g. motion metrics of a policy that never predicts),
    and both numbers under the other reduction (``*_episode_mean``).
    """
    rng = np.random.default_rng(seed)
    lo_q, hi_q = 100 * (1 - CONVENTIONS_CONFIDENCE) / 2, 100 * (1 + CONVENTIONS_CONFIDENCE) / 2
    out = []
    for policy, mine in _by_policy(records).items():
        weights = None
        for metric in metrics:
            pub = metric + PUBLISHED_SUFFIX
            a, b = _episode_arrays(mine, metric), _episode_arrays(mine, pub)
            row = {"policy": policy, "metric": metric, "ours": math.nan, "published": math.nan,
                   "difference": math.nan, "difference_lo": math.nan, "difference_hi": math.nan, "differs": False,
                   "same": False, "undefined": True, "episodes": len(mine), "reduction": "pooled_over_frames",
                   "ours_episode_mean": episode_mean(mine, metric), "published_episode_mean": episode_mean(mine, pub)}
            if a is not None and b is not None and len(a[0]) == len(b[0]):
                e = len(a[0])
                one = np.ones((1, e))
                row["ours"] = float(_pooled_from_arrays(metric, *a, one)[0])
                row["published"] = float(_pooled_from_arrays(pub, *b, one)[0])
                row["difference"] = row["ours"] - row["published"]
                row["undefined"] = math.isnan(row["ours"]) and math.isnan(row["published"])
                row["same"] = bool(abs(row["difference"]) <= _SAME_TOL)
                if n_boot > 0 and e > 1 and not math.isnan(row["difference"]):
                    if weights is None or weights.shape[1] != e:
                        weights = rng.multinomial(e, np.full(e, 1.0 / e), size=n_boot).astype(np.float64)
                    diff = _pooled_from_arrays(metric, *a, weights) - _pooled_from_arrays(pub, *b, weights)
                    diff = diff[np.isfinite(diff)]
                    if len(diff):
                        row["difference_lo"], row["difference_hi"] = (float(v) for v in np.percentile(diff, [lo_q, hi_q]))
                        row["differs"] = bool(row["difference_lo"] > 0 or row["difference_hi"] < 0)
            out.append(row)
    return out


def perception_pooled(records: list[dict]) -> dict[str, dict[str, float]]:
    """Per policy with perception output: the PERCEPTION_COLUMNS pooled over its episodes (+ episodes, frames)."""
    from eval.metrics.perception import PERCEPTION_COLUMNS, PerceptionAccumulation, perception_metrics

    out = {}
    for policy, mine in _by_policy(records).items():
        accs = [PerceptionAccumulation.decode(r["perception_accum"]) for r in mine if r.get("perception_accum")]
        if not accs:
            out[policy] = {**dict.fromkeys(PERCEPTION_COLUMNS, math.nan), "episodes": 0, "frames": 0}
            continue
        pooled = PerceptionAccumulation.pool(accs)
        out[policy] = {**perception_metrics(pooled), "episodes": len(accs), "frames": pooled.frames}
    return out


def compare_summary(records: list[dict], n_boot: int = CONVENTIONS_BOOTSTRAP) -> dict:
    """What compare.json holds beside correlations and audit: open-loop rates under both reductions and both
    conventions, the conventions table, pooled perception, and the open-loop and perception choices."""
    from envs.observation import ObservationConfig, observation_choices
    from eval.metrics.perception import PERCEPTION_CHOICES
    from eval.open_loop import OPEN_LOOP_CHOICES, REDUCTIONS
    from eval.provenance import software

    metrics = [m for m, _ in OPEN_LOOP_TABLE] + list(CONVENTION_METRICS)
    metrics = list(dict.fromkeys(metrics + [m + PUBLISHED_SUFFIX for m in metrics]))
    from eval.pseudo_sim import PSEUDO_SIM_CHOICES

    return {
        "pseudo_simulation": {"means": pseudo_sim_means(records), "choices": PSEUDO_SIM_CHOICES},
        "open_loop": {red: open_loop_means(records, red, metrics) for red in REDUCTIONS},
        "conventions": convention_rows(records, n_boot),
        "perception": perception_pooled(records),
        "open_loop_choices": OPEN_LOOP_CHOICES,
        "perception_choices": PERCEPTION_CHOICES,
        "observation_choices": observation_choices(ObservationConfig()),
        "software": software(),
    }


def ground_truth_audit(logs_dir: str | Path, scenarios=None, seeds=None, reduction: str | None = None) -> list[dict]:
    """Per simulator and metric (ours, then the published code's ``__published``): the collision rate of the
    logged expert futures, reduced like the policies' rates (`reduction`, default pooled_over_frames).

    Each row: simulator, metric, convention, rate (under `reduction`), rate_pooled, rate_episode_mean,
    reduction, frames, episodes.
    """
    from eval.open_loop import POOLED, REDUCTIONS, audit_sums
    from envs.shards import load_episode, read_meta

    reduction = reduction or POOLED
    if reduction not in REDUCTIONS:
        raise ValueError(f"unknown reduction {reduction!r}; use one of {REDUCTIONS}")
    per_sim: dict[str, list[tuple[dict, int]]] = {}
    for path in sorted(Path(logs_dir, "episodes").glob("*__expert.npz")):
        meta = read_meta(path)  # the header only: a dataset root also holds the train / val shards
        if (scenarios is not None and meta.scenario not in scenarios) or (seeds is not None and meta.seed not in seeds):
            continue
        episode = load_episode(path)
        per_sim.setdefault(episode.meta.simulator, []).append((audit_sums(episode), int(episode.frames)))
    return reduce_audit(per_sim, reduction)


def reduce_audit(per_simulator: dict[str, list[tuple[dict, int]]], reduction: str | None = None) -> list[dict]:
    """{simulator: [(`eval.open_loop.audit_sums` of an episode, its frames), ...]} -> the audit rows."""
    from eval.metrics.open_loop import HorizonSums
    from eval.open_loop import POOLED

    reduction = reduction or POOLED
    out = []
    for simulator, rows in sorted(per_simulator.items()):
        frames = sum(f for _, f in rows)
        for convention, suffix in (("ours", ""), ("published", PUBLISHED_SUFFIX)):
            for metric in AUDIT_METRICS:
                base, horizon, conv, _ = split_metric(metric)
                sums = [s[convention][f"gt_{base}"] for s, _ in rows]
                pooled = float(_horizon_values(sum(sums, HorizonSums.empty()).means()[None, :], horizon, conv)[0])
                per_episode = [float(_horizon_values(h.means()[None, :], horizon, conv)[0]) for h in sums]
                mean = episode_mean([{"v": v} for v in per_episode], "v")
                out.append({"simulator": simulator, "metric": metric + suffix, "convention": convention,
                            "rate": pooled if reduction == POOLED else mean, "rate_pooled": pooled,
                            "rate_episode_mean": mean, "reduction": reduction, "frames": frames,
                            "episodes": len(rows)})
    return out


def _wide(console, width: int = 160):
    from rich.console import Console

    return Console(width=max(width, console.width))  # wide tables; do not squeeze them


def _cell(metric: str, v: float) -> str:
    return format_value(metric, v)


def print_open_loop_table(records: list[dict], console, reduction: str | None = None) -> None:
    """The open-loop table (ours), then ours beside the published code's conventions, then perception."""
    from rich.table import Table

    from eval.open_loop import POOLED

    reduction = reduction or POOLED
    wide = _wide(console)
    means = open_loop_means(records, reduction)
    table = Table(title=f"Open loop on the expert logs, {reduction} (L2 conventions named; rm = running_mean; "
                        "METRICS.md conventions)")
    table.add_column("policy")
    table.add_column("n", justify="right")
    for _, title in OPEN_LOOP_TABLE:
        table.add_column(title, justify="right")
    fallback = False
    for policy, m in means.items():
        mark = " \u2020" if m["reduction"] != reduction else ""
        fallback |= bool(mark)
        table.add_row(policy + mark, str(m["episodes"]), *[_cell(metric, m[metric]) for metric, _ in OPEN_LOOP_TABLE])
    wide.print(table)
    if fallback:
        wide.print("\u2020 mean of episode rates: records without open_loop_accum cannot be pooled")
    if means:
        print_conventions_table(records, console)
        print_perception_table(records, console)


def print_conventions_table(records: list[dict], console, rows: list[dict] | None = None) -> None:
    """Ours (METRICS.md) beside the published code's convention wherever the two differ."""
    from rich.table import Table

    wide = _wide(console)
    rows = convention_rows(records) if rows is None else rows
    shown = [r for r in rows if not r["same"] and not r.get("undefined")]
    same = sorted({r["metric"] for r in rows if r["same"]} - {r["metric"] for r in shown})
    table = Table(title="Open loop, ours (METRICS.md) beside the published code's conventions (ST-P3 / UniAD / VAD / "
                        "SparseDrive planning, ViP3D motion; choices in compare.json open_loop_choices), pooled over "
                        "frames; collision rates in %; interval: paired bootstrap over episodes, 95 %")
    for col in ("policy", "metric", "ours", "published code", "ours - published [95 % CI]", "differs"):
        table.add_column(col, justify="left" if col in ("policy", "metric") else "right")
    for r in shown:
        m = r["metric"]
        d = "-" if _isnan(r["difference"]) else (
            f"{_cell(m, r['difference'])} [{_cell(m, r['difference_lo'])}, {_cell(m, r['difference_hi'])}]")
        differs = "-" if _isnan(r["difference_lo"]) else ("yes" if r["differs"] else "no")  # no interval: 1 episode
        table.add_row(r["policy"], m, _cell(m, r["ours"]), _cell(m, r["published"]), d, differs)
    wide.print(table)
    if same:
        wide.print(f"the same under both conventions here: {', '.join(same)}")


def print_perception_table(records: list[dict], console) -> None:
    from rich.table import Table

    from eval.metrics.perception import NDS_NOTE

    wide = _wide(console, PERCEPTION_TABLE_WIDTH)
    pooled = perception_pooled(records)
    table = Table(title="Perception on the expert logs, pooled over each policy's episodes (detection: nuScenes, "
                        "tracking: nuScenes, map: MapTR; '-' = no perception output)")
    for col in ("policy", "episodes", "frames", *[t for _, t in PERCEPTION_TABLE]):
        table.add_column(col, justify="left" if col == "policy" else "right")
    for policy, m in pooled.items():
        cells = [format_value(c, m[c]) for c, _ in PERCEPTION_TABLE]
        table.add_row(policy, str(m["episodes"]), str(m["frames"]), *cells)
    wide.print(table)
    wide.print(f"* {NDS_NOTE}")


def pseudo_sim_means(records: list[dict]) -> dict[str, dict[str, float]]:
    """Per policy, the mean over its ok open-loop episodes of each PDMS column (an episode's own value is the
    mean over its scored frames), with the episodes and frames counted."""
    out: dict[str, dict[str, float]] = {}
    for policy, rows in _by_policy(records).items():
        scored = [r for r in rows if (r.get("pdms_frames") or 0) > 0]
        if not scored:
            continue
        out[policy] = {m: episode_mean(scored, m) for m, _ in PSEUDO_SIM_TABLE + EPDMS_TABLE}
        out[policy].update(episodes=len(scored), frames=int(sum(r["pdms_frames"] for r in scored)))
    return out


def print_pseudo_sim_table(records: list[dict], console) -> None:
    from rich.table import Table

    from eval.pseudo_sim import PLAN_HORIZON_S

    means = pseudo_sim_means(records)
    if not means:
        return
    titles = {
        PSEUDO_SIM_TABLE: "NAVSIM v1 PDM score",
        EPDMS_TABLE: "NAVSIM v2 extended PDM score (EPDMS, human filter on; 'no filter': without it; EC over "
                     "consecutive frames)",
    }
    for columns, name in titles.items():
        table = Table(title=f"Pseudo-simulation on the expert logs: {name} of each open-loop plan executed "
                            f"non-reactively over its {PLAN_HORIZON_S:g} s (NAVSIM: 4 s); means over episodes")
        for col in ("policy", "episodes", "frames", *(title for _, title in columns)):
            table.add_column(col, justify="left" if col == "policy" else "right")
        for policy, m in means.items():
            table.add_row(policy, str(m["episodes"]), str(m["frames"]), *[_cell(k, m[k]) for k, _ in columns])
        _wide(console).print(table)


def print_headline(best: list[dict], console) -> None:
    """Which tier predicts closed loop best here: the rows of `eval.correlation.best_predictors`."""
    from rich.table import Table

    if not best:
        return
    table = Table(title="Which tier predicts closed loop best here: the largest |Spearman rho| across (policy, "
                        "scenario) pairs, with its bootstrap 95 % interval, and the runner-up")
    for col in ("agents", "closed-loop metric", "n", "best predictor", "tier", "rho [95 % CI]", "runner-up",
                "runner-up rho", "clear lead"):
        table.add_column(col)
    for b in best:
        table.add_row(b["agents"], b["closed_metric"], str(b["n"]), b["best"], b["tier"],
                      f"{b['rho']:+.2f} [{b['rho_lo']:+.2f}, {b['rho_hi']:+.2f}]", str(b["runner_up"]),
                      "-" if _isnan(b["runner_up_rho"]) else f"{b['runner_up_rho']:+.2f}", "yes" if b["clear"] else "no")
    _wide(console).print(table)


def print_correlations(rows: list[dict], console) -> None:
    from rich.table import Table

    console = _wide(console)
    table = Table(title="Open loop and pseudo-simulation (pdms) vs closed loop: rank correlations, bootstrap 95 % "
                        "intervals (all pairs in compare.json)")
    for col in ("open-loop metric", "closed-loop metric", "level", "agents", "n", "Spearman rho [95 % CI]",
                "Kendall tau-b [95 % CI]"):
        table.add_column(col)

    def fmt(v, lo, hi) -> str:
        return "-" if v is None or math.isnan(v) else f"{v:+.2f} [{lo:+.2f}, {hi:+.2f}]"

    for r in rows:
        if (r["open_metric"], r["closed_metric"]) not in KEY_PAIRS or not r["n"]:
            continue
        table.add_row(r["open_metric"], r["closed_metric"], r["level"], r["agents"], str(r["n"]),
                      fmt(r["rho"], r["rho_lo"], r["rho_hi"]), fmt(r["tau"], r["tau_lo"], r["tau_hi"]))
    console.print(table)


def print_audit(audit: list[dict], console) -> None:
    from rich.table import Table

    from eval.open_loop import EPISODE_MEAN, POOLED

    console = _wide(console)
    reduction = audit[0].get("reduction", POOLED) if audit else POOLED
    table = Table(title="Ground-truth audit: the expert's own logged future under each collision metric (no GT mask); "
                        f"'collision rate' reduced as the policies' rates ({reduction}); __published = the published "
                        "code's convention")
    for col in ("simulator", "metric", "collision rate %", f"{POOLED} %", f"{EPISODE_MEAN} %", "frames", "episodes"):
        table.add_column(col)

    def pct(v) -> str:
        return "-" if _isnan(v) else f"{100 * v:.2f}"

    for a in audit:
        table.add_row(a["simulator"], a["metric"], pct(a["rate"]), pct(a.get("rate_pooled", math.nan)),
                      pct(a.get("rate_episode_mean", math.nan)), str(a["frames"]), str(a["episodes"]))
    console.print(table)
