"""The report's tables: leaderboard, open-loop detail, conventions, perception, choices, per scenario, failures, audit, correlations."""

from __future__ import annotations

import math

from eval.compare import convention_rows, parse_accum, pooled_value
from eval.correlation import CLOSED_LOOP_MODES, OPEN_LOOP
from eval.metrics.catalogue import REPORT_PERCEPTION, column, format_value
from eval.report.markup import DAGGER, DASH, MODE_TITLES, _e, _fmt, _heat, _isnan, _kv_table, _mean, _meta_value, _metric_header, _num, _ok, _p, _scale, _short, _wrap


# Leaderboard columns: open loop (metric), closed loop per agents mode (metric, header, sub-header).
OPEN_COLUMNS = (
    "l2_avg__per_step", "l2_avg__running_mean", "obj_box_col_avg__running_mean", "sparse_col_avg__running_mean",
    "epa",
)


CLOSED_COLUMNS = tuple((key, column(key).title, sub) for key, sub in (  # (key, title, sub-header)
    ("episode_score", "mean"), ("collisions_at_fault", "coll. / ep"), ("progress", "vs expert"),
    ("route_completion", "completion"), ("driving_score", "score")))


# The open-loop detail tables, one per L2 / collision convention: (prefix, header) x horizons.
DETAIL_GROUPS = (("l2", "L2"), ("obj_col", "obj_col"), ("obj_box_col", "obj_box_col (Col.)"),
                 ("sparse_col", "sparse_col (GT-masked)"), ("sparse_col_unmasked", "sparse_col unmasked"))


MOTION_COLUMNS = ("min_ade_m", "min_fde_m", "miss_rate", "epa")


HORIZONS = ("1s", "2s", "3s", "avg")


CONVENTIONS = (("per_step", "UniAD: the error at exactly 1, 2, 3 s"),
               ("running_mean", "ST-P3 / VAD / SparseDrive: the mean over the waypoints up to 1, 2, 3 s"))


LEADERBOARD_PERCEPTION = tuple((key, column(key).title) for key in ("det_map", "map_mean_ap"))  # pooled per policy


PERCEPTION_DETAIL = tuple((c.key, c.header) for c in REPORT_PERCEPTION)


CHOICE_KEYS = ("open_loop_choices", "perception_choices")  # meta keys shown in their own section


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
        cells += [f"<td class='num'>{format_value(c, m.get(c), DASH)}</td>" for c, _ in PERCEPTION_DETAIL]
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (f"<p class='note'>* {_e(NDS_NOTE)}.</p><div class='scroll'><table><thead><tr>{head}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table></div>")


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
                       ("columns", "Column names"), ("pseudo_simulation", "Pseudo-simulation choices")):
        if isinstance(ol, dict) and ol.get(key):
            out.append(f"<h3>{_e(title)}</h3>{_kv_table(ol[key])}")
    out.append(f"<h3>Perception choices</h3>{_kv_table(pc) if isinstance(pc, dict) else _meta_value(pc)}")
    return "".join(out)


def _policy_mode_header(leading: str, policies: list[str], modes: list[str]) -> tuple[str, str]:
    """The two header rows of a table with a column per (policy, agents mode) after the `leading` cells."""
    short = {"reactive": "R", "non-reactive": "NR"}
    head1 = leading + "".join(f"<th colspan='{len(modes)}'>{_e(p)}</th>" for p in policies)
    head2 = "".join(f"<th class='grp-{_e(m)}' title='{_e(m)}'>{_e(short.get(m, m))}</th>"
                    for _ in policies for m in modes)
    return head1, head2


def _per_scenario(records: list[dict], policies: list[str], modes: list[str]) -> str:
    scen = {}
    for r in records:
        if r.get("agents") in modes:
            scen.setdefault(str(r.get("scenario")), str(r.get("family") or DASH))
    if not scen:
        return "<p class='note'>No closed-loop episodes.</p>"
    head1, head2 = _policy_mode_header("<th class='name' rowspan='2'>family</th>"
                                       "<th class='name' rowspan='2'>scenario</th>", policies, modes)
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


def _per_tag(records: list[dict], policies: list[str], modes: list[str]) -> str:
    """Mean episode score and at-fault collisions (summed) per scenario tag, policy and agents mode."""
    from eval.summary import record_tags

    tagged = [r for r in records if r.get("agents") in modes and record_tags(r)]
    tags = sorted({t for r in tagged for t in record_tags(r)})
    if not tags:
        return "<p class='note'>No tagged scenarios in this run.</p>"
    head1, head2 = _policy_mode_header("<th class='name' rowspan='2'>tag</th><th rowspan='2'>scenarios</th>",
                                       policies, modes)
    body = []
    for tag in tags:
        mine = [r for r in tagged if tag in record_tags(r)]
        cells = [f"<td class='name'><code>{_e(tag)}</code></td>",
                 f"<td class='name'>{_e(', '.join(sorted({str(r.get('scenario')) for r in mine})))}</td>"]
        for p in policies:
            for m in modes:
                okv = [r for r in mine if str(r.get("policy")) == p and r.get("agents") == m
                       and r.get("status", "ok") == "ok"]
                v = _mean(r.get("episode_score") for r in okv)
                faults = sum(int(r.get("collisions_at_fault") or 0) > 0 for r in okv)
                note = f" <span class='note' title='episodes with an at-fault collision'>({faults})</span>" if okv else ""
                cells.append(f"<td class='num'{_heat(v)}>{_fmt(v, 2)}{note}</td>")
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


def _seed_pairs(pairs: list[dict], modes: list[str]) -> str:
    """Every pair of policies, paired by seed (`eval.seed_variance.pair_stability` rows)."""
    shown = [r for r in pairs if r.get("agents") in modes]
    if not shown:
        return "<p class='note'>No pair of policies shares a (scenario, seed).</p>"
    head = ("<th>agents</th><th class='name'>metric</th><th class='name'>policy a</th><th class='name'>policy b</th>"
            "<th>seeds</th><th>mean a &minus; b</th><th>95 % interval</th><th>flip rate</th><th>separated</th>"
            "<th>seeds to separate</th>")
    rows = []
    for r in shown:
        lo, hi = _num(r.get("ci_low")), _num(r.get("ci_high"))
        ci = DASH if math.isnan(lo) else f"[{lo:+.3f}, {hi:+.3f}]"
        ties = f" <span class='muted'>({_e(r.get('ties'))} tied)</span>" if r.get("ties") else ""
        need = r.get("seeds_to_separate")
        rows.append(
            f"<tr><td>{_e(r.get('agents'))}</td><td class='name'><code>{_e(r.get('metric'))}</code></td>"
            f"<td class='name'>{_e(r.get('policy_a'))}</td><td class='name'>{_e(r.get('policy_b'))}</td>"
            f"<td class='num'>{_e(r.get('seeds'))}</td><td class='num'>{_num(r.get('mean_difference')):+.3f}</td>"
            f"<td class='num'>{ci}</td><td class='num'>{_fmt(r.get('flip_rate'), 2)}{ties}</td>"
            f"<td>{'yes' if r.get('separated') else 'no'}</td>"
            f"<td class='num'>{DASH if need is None else _e(need)}</td></tr>")
    return f"<div class='scroll'><table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table></div>"


def _pseudo_sim(means: dict[str, dict[str, float]], policies: list[str], columns=None) -> str:
    """Per policy, a pseudo-simulation score and its terms (`eval.compare.pseudo_sim_means`); `columns`:
    (key, title) pairs, default PDMS's (`eval.compare.PSEUDO_SIM_TABLE`)."""
    from eval.compare import PSEUDO_SIM_TABLE

    columns = PSEUDO_SIM_TABLE if columns is None else columns
    shown = [p for p in policies if p in means]
    if not shown:
        return "<p class='note'>No pseudo-simulated frames in this run (it needs open-loop episodes).</p>"
    head = "<th class='name'>policy</th><th>episodes</th><th>frames</th>" + "".join(
        f"<th>{_e(title)}</th>" for _, title in columns)
    rows = []
    for p in shown:
        m = means[p]
        cells = "".join(f"<td class='num'{_heat(m[k])}>{_fmt(m[k], 3)}</td>" for k, _ in columns)
        rows.append(f"<tr><td class='name'>{_e(p)}</td><td class='num'>{_e(m['episodes'])}</td>"
                    f"<td class='num'>{_e(m['frames'])}</td>{cells}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _headline(best: list[dict]) -> str:
    """`eval.correlation.best_predictors` rows as a table."""
    if not best:
        return "<p class='note'>No correlations to rank (no open-loop records paired with closed-loop records).</p>"
    head = ("<th>agents</th><th class='name'>closed-loop metric</th><th>n</th><th class='name'>best predictor</th>"
            "<th>tier</th><th>ρ [95 % CI]</th><th class='name'>runner-up</th><th>runner-up ρ</th><th>clear lead</th>")
    rows = "".join(
        f"<tr><td>{_e(b['agents'])}</td><td class='name'><code>{_e(b['closed_metric'])}</code></td>"
        f"<td class='num'>{_e(b['n'])}</td><td class='name'><code>{_e(b['best'])}</code></td><td>{_e(b['tier'])}</td>"
        f"<td class='num'>{b['rho']:+.2f} [{b['rho_lo']:+.2f}, {b['rho_hi']:+.2f}]</td>"
        f"<td class='name'><code>{_e(b['runner_up'])}</code></td><td class='num'>{_fmt(b['runner_up_rho'], 2)}</td>"
        f"<td>{'yes' if b['clear'] else 'no'}</td></tr>" for b in best)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>"
