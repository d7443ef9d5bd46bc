"""The report's figures (matplotlib, Agg, embedded as base64 PNG): open-vs-closed scatter, distributions."""

from __future__ import annotations

import base64
import io
import math
from typing import Any, Sequence

import numpy as np

from eval.correlation import paired_points, rank_correlation
from eval.report.markup import DASH, MODE_TITLES, _e, _fmt, _isnan, _num, _ok, _scale


DEFAULT_SCATTER_OPEN = ("l2_avg__running_mean", "l2_avg__per_step", "obj_box_col_avg__running_mean",
                        "sparse_col_avg__running_mean", "pdms", "epdms")


DEFAULT_SCATTER_CLOSED = ("episode_score", "collisions_at_fault", "progress")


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


def _seed_spread(spreads: list[dict], policies: Sequence[str], modes: Sequence[str],
                 metric: str = "episode_score") -> str | None:
    """Per scenario, each policy's mean over seeds with its 95 % t interval (one panel per agents mode);
    `spreads` are `eval.seed_variance.seed_spreads` rows."""
    rows = [r for r in spreads if r.get("metric") == metric and r.get("agents") in modes]
    if not any(r["seeds"] >= 2 for r in rows):
        return None  # one seed per scenario: no spread to draw
    scenarios = sorted({str(r["scenario"]) for r in rows})
    shown = [p for p in policies if any(str(r["policy"]) == p for r in rows)]
    colors = _colors(list(policies))
    panels = [m for m in modes if any(r["agents"] == m for r in rows)]
    width, height = 13.4, 2.9 * len(panels) + 1.3
    fig = _figure(width, height)
    axes = fig.subplots(len(panels), 1, squeeze=False, gridspec_kw={
        "left": 0.55 / width, "right": 1 - 0.15 / width, "top": 1 - 0.7 / height, "bottom": 1.0 / height,
        "hspace": 0.55}).ravel()
    step = 0.8 / max(1, len(shown))
    for ax, mode in zip(axes, panels):
        for pi, p in enumerate(shown):
            cell = {str(r["scenario"]): r for r in rows if r["agents"] == mode and str(r["policy"]) == p}
            xs = [si - 0.4 + step * (pi + 0.5) for si, sc in enumerate(scenarios) if sc in cell]
            means = [cell[sc]["mean"] for sc in scenarios if sc in cell]
            lo = [cell[sc]["ci_low"] for sc in scenarios if sc in cell]
            hi = [cell[sc]["ci_high"] for sc in scenarios if sc in cell]
            err = np.array([[m - (m if _isnan(a) else a) for m, a in zip(means, lo)],
                            [(m if _isnan(b) else b) - m for m, b in zip(means, hi)]])
            ax.errorbar(xs, means, yerr=err, fmt="o", ms=4, capsize=2.5, color=colors[p], label=_plain(p))
        ax.set_xticks(range(len(scenarios)))
        ax.set_xticklabels([_plain(sc) for sc in scenarios], fontsize=8, rotation=20, ha="right",
                           rotation_mode="anchor")
        ax.set_xlim(-0.6, len(scenarios) - 0.4)
        ax.set_title(_plain(f"{metric}: mean over seeds, 95 % t interval ({MODE_TITLES.get(mode, mode)})"),
                     fontsize=9.5)
        ax.tick_params(axis="y", labelsize=8)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=min(len(shown), 8), fontsize=9, frameon=False)
    return _png(fig)
