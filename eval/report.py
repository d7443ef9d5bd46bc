"""One self-contained HTML report of a run: leaderboard, open-vs-closed scatter, distributions, audit.

``write_report(run_dir, records, correlations, audit, meta)`` writes ``run_dir/report.html``: inline
CSS, matplotlib figures (Agg) embedded as base64 PNG, no external URL, opens from disk. Every string
from the data is HTML-escaped; missing columns and NaN show as an em dash.

Records are the episode dicts of the results store (one per (policy, scenario, seed, agents));
``agents`` is "reactive" / "non-reactive" for closed loop and "open-loop" for the open-loop scoring
of the policy's plans on the expert's drive. ``correlations`` are rows of
``eval.correlation.correlation_table`` (None: computed here with its default metrics). ``audit`` is a
list of {simulator, metric, rate, frames}: the expert log's own collision rate under each open-loop
collision metric.

Open-loop rates are pooled over frames (every frame of a policy's episodes in one batch, from the
records' ``open_loop_accum``), as the audit is; records without it fall back to the mean of their
episode rates, marked with a dagger. Perception metrics are pooled per policy from the records'
``perception_accum``. Our metric conventions are shown beside the published code's, and every
choice (``open_loop_choices``, ``perception_choices`` of ``meta``, else the code's) is tabulated.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import io
import math
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from eval.compare import convention_rows, parse_accum, perception_pooled, pooled_value
from eval.correlation import CLOSED_LOOP_MODES, OPEN_LOOP, correlation_table, paired_points, rank_correlation

# Leaderboard columns: (metric, header, aggregation). Open loop first, then closed loop per agents mode.
# Leaderboard columns: open loop (metric), closed loop per agents mode (metric, header, sub-header).
OPEN_COLUMNS = (
    "l2_avg__per_step", "l2_avg__running_mean", "obj_box_col_avg__running_mean", "sparse_col_avg__running_mean",
    "epa",
)
CLOSED_COLUMNS = (
    ("episode_score", "score", "mean"), ("collisions_at_fault", "at-fault", "coll. / ep"),
    ("progress", "progress", "vs expert"), ("route_completion", "route", "completion"),
    ("driving_score", "driving", "score"),
)
# The open-loop detail tables, one per L2 / collision convention: (prefix, header) x horizons.
DETAIL_GROUPS = (("l2", "L2"), ("obj_col", "obj_col"), ("obj_box_col", "obj_box_col (Col.)"),
                 ("sparse_col", "sparse_col (GT-masked)"), ("sparse_col_unmasked", "sparse_col unmasked"))
MOTION_COLUMNS = ("min_ade_m", "min_fde_m", "miss_rate", "epa")
HORIZONS = ("1s", "2s", "3s", "avg")
CONVENTIONS = (("per_step", "UniAD: the error at exactly 1, 2, 3 s"),
               ("running_mean", "ST-P3 / VAD / SparseDrive: the mean over the waypoints up to 1, 2, 3 s"))
DEFAULT_SCATTER_OPEN = ("l2_avg__running_mean", "l2_avg__per_step", "obj_box_col_avg__running_mean",
                        "sparse_col_avg__running_mean")
DEFAULT_SCATTER_CLOSED = ("episode_score", "collisions_at_fault", "progress")
MODE_TITLES = {"reactive": "reactive agents", "non-reactive": "non-reactive agents (log replay)",
               OPEN_LOOP: "open loop"}
DASH = "\u2014"
DAGGER = "\u2020"  # a value reduced as the mean of episode rates (records without open_loop_accum)
LEADERBOARD_PERCEPTION = (("det_map", "det mAP"), ("map_mean_ap", "map AP"))  # pooled per policy
PERCEPTION_DETAIL = (
    ("det_map", "mAP"), ("det_nds", "NDS*"), ("det_mate_m", "mATE m"), ("det_mase", "mASE"),
    ("det_maoe_rad", "mAOE rad"), ("det_mave_mps", "mAVE m/s"), ("det_ap_vehicle", "AP vehicle"),
    ("det_ap_pedestrian", "AP pedestrian"), ("det_ap_cyclist", "AP cyclist"), ("det_ap_static", "AP static"),
    ("trk_amota", "AMOTA"), ("trk_amotp_m", "AMOTP m"), ("trk_id_switches", "IDS"), ("map_mean_ap", "map AP"),
    ("map_ap_divider", "divider"), ("map_ap_crossing", "crossing"), ("map_ap_boundary", "boundary"),
    ("map_ap_centerline", "centerline"), ("map_ap_0p5m", "AP 0.5 m"), ("map_ap_1p0m", "AP 1.0 m"),
    ("map_ap_1p5m", "AP 1.5 m"),
)
CHOICE_KEYS = ("open_loop_choices", "perception_choices")  # meta keys shown in their own section

CSS = """
body { font-family: -apple-system, "Segoe UI", "DejaVu Sans", Helvetica, Arial, sans-serif; color: #1d2329;
       margin: 0; background: #f6f7f9; font-size: 14px; }
main { max-width: 1360px; margin: 0 auto; padding: 18px 24px 60px; background: #fff; }
h1 { font-size: 24px; margin: 4px 0 4px; } h2 { font-size: 19px; margin: 34px 0 8px; border-bottom: 2px solid #dde2e8;
     padding-bottom: 4px; } h3 { font-size: 15px; margin: 18px 0 6px; }
p.note, .note { color: #59636e; font-size: 12.5px; margin: 4px 0 8px; max-width: 1100px; }
nav { font-size: 13px; margin: 6px 0 14px; } nav a { margin-right: 14px; color: #1f5fa8; text-decoration: none; }
table.board th { font-size: 12px; } table.board td.num { min-width: 44px; }
table { border-collapse: collapse; font-size: 12.5px; margin: 6px 0 10px; }
th, td { border: 1px solid #d5dae0; padding: 3px 7px; vertical-align: top; }
th { background: #eef1f5; font-weight: 600; text-align: center; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.name, th.name { text-align: left; white-space: nowrap; }
tr.fam td { background: #f3f5f8; font-weight: 600; }
th.grp-open { background: #e4ecf7; } th.grp-reactive { background: #e6f3e8; }
th.grp-non-reactive { background: #f6efe1; }
table.meta td.key { font-weight: 600; white-space: nowrap; background: #f7f8fa; }
table.meta td { max-width: 1100px; } table.meta table { margin: 0; } table.meta table td { font-size: 12px; }
.scroll { overflow-x: auto; max-width: 100%; }
img.fig { max-width: 100%; height: auto; display: block; margin: 6px 0 12px; border: 1px solid #e3e6ea; }
.empty { padding: 24px; margin: 20px 0; background: #fff7e0; border: 1px solid #e8d9a8; font-size: 15px; }
.muted { color: #8a939c; } .fail { color: #a4232c; font-weight: 600; }
th .sub, h3 .sub { font-weight: normal; color: #59636e; font-size: 11px; }
code { font-size: 12px; background: #f1f3f5; padding: 0 3px; border-radius: 3px; }
"""


# --------------------------------------------------------------------------------------------------
# small helpers


def _e(value: Any) -> str:
    return html.escape("" if value is None else str(value), quote=True)


def _num(value: Any) -> float:
    if value is None:
        return math.nan
    try:
        v = float(value)
    except (TypeError, ValueError):
        return math.nan
    return v


def _isnan(value: Any) -> bool:
    return math.isnan(_num(value))


def _scale(metric: str) -> tuple[float, str]:
    """Display factor and unit of a metric (open-loop collision rates in %, as papers print them)."""
    if "col_" in metric and not metric.startswith("collisions"):
        return 100.0, "%"
    if metric.startswith("l2_") or metric.endswith("_m"):
        return 1.0, "m"
    if metric.endswith("_s"):
        return 1.0, "s"
    return 1.0, ""


def _fmt(value: Any, digits: int = 3, factor: float = 1.0) -> str:
    v = _num(value)
    if math.isnan(v):
        return DASH
    if math.isinf(v):
        return "\u221e" if v > 0 else "-\u221e"
    return f"{v * factor:.{digits}f}"


def _mean(values: Iterable[Any]) -> float:
    vals = [v for v in (_num(x) for x in values) if not math.isnan(v)]
    return float(np.mean(vals)) if vals else math.nan


def _ok(records: Iterable[dict]) -> list[dict]:
    return [r for r in records if r.get("status", "ok") == "ok"]


def _policies(records: list[dict], meta: dict) -> list[str]:
    seen = [str(r.get("policy")) for r in records]
    order = [str(p) for p in (meta.get("policies") or []) if str(p) in seen]
    return list(dict.fromkeys(order + sorted(set(seen))))


def _modes(records: list[dict]) -> list[str]:
    present = {r.get("agents") for r in records}
    return [m for m in CLOSED_LOOP_MODES if m in present] + sorted(
        str(m) for m in present - set(CLOSED_LOOP_MODES) - {OPEN_LOOP} if m is not None)


def _colors(policies: Sequence[str]) -> dict[str, tuple]:
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if len(policies) <= 10 else "tab20"]
    return {p: cmap(i % cmap.N) for i, p in enumerate(policies)}


def _plain(text: Any) -> str:
    """Text for matplotlib: no mathtext."""
    return str(text).replace("$", r"\$")


def _figure(width_in: float, height_in: float):
    """A Figure on the Agg canvas, outside pyplot: no global backend switch, no figure registry."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _img(b64: str, alt: str) -> str:
    return f'<img class="fig" alt="{_e(alt)}" src="data:image/png;base64,{b64}">'


def _heat(value: float, lo: float = 0.0, hi: float = 1.0, cmap: str = "RdYlGn") -> str:
    """Inline background style for a value, or '' for NaN."""
    import matplotlib

    if math.isnan(value):
        return ""
    t = min(1.0, max(0.0, (value - lo) / (hi - lo))) if hi > lo else 0.5
    r, g, b, _ = matplotlib.colormaps[cmap](0.1 + 0.8 * t)
    # lighten for legibility
    r, g, b = (0.45 * c + 0.55 for c in (r, g, b))
    return f' style="background:#{int(r * 255):02x}{int(g * 255):02x}{int(b * 255):02x}"'


def _metric_header(metric: str) -> str:
    _, unit = _scale(metric)
    return f"<code>{_e(metric)}</code>" + (f" <span class='muted'>({_e(unit)})</span>" if unit else "")


# --------------------------------------------------------------------------------------------------
# sections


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


def _meta_value(value: Any, depth: int = 0) -> str:
    if isinstance(value, dict) and value and depth < 3:
        inner = "".join(f"<tr><td class='key'>{_e(k)}</td><td>{_meta_value(v, depth + 1)}</td></tr>"
                        for k, v in value.items())
        return f"<table>{inner}</table>"
    if isinstance(value, (list, tuple)):
        return _e(", ".join(str(v) for v in value)) if value else DASH
    if isinstance(value, float):
        return _e(_fmt(value, 3))
    return _e(value) if value not in (None, "") else DASH


def _short(metric: str) -> tuple[str, str]:
    """(header, sub-header) of an open-loop metric: 'l2_avg__per_step' -> ('L2 avg', 'per_step, m')."""
    base, _, conv = metric.partition("__")
    _, unit = _scale(metric)
    names = {"min_ade_m": "minADE", "min_fde_m": "minFDE", "miss_rate": "miss rate", "epa": "EPA"}
    if base in names:
        return names[base], unit
    head = base.replace("l2_", "L2 ").replace("_avg", " avg").replace("_1s", " 1s").replace("_2s", " 2s") \
        .replace("_3s", " 3s")
    return head, " ".join(x for x in (conv, f"({unit})" if unit else "") if x)


def _wrap(text: str) -> str:
    """Escaped text that may break after underscores and at spaces (narrow table headers)."""
    return _e(text).replace("_", "_<wbr>")


def _ol_fmt(metric: str, value: float) -> str:
    factor, unit = _scale(metric)
    return _fmt(value, 2 if unit in ("m", "%") else 3, factor)


def _ol_value(rows: list[dict], metric: str) -> tuple[float, bool]:
    """(value, pooled): pooled over frames when every record has its open_loop_accum (as `eval.compare`),
    else the mean of episode rates."""
    if rows and all(parse_accum(r) is not None for r in rows):
        return pooled_value(rows, metric), True
    return _mean(r.get(metric) for r in rows), False


def _ol_cell(rows: list[dict], metric: str) -> str:
    v, pooled = _ol_value(rows, metric)
    mark = "" if pooled or math.isnan(v) else f"<span class='muted' title='mean of episode rates'>{DAGGER}</span>"
    return f"<td class='num'>{_ol_fmt(metric, v)}{mark}</td>"


def _leaderboard(records: list[dict], policies: list[str], modes: list[str], perception: dict) -> str:
    ok = _ok(records)
    open_cols = list(OPEN_COLUMNS)
    head1 = ["<th class='name' rowspan='2'>policy</th>",
             f"<th class='grp-open' colspan='{len(open_cols) + 1 + len(LEADERBOARD_PERCEPTION)}'>open loop: the "
             "expert drives, the policy plans</th>"]
    head2 = ["<th class='grp-open'>ep.</th>"] + [
        f"<th class='grp-open' title='{_e(c)}'>{_wrap(_short(c)[0])}<br>"
        f"<span class='sub'>{_wrap(_short(c)[1])}</span></th>"
        for c in open_cols] + [
        f"<th class='grp-open' title='{_e(c)}'>{_e(t)}<br><span class='sub'>pooled</span></th>"
        for c, t in LEADERBOARD_PERCEPTION]
    for m in modes:
        head1.append(f"<th class='grp-{_e(m)}' colspan='{len(CLOSED_COLUMNS) + 1}'>closed loop, "
                     f"{_e(MODE_TITLES.get(m, m))}</th>")
        head2.append(f"<th class='grp-{_e(m)}'>ep.<br><span class='sub'>(failed)</span></th>")
        head2 += [f"<th class='grp-{_e(m)}' title='{_e(c)}'>{_e(t)}<br><span class='sub'>{_e(sub)}</span></th>"
                  for c, t, sub in CLOSED_COLUMNS]

    body = []
    for p in _ranked(ok, policies, modes):
        mine = [r for r in records if str(r.get("policy")) == p]
        olr = [r for r in _ok(mine) if r.get("agents") == OPEN_LOOP]
        cells = [f"<td class='name'>{_e(p)}</td>", f"<td class='num'>{len(olr) or DASH}</td>"]
        cells += [_ol_cell(olr, c) for c in open_cols]
        cells += [f"<td class='num'>{_fmt(perception.get(p, {}).get(c))}</td>" for c, _ in LEADERBOARD_PERCEPTION]
        for m in modes:
            allm = [r for r in mine if r.get("agents") == m]
            okm = [r for r in allm if r.get("status", "ok") == "ok"]
            nfail = len(allm) - len(okm)
            fail = f" <span class='fail'>({nfail})</span>" if nfail else ""
            cells.append(f"<td class='num'>{len(okm)}{fail}</td>" if allm else f"<td class='num'>{DASH}</td>")
            for c, _, _ in CLOSED_COLUMNS:
                v = _mean(r.get(c) for r in okm)
                style = _heat(v) if c == "episode_score" else ""
                cells.append(f"<td class='num'{style}>{_fmt(v)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (f"<div class='scroll'><table class='board'><thead><tr>{''.join(head1)}</tr>"
            f"<tr>{''.join(head2)}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table></div>")


def _ranked(ok: list[dict], policies: list[str], modes: list[str]) -> list[str]:
    """Policies by descending mean episode score in the first closed-loop mode (no score last)."""
    def key(p: str) -> float:
        v = _mean(r.get("episode_score") for r in ok if str(r.get("policy")) == p and modes
                  and r.get("agents") == modes[0])
        return -v if not math.isnan(v) else math.inf

    return sorted(policies, key=key)


def _open_detail(records: list[dict], policies: list[str], modes: list[str]) -> str:
    ok = _ok(records)
    olr = [r for r in ok if r.get("agents") == OPEN_LOOP]
    if not olr:
        return "<p class='note'>No open-loop records in this run.</p>"
    out = []
    order = _ranked(ok, policies, modes)
    last = CONVENTIONS[-1][0]
    for conv, what in CONVENTIONS:
        head1 = "<th class='name' rowspan='2'>policy</th><th rowspan='2'>frames</th>" + "".join(
            f"<th class='grp-open' colspan='{len(HORIZONS)}'>{_e(title)} "
            f"<span class='sub'>({'m' if prefix == 'l2' else '%'})</span></th>" for prefix, title in DETAIL_GROUPS)
        head2 = "".join(f"<th class='grp-open'>{h}</th>" for _ in DETAIL_GROUPS for h in HORIZONS)
        if conv == last:
            head1 += f"<th colspan='{len(MOTION_COLUMNS)}'>motion prediction</th>"
            head2 += "".join(f"<th title='{_e(c)}'>{_e(_short(c)[0])}<br><span class='sub'>{_e(_short(c)[1])}"
                             f"</span></th>" for c in MOTION_COLUMNS)
        rows = []
        for p in order:
            mine = [r for r in olr if str(r.get("policy")) == p]
            if not mine:
                continue
            frames = sum(v for v in (_num(r.get("frames")) for r in mine) if not math.isnan(v))
            cells = [f"<td class='name'>{_e(p)}</td><td class='num'>{int(frames) if frames else DASH}</td>"]
            for prefix, _ in DETAIL_GROUPS:
                for h in HORIZONS:
                    name = f"{prefix}_{h}__{conv}"
                    cells.append(_ol_cell(mine, name))
            if conv == last:
                cells += [_ol_cell(mine, c) for c in MOTION_COLUMNS]
            rows.append("<tr>" + "".join(cells) + "</tr>")
        out.append(f"<h3>convention <code>{_e(conv)}</code> <span class='sub'>({_e(what)})</span></h3>"
                   f"<div class='scroll'><table><thead><tr>{head1}</tr><tr>{head2}</tr></thead>"
                   f"<tbody>{''.join(rows)}</tbody></table></div>")
    return "".join(out)


def _conventions(records: list[dict]) -> str:
    rows = convention_rows(records)
    if not rows:
        return "<p class='note'>No open-loop records in this run.</p>"
    shown = [r for r in rows if not r["same"] and not r.get("undefined")]
    same = sorted({r["metric"] for r in rows if r["same"]} - {r["metric"] for r in shown})
    note = ("<p class='note'>The same under both conventions here: " + ", ".join(f"<code>{_e(m)}</code>" for m in same)
            + ".</p>") if same else ""
    if not shown:
        return note or "<p class='note'>No metric differs between the conventions (or none has values).</p>"
    body = []
    for r in shown:
        m = r["metric"]
        differs = DASH if _isnan(r["difference_lo"]) else ("yes" if r["differs"] else "no")  # no interval: 1 episode
        d = DASH if _isnan(r["difference"]) else (
            f"{_ol_fmt(m, r['difference'])} <span class='muted'>[{_ol_fmt(m, r['difference_lo'])}, "
            f"{_ol_fmt(m, r['difference_hi'])}]</span>")
        body.append(f"<tr><td class='name'>{_e(r['policy'])}</td><td class='name'>{_metric_header(m)}</td>"
                    f"<td class='num'>{_ol_fmt(m, r['ours'])}</td><td class='num'>{_ol_fmt(m, r['published'])}</td>"
                    f"<td class='num'>{d}</td><td>{differs}</td>"
                    f"<td class='num'>{_ol_fmt(m, r['ours_episode_mean'])}</td>"
                    f"<td class='num'>{_ol_fmt(m, r['published_episode_mean'])}</td></tr>")
    head = ("<tr><th class='name' rowspan='2'>policy</th><th class='name' rowspan='2'>metric</th>"
            "<th colspan='4'>pooled over frames</th><th colspan='2'>mean of episode rates</th></tr>"
            "<tr><th>ours (METRICS.md)</th><th>published code</th><th>ours &minus; published [95 % CI]</th>"
            "<th>differs</th><th>ours</th><th>published</th></tr>")
    return (note + f"<div class='scroll'><table><thead>{head}</thead><tbody>{''.join(body)}</tbody></table></div>")


def _perception(perception: dict, policies: list[str]) -> str:
    from eval.metrics.perception import NDS_NOTE

    order = [p for p in policies if p in perception] + [p for p in perception if p not in policies]
    if not any(perception[p].get("frames") for p in order):
        return ("<p class='note'>No perception output in this run: only policies that return "
                "<code>extras['perception']</code> (SparseAD) are scored; the baselines have none.</p>")
    head = "<th class='name'>policy</th><th>episodes</th><th>frames</th>" + "".join(
        f"<th title='{_e(c)}'>{_e(t)}</th>" for c, t in PERCEPTION_DETAIL)
    body = []
    for p in order:
        m = perception[p]
        cells = [f"<td class='name'>{_e(p)}</td><td class='num'>{_e(m.get('episodes', 0))}</td>"
                 f"<td class='num'>{_e(m.get('frames', 0))}</td>"]
        cells += [f"<td class='num'>{_fmt(m.get(c), 0 if c == 'trk_id_switches' else 3)}</td>"
                  for c, _ in PERCEPTION_DETAIL]
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (f"<p class='note'>* {_e(NDS_NOTE)}.</p><div class='scroll'><table><thead><tr>{head}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table></div>")


def _kv_table(items: dict) -> str:
    rows = "".join(f"<tr><td class='key'>{_e(k)}</td><td>{_meta_value(v)}</td></tr>" for k, v in items.items())
    return f"<table class='meta'>{rows}</table>"


def _choices(meta: dict) -> str:
    from eval.metrics.perception import PERCEPTION_CHOICES
    from eval.open_loop import OPEN_LOOP_CHOICES

    recorded = all(k in meta for k in CHOICE_KEYS)
    ol = meta.get("open_loop_choices") or OPEN_LOOP_CHOICES
    pc = meta.get("perception_choices") or PERCEPTION_CHOICES
    out = [] if recorded else ["<p class='note'>This run's summary records no choices; shown are the current "
                               "code's.</p>"]
    conventions = ol.get("conventions", {}) if isinstance(ol, dict) else {}
    if conventions:
        rows = []
        for name, c in conventions.items():
            alts = c.get("alternatives", {}) if isinstance(c, dict) else {}
            code = c.get("published_code", []) if isinstance(c, dict) else []
            rows.append(
                f"<tr><td class='name'><code>{_e(name)}</code></td><td>{_e(c.get('ours'))}</td>"
                f"<td>{_e(c.get('published'))}</td><td>{_meta_value(c.get('metrics', []))}</td>"
                f"<td>{_e('; '.join(code) if isinstance(code, list) else code)}</td>"
                f"<td>{'<br>'.join(f'<code>{_e(k)}</code>: {_e(v)}' for k, v in alts.items())}</td></tr>")
        out.append("<h3>Open-loop metric conventions</h3><p class='note'>Ours (METRICS.md) is the default in every "
                   "column; the published code's variant is the column of the same name with the suffix "
                   "<code>__published</code> (all of its choices at once). The published definitions are as we "
                   "understand that code.</p>"
                   "<div class='scroll'><table><thead><tr><th class='name'>choice</th><th>ours (default)</th>"
                   "<th>published code</th><th>metrics</th><th>published code: file, function</th>"
                   f"<th>alternatives</th></tr></thead><tbody>{''.join(rows)}</tbody></table></div>")
    for key, title in (("reduction", "Reduction over episodes"), ("harness", "Open-loop harness choices"),
                       ("columns", "Column names")):
        if isinstance(ol, dict) and ol.get(key):
            out.append(f"<h3>{_e(title)}</h3>{_kv_table(ol[key])}")
    out.append(f"<h3>Perception choices</h3>{_kv_table(pc) if isinstance(pc, dict) else _meta_value(pc)}")
    return "".join(out)


def _lookup(correlations: list[dict], open_metric: str, closed_metric: str, level: str, mode: str) -> dict | None:
    for row in correlations:
        if (row.get("open_metric"), row.get("closed_metric"), row.get("level"), row.get("agents")) == (
                open_metric, closed_metric, level, mode):
            return row
    return None


def _ci_text(row: dict | None, sym: str, key: str) -> str:
    if row is None or _isnan(row.get(key)):
        return f"{sym} {DASH}"
    return f"{sym}={_num(row[key]):+.2f} [{_fmt(row.get(key + '_lo'), 2)}, {_fmt(row.get(key + '_hi'), 2)}]"


def _scatter(records: list[dict], correlations: list[dict], policies: list[str], mode: str,
             open_metrics: Sequence[str], closed_metrics: Sequence[str]) -> str | None:
    from matplotlib.lines import Line2D

    colors = _colors(policies)
    nr, nc = len(open_metrics), len(closed_metrics)
    # Fixed margins in inches (no tight_layout: it draws the figure twice, seconds for a 4 x 3 grid).
    row_h, col_w, top_in, bottom_in, left_in, right_in = 3.1, 4.3, 0.75, 0.55, 0.65, 0.15
    width, height = col_w * nc, row_h * nr + top_in - 0.35
    fig = _figure(width, height)
    axes = fig.subplots(nr, nc, squeeze=False, gridspec_kw={
        "left": left_in / width, "right": 1 - right_in / width, "top": 1 - top_in / height,
        "bottom": bottom_in / height, "hspace": 0.42, "wspace": 0.27})
    any_points = False
    for i, om in enumerate(open_metrics):
        fo, unit_o = _scale(om)
        for j, cm in enumerate(closed_metrics):
            ax = axes[i][j]
            pts = [(k, x, y) for k, x, y in paired_points(records, om, cm, "policy_scenario", mode)
                   if not (math.isnan(x) or math.isnan(y))]
            row = _lookup(correlations, om, cm, "policy_scenario", mode)
            if row is None and len(pts) >= 3:
                res = rank_correlation([p[1] for p in pts], [p[2] for p in pts], n_boot=1000)
                row = {"rho": res.spearman_rho, "rho_lo": res.spearman_ci[0], "rho_hi": res.spearman_ci[1],
                       "tau": res.kendall_tau, "tau_lo": res.kendall_ci[0], "tau_hi": res.kendall_ci[1],
                       "n": res.n}
            for p in policies:
                mine = [(x, y) for k, x, y in pts if str(k[0]) == p]
                if mine:
                    any_points = True
                    xs, ys = zip(*mine)
                    ax.scatter(np.array(xs) * fo, ys, s=22, color=colors[p], alpha=0.85, edgecolors="white",
                               linewidths=0.5)
            n = len(pts)
            ax.set_title(f"{_ci_text(row, 'ρ', 'rho')}\n{_ci_text(row, 'τ', 'tau')}   n={n}", fontsize=8.5)
            ax.set_xlabel(_plain(om + (f" ({unit_o})" if unit_o else "")), fontsize=8.5)
            ax.set_ylabel(_plain(cm), fontsize=8.5)
            ax.tick_params(labelsize=7.5)
            ax.grid(alpha=0.3)
            if not pts:
                ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes, color="#888")
    if not any_points:
        return None
    handles = [Line2D([], [], marker="o", ls="", color=colors[p], label=_plain(p)) for p in policies]
    fig.legend(handles=handles, loc="upper center", ncol=min(len(policies), 8), fontsize=9, frameon=False,
               bbox_to_anchor=(0.5, 1.0))
    return _png(fig)


def _distributions(records: list[dict], policies: list[str], modes: list[str]) -> str | None:
    from matplotlib.patches import Rectangle

    ok = [r for r in _ok(records) if r.get("agents") in modes]
    if not ok:
        return None
    families = sorted({str(r.get("family") or DASH) for r in ok})
    colors = _colors(policies)
    metrics = (("episode_score", "episode score"), ("collisions_at_fault", "at-fault collisions per episode"))
    k = max(1, len(policies))
    need_w = 1.0 + 0.25 * len(families) * k  # inches for readable boxes
    side_by_side = len(modes) > 1 and need_w * len(modes) <= 13.4  # modes side by side when they fit
    panel_w = 13.4 / len(modes) if side_by_side else 13.4
    panels = [(mode, m) for m in metrics for mode in modes] if side_by_side else \
        [(mode, m) for mode in modes for m in metrics]
    ncols = len(modes) if side_by_side else 1
    nrows = math.ceil(len(panels) / ncols)
    longest = max(len(f) for f in families)
    rotate = panel_w / len(families) < 0.085 * longest + 0.3  # inches per family vs the label's width
    bottom = 0.95 if rotate else 0.5
    width, height = panel_w * ncols, (2.5 + bottom) * nrows + 0.75
    fig = _figure(width, height)
    axes = fig.subplots(nrows, ncols, squeeze=False, gridspec_kw={
        "left": 0.55 / width, "right": 1 - 0.15 / width, "top": 1 - 0.75 / height, "bottom": bottom / height,
        "hspace": (bottom + 0.45) / 2.5, "wspace": 0.1})
    axes = axes.ravel()
    box_w = 0.8 / k
    for ax, (mode, (metric, label)) in zip(axes, panels):
        for pi, p in enumerate(policies):
            data, pos = [], []
            for fi, fam in enumerate(families):
                vals = [_num(r.get(metric)) for r in ok if str(r.get("policy")) == p and r.get("agents") == mode
                        and str(r.get("family") or DASH) == fam]
                vals = [v for v in vals if not math.isnan(v)]
                if vals:
                    data.append(vals)
                    pos.append(fi - 0.4 + box_w * (pi + 0.5))
            if data:
                bp = ax.boxplot(data, positions=pos, widths=box_w * 0.85, patch_artist=True, showmeans=True,
                                manage_ticks=False, flierprops={"markersize": 3},
                                meanprops={"marker": "D", "markersize": 3.5, "markerfacecolor": "black",
                                           "markeredgecolor": "black"},
                                medianprops={"color": "black", "linewidth": 1})
                for patch in bp["boxes"]:
                    patch.set_facecolor(colors[p])
                    patch.set_alpha(0.75)
        ax.set_xticks(range(len(families)))
        ax.set_xticklabels([_plain(f) for f in families], fontsize=8.5, rotation=25 if rotate else 0,
                           ha="right" if rotate else "center", rotation_mode="anchor")
        ax.set_xlim(-0.6, len(families) - 0.4)
        ax.set_title(_plain(f"{label}: {MODE_TITLES.get(mode, mode)}"), fontsize=9.5)
        ax.tick_params(axis="y", labelsize=8)
        ax.grid(axis="y", alpha=0.3)
        if metric == "episode_score":
            ax.set_ylim(-0.05, 1.05)
    handles = [Rectangle((0, 0), 1, 1, color=colors[p], alpha=0.75, label=_plain(p)) for p in policies]
    fig.legend(handles=handles, loc="upper center", ncol=min(len(policies), 8), fontsize=9, frameon=False)
    return _png(fig)


def _per_scenario(records: list[dict], policies: list[str], modes: list[str]) -> str:
    scen = {}
    for r in records:
        if r.get("agents") in modes:
            scen.setdefault(str(r.get("scenario")), str(r.get("family") or DASH))
    if not scen:
        return "<p class='note'>No closed-loop episodes.</p>"
    head1 = "<th class='name' rowspan='2'>family</th><th class='name' rowspan='2'>scenario</th>" + "".join(
        f"<th colspan='{len(modes)}'>{_e(p)}</th>" for p in policies)
    short = {"reactive": "R", "non-reactive": "NR"}
    head2 = "".join(f"<th class='grp-{_e(m)}' title='{_e(m)}'>{_e(short.get(m, m))}</th>"
                    for _ in policies for m in modes)
    body = []
    for scenario, family in sorted(scen.items(), key=lambda kv: (kv[1], kv[0])):
        cells = [f"<td class='name'>{_e(family)}</td><td class='name'>{_e(scenario)}</td>"]
        for p in policies:
            for m in modes:
                sel = [r for r in records if str(r.get("policy")) == p and r.get("agents") == m
                       and str(r.get("scenario")) == scenario]
                okv = [r for r in sel if r.get("status", "ok") == "ok"]
                v = _mean(r.get("episode_score") for r in okv)
                nfail = len(sel) - len(okv)
                fail = f"<span class='fail' title='failed episodes'> ✗{nfail}</span>" if nfail else ""
                cells.append(f"<td class='num'{_heat(v)}>{_fmt(v, 2)}{fail}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (f"<div class='scroll'><table><thead><tr>{head1}</tr><tr>{head2}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table></div>")


def _failures(records: list[dict], limit: int = 200) -> str:
    failed = [r for r in records if r.get("status", "ok") != "ok"]
    if not failed:
        return ""
    rows = "".join(
        f"<tr><td class='name'>{_e(r.get('policy'))}</td><td class='name'>{_e(r.get('scenario'))}</td>"
        f"<td class='num'>{_e(r.get('seed'))}</td><td>{_e(r.get('agents'))}</td><td>{_e(r.get('error'))}</td></tr>"
        for r in failed[:limit])
    more = f"<p class='note'>... and {len(failed) - limit} more.</p>" if len(failed) > limit else ""
    return (f"<h3>Failed episodes ({len(failed)})</h3><table><thead><tr><th class='name'>policy</th>"
            f"<th class='name'>scenario</th><th>seed</th><th>agents</th><th class='name'>error</th></tr></thead>"
            f"<tbody>{rows}</tbody></table>{more}")


def _audit(audit: list[dict] | None) -> str:
    if not audit:
        return "<p class='note'>No ground-truth audit in this run.</p>"
    sims = list(dict.fromkeys(str(a.get("simulator", DASH)) for a in audit))
    metrics = list(dict.fromkeys(str(a.get("metric", DASH)) for a in audit))
    cell = {(str(a.get("simulator", DASH)), str(a.get("metric", DASH))): a for a in audit}
    head = "<th class='name'>simulator</th>" + "".join(f"<th>{_metric_header(m)}</th>" for m in metrics)
    rows = []
    for s in sims:
        cells = [f"<td class='name'>{_e(s)}</td>"]
        for m in metrics:
            a = cell.get((s, m))
            if a is None:
                cells.append(f"<td class='num'>{DASH}</td>")
                continue
            frames = a.get("frames")
            ftxt = f" <span class='muted'>of {_e(int(_num(frames)))} frames</span>" if not _isnan(frames) else ""
            rate = _fmt(a.get("rate"), 2, 100.0)
            rate += " %" if rate != DASH else ""
            cells.append(f"<td class='num'>{rate}{ftxt}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _corr_table(correlations: list[dict]) -> str:
    if not correlations:
        return "<p class='note'>No correlations (no open-loop records paired with closed-loop records).</p>"
    empty = [r for r in correlations if not r.get("n")]
    shown = [r for r in correlations if r.get("n")]
    note = ""
    if empty:
        no_open = sorted({str(r.get("open_metric")) for r in empty})
        note = ("<p class='note'>Not shown, no paired values: " + ", ".join(f"<code>{_e(m)}</code>" for m in no_open)
                + f" ({len(empty)} rows).</p>")
    if not shown:
        return note or "<p class='note'>No correlations.</p>"
    head = ("<th class='name'>open-loop metric</th><th class='name'>closed-loop metric</th><th>n</th>"
            "<th>Spearman ρ [95 % CI]</th><th>p</th><th>Kendall τ-b [95 % CI]</th><th>p</th><th>note</th>")
    groups: dict[tuple, list[dict]] = {}
    for r in shown:  # keep the table's order inside a group
        groups.setdefault((str(r.get("level")), str(r.get("agents"))), []).append(r)
    level_order = {"policy": 0, "policy_scenario": 1}
    mode_order = {m: i for i, m in enumerate(CLOSED_LOOP_MODES)}
    level_text = {"policy": "one point per policy (mean over its episodes)",
                  "policy_scenario": "one point per (policy, scenario) (mean over seeds)"}

    def ci(r: dict, key: str) -> str:
        v = _num(r.get(key))
        if math.isnan(v):
            return DASH
        return f"{v:+.2f} <span class='muted'>[{_fmt(r.get(key + '_lo'), 2)}, {_fmt(r.get(key + '_hi'), 2)}]</span>"

    rows = []
    for (level, mode) in sorted(groups, key=lambda k: (level_order.get(k[0], 9), mode_order.get(k[1], 9), k)):
        rows.append(f"<tr class='fam'><td colspan='8'>level <code>{_e(level)}</code>: {_e(level_text.get(level, ''))}"
                    f"; closed loop with {_e(MODE_TITLES.get(mode, mode))}</td></tr>")
        for r in groups[(level, mode)]:
            rho, tau = _num(r.get("rho")), _num(r.get("tau"))
            rows.append(
                f"<tr><td class='name'>{_e(r.get('open_metric'))}</td>"
                f"<td class='name'>{_e(r.get('closed_metric'))}</td>"
                f"<td class='num'>{_e(r.get('n', DASH))}</td>"
                f"<td class='num'{_heat(rho, -1, 1, 'RdBu')}>{ci(r, 'rho')}</td>"
                f"<td class='num'>{_p(r.get('rho_p'))}</td>"
                f"<td class='num'{_heat(tau, -1, 1, 'RdBu')}>{ci(r, 'tau')}</td>"
                f"<td class='num'>{_p(r.get('tau_p'))}</td>"
                f"<td class='note'>{_e(r.get('reason') or '')}</td></tr>")
    return (note + f"<div class='scroll'><table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody>"
            "</table></div>")


def _p(value: Any) -> str:
    v = _num(value)
    if math.isnan(v):
        return DASH
    return "&lt;0.001" if v < 0.001 else f"{v:.3f}"


# --------------------------------------------------------------------------------------------------


def render_report(run_dir: str | Path, records: Sequence[dict], correlations: Sequence[dict] | None = None,
                  audit: Sequence[dict] | None = None, meta: dict | None = None,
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
           ("perception", "Perception"), ("scatter", "Open vs closed"),
           ("families", "Per family"), ("scenarios", "Per scenario"), ("audit", "Ground-truth audit"),
           ("correlations", "Correlation table"), ("choices", "Metric choices")]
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
    parts.append(_failures(records))

    parts.append("<h2 id='audit'>Ground-truth audit</h2><p class='note'>The expert's logged trajectory scored as if "
                 "it were a plan: how often each open-loop collision metric calls the log itself a collision. "
                 "On nuScenes the occupancy metric gives about 10.3 % and the sparse metric 0.58 % (SparseAD "
                 "appendix); this much of a policy's collision rate is metric artefact. Reduced as the policies' "
                 "rates (pooled over frames); <code>__published</code>: the published code's convention.</p>")
    parts.append(_audit(list(audit or [])))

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


def _page(title: str, body: str) -> str:
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>{_e(title)}</title><style>{CSS}</style></head><body><main>{body}</main></body></html>\n")


def write_report(run_dir: str | Path, records: Sequence[dict], correlations: Sequence[dict] | None = None,
                 audit: Sequence[dict] | None = None, meta: dict | None = None, **options) -> Path:
    """Write ``run_dir/report.html`` (one self-contained file) and return its path.

    ``correlations``: rows of ``eval.correlation.correlation_table`` (None: computed with its default
    metrics); ``audit``: [{simulator, metric, rate, frames}]; ``meta``: free-form, its items are shown in
    the header (suite, seeds, policies, metric_choices, ...). ``options``: ``scatter_open`` /
    ``scatter_closed``, the metric lists of the scatter grid. An empty ``records`` writes a report that
    says so.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "report.html"
    text = render_report(run_dir, records, correlations, audit, meta, **options)
    tmp = path.with_suffix(".html.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path
