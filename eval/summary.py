"""Aggregates of episode records: per policy, per (policy, family), per (policy, scenario tag), and the
printed table."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from eval.metrics.catalogue import SUMMARY_TABLE, aggregated
from eval.store import atomic_write_text

# Closed-loop columns by their declared aggregation (eval.metrics.catalogue).
MEAN_METRICS = aggregated("mean")
SUM_METRICS = aggregated("sum")


def _aggregate(records: list[dict]) -> dict:
    ok = [r for r in records if r["status"] == "ok"]
    out = {"episodes": len(records), "failed": len(records) - len(ok)}
    for name in MEAN_METRICS:
        values = [r[name] for r in ok if r.get(name) is not None and not _isnan(r[name])]
        out[name] = float(np.mean(values)) if values else math.nan
    for name in SUM_METRICS:
        out[name] = float(sum(r.get(name) or 0.0 for r in ok))
    out["episodes_with_at_fault_collision"] = int(sum((r.get("collisions_at_fault") or 0) > 0 for r in ok))
    return out


def _isnan(x) -> bool:
    return isinstance(x, float) and math.isnan(x)


def record_tags(record: dict) -> list[str]:
    """A record's scenario tags (stored comma-joined; records from before tags have none)."""
    return [t for t in (record.get("tags") or "").split(",") if t]


def _summarize_mode(records: list[dict]) -> dict:
    per_policy, per_family, per_tag = {}, {}, {}
    for policy in sorted({r["policy"] for r in records}):
        mine = [r for r in records if r["policy"] == policy]
        per_policy[policy] = _aggregate(mine)
        per_family[policy] = {f: _aggregate([r for r in mine if r["family"] == f])
                              for f in sorted({r["family"] for r in mine})}
        per_tag[policy] = {t: _aggregate([r for r in mine if t in record_tags(r)])
                           for t in sorted({t for r in mine for t in record_tags(r)})}
    return {"per_policy": per_policy, "per_family": per_family, "per_tag": per_tag}


AGGREGATE_KEYS = ("episodes", "per_policy", "per_family", "per_tag", "by_agents", "seed_variance")  # the rest: meta


def summarize(records: list[dict]) -> dict:
    """Closed-loop aggregates: {'per_policy', 'per_family', 'per_tag'} for reactive agents (the default mode), the
    same under 'by_agents' for every closed-loop agents mode present, and 'seed_variance' (the spread
    over seeds and the pairwise ranking stability, `eval.seed_variance`)."""
    from eval.seed_variance import seed_variance_summary

    closed = [r for r in records if r.get("agents", "reactive") != "open-loop"]
    modes = sorted({r.get("agents", "reactive") for r in closed})
    by_agents = {m: _summarize_mode([r for r in closed if r.get("agents", "reactive") == m]) for m in modes}
    reactive = by_agents.get("reactive", {"per_policy": {}, "per_family": {}, "per_tag": {}})
    return {**reactive, "by_agents": by_agents, "seed_variance": seed_variance_summary(closed)}


def run_meta(summary: dict) -> dict:
    """What a summary says about the run itself (suite, seeds, policies, choices), without the aggregates."""
    return {k: v for k, v in summary.items() if k not in AGGREGATE_KEYS}


def write_summary(path: Path, records: list[dict], meta: dict) -> dict:
    """Write the summary whole or not at all: a kill mid-write leaves the previous one in place."""
    summary = {**meta, **summarize(records), "episodes": records}
    atomic_write_text(path, json.dumps(summary, indent=1, default=_json_default, allow_nan=True))
    return summary


def _json_default(value):
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    return str(value)


def print_table(summary: dict, policies: list[str], console=None, agents: str = "reactive") -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(140, (console or Console()).width))  # a wide table; do not squeeze it
    mode = summary.get("by_agents", {}).get(agents)
    if mode is None:
        return
    summary = mode
    table = Table(title=f"Closed loop, {agents} agents: means over episodes (at-fault, coll.: counts)")
    table.add_column("policy")
    table.add_column("family")
    table.add_column("n", justify="right")
    table.add_column("failed", justify="right")
    for col in SUMMARY_TABLE:
        table.add_column(col.title, justify="right")
    for policy in policies:
        if policy not in summary["per_policy"]:
            continue
        # Tags below the families (a "#" marks them: a tag spans families, so they do not add up to ALL).
        tags = [(f"#{t}", agg) for t, agg in summary.get("per_tag", {}).get(policy, {}).items()]
        rows = list(summary["per_family"][policy].items()) + tags + [("ALL", summary["per_policy"][policy])]
        for family, agg in rows:
            cells = [col.format(agg[col.key]) for col in SUMMARY_TABLE]
            style = "bold" if family == "ALL" else None
            table.add_row(policy, family, str(agg["episodes"]), str(agg["failed"]), *cells, style=style)
        table.add_section()
    console.print(table)

