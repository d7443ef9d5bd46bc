"""Formatting and HTML helpers of the report: escaping, numbers, heat colours, the page shell and its CSS."""

from __future__ import annotations

import html
import math
from typing import Any, Iterable

import numpy as np

from eval.correlation import CLOSED_LOOP_MODES, OPEN_LOOP
from eval.metrics.catalogue import find_column
from eval.metrics.spec import format_number


MODE_TITLES = {"reactive": "reactive agents", "non-reactive": "non-reactive agents (log replay)",
               OPEN_LOOP: "open loop"}


DASH = "\u2014"


DAGGER = "\u2020"  # a value reduced as the mean of episode rates (records without open_loop_accum)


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
.scenes { display: flex; flex-wrap: wrap; gap: 12px; }
figure.scene { margin: 0; width: 384px; }
figure.scene img { width: 384px; height: 384px; image-rendering: pixelated; display: block; }
figure.scene figcaption { font-size: 12px; color: #444; margin-top: 4px; }
.empty { padding: 24px; margin: 20px 0; background: #fff7e0; border: 1px solid #e8d9a8; font-size: 15px; }
.muted { color: #8a939c; } .fail { color: #a4232c; font-weight: 600; }
th .sub, h3 .sub { font-weight: normal; color: #59636e; font-size: 11px; }
code { font-size: 12px; background: #f1f3f5; padding: 0 3px; border-radius: 3px; }
"""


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
    """Display factor and unit of a metric, as its catalogue column declares them (open-loop collision rates
    in %, as papers print them); an undeclared key has neither."""
    col = find_column(metric)
    return (col.display_factor, col.unit) if col is not None else (1.0, "")


def _fmt(value: Any, digits: int = 3, factor: float = 1.0) -> str:
    return format_number(value, digits, factor, DASH)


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


def _kv_table(items: dict) -> str:
    rows = "".join(f"<tr><td class='key'>{_e(k)}</td><td>{_meta_value(v)}</td></tr>" for k, v in items.items())
    return f"<table class='meta'>{rows}</table>"


def _p(value: Any) -> str:
    v = _num(value)
    if math.isnan(v):
        return DASH
    return "&lt;0.001" if v < 0.001 else f"{v:.3f}"


def _page(title: str, body: str) -> str:
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>{_e(title)}</title><style>{CSS}</style></head><body><main>{body}</main></body></html>\n")
