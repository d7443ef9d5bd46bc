"""Open loop against closed loop: the ground-truth audit, the printed tables, the saved comparison.

`sparsead compare` runs every policy open loop and closed loop (reactive and non-reactive) on
the same scenarios and seeds (`eval.runner`), then this module summarises the records: open-loop
means per policy (both L2 conventions named), the closed-loop summary per agents mode, rank
correlations with bootstrap intervals (`eval.correlation`), and the expert logs' own collision
rates under every open-loop collision metric (the SparseAD appendix's ground-truth audit).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

AUDIT_METRICS = ("obj_col_avg__running_mean", "obj_box_col_avg__running_mean", "sparse_col_avg__running_mean",
                 "obj_col_avg__per_step", "obj_box_col_avg__per_step", "sparse_col_avg__per_step")
OPEN_LOOP_TABLE = (
    ("l2_avg__running_mean", "L2 avg (running_mean) m"), ("l2_avg__per_step", "L2 avg (per_step) m"),
    ("l2_3s__per_step", "L2 3s (per_step) m"), ("obj_box_col_avg__running_mean", "obj_box_col avg % (rm)"),
    ("sparse_col_avg__running_mean", "sparse col avg % (rm)"), ("min_ade_m", "minADE m"),
    ("miss_rate", "MR"), ("epa", "EPA"),
)
PERCENT = ("obj_box_col_avg__running_mean", "sparse_col_avg__running_mean")
KEY_PAIRS = (  # the correlations printed in the terminal; every pair is in compare.json and the report
    ("l2_avg__running_mean", "episode_score"), ("l2_avg__per_step", "episode_score"),
    ("obj_box_col_avg__running_mean", "collisions_at_fault"), ("sparse_col_avg__running_mean", "collisions_at_fault"),
    ("l2_avg__running_mean", "collisions_at_fault"), ("obj_box_col_avg__running_mean", "episode_score"),
)


def ground_truth_audit(logs_dir: str | Path, scenarios=None, seeds=None) -> list[dict]:
    """Per simulator and metric: the frame-weighted collision rate of the logged expert futures."""
    from eval.open_loop import ground_truth_audit as audit_episode
    from sparsead.dataset import load_episode, read_meta

    per_sim: dict[str, list[tuple[dict, int]]] = {}
    for path in sorted(Path(logs_dir, "episodes").glob("*__expert.npz")):
        meta = read_meta(path)  # the header only: a dataset root also holds the train / val shards
        if (scenarios is not None and meta.scenario not in scenarios) or (seeds is not None and meta.seed not in seeds):
            continue
        episode = load_episode(path)
        row = audit_episode(episode)
        per_sim.setdefault(episode.meta.simulator, []).append((row, int(row["frames"])))
    out = []
    for simulator, rows in sorted(per_sim.items()):
        frames = sum(f for _, f in rows)
        for metric in AUDIT_METRICS:
            vals = [(r.get(f"gt_{metric}", math.nan), f) for r, f in rows]
            vals = [(v, f) for v, f in vals if v is not None and not math.isnan(v)]
            rate = sum(v * f for v, f in vals) / sum(f for _, f in vals) if vals else math.nan
            out.append({"simulator": simulator, "metric": metric, "rate": rate, "frames": frames, "episodes": len(rows)})
    return out


def open_loop_means(records: list[dict]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for r in records:
        if r.get("agents") != "open-loop" or r.get("status") != "ok":
            continue
        out.setdefault(r["policy"], {})
    for policy in out:
        mine = [r for r in records if r.get("agents") == "open-loop" and r["policy"] == policy and r["status"] == "ok"]
        for metric, _ in OPEN_LOOP_TABLE:
            vals = [r.get(metric) for r in mine]
            vals = [v for v in vals if v is not None and not (isinstance(v, float) and math.isnan(v))]
            out[policy][metric] = float(np.mean(vals)) if vals else math.nan
        out[policy]["episodes"] = len(mine)
    return out


def _wide(console):
    from rich.console import Console

    return Console(width=max(160, console.width))  # wide tables; do not squeeze them


def print_open_loop_table(records: list[dict], console) -> None:
    from rich.table import Table

    console = _wide(console)
    means = open_loop_means(records)
    table = Table(title="Open loop on the expert logs: means over episodes (L2 conventions named; rm = running_mean)")
    table.add_column("policy")
    table.add_column("n", justify="right")
    for _, title in OPEN_LOOP_TABLE:
        table.add_column(title, justify="right")
    for policy, m in means.items():
        cells = []
        for metric, _ in OPEN_LOOP_TABLE:
            v = m[metric]
            cells.append("-" if math.isnan(v) else f"{100 * v:.2f}" if metric in PERCENT else f"{v:.3f}")
        table.add_row(policy, str(m["episodes"]), *cells)
    console.print(table)


def print_correlations(rows: list[dict], console) -> None:
    from rich.table import Table

    console = _wide(console)
    table = Table(title="Open vs closed loop: rank correlations, bootstrap 95 % intervals (all pairs in compare.json)")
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

    console = _wide(console)
    table = Table(title="Ground-truth audit: the expert's own logged future under each collision metric (no GT mask)")
    for col in ("simulator", "metric", "collision rate %", "frames", "episodes"):
        table.add_column(col)
    for a in audit:
        rate = "-" if math.isnan(a["rate"]) else f"{100 * a['rate']:.2f}"
        table.add_row(a["simulator"], a["metric"], rate, str(a["frames"]), str(a["episodes"]))
    console.print(table)
