"""Seed variance and ranking stability: how much a closed-loop result moves with the seed, and how many
seeds it takes to tell two policies apart.

Closed-loop benchmarks are noisy: the same planner on the same route can score very differently from
one seed to the next. Two tables answer "is this difference real?":

- `seed_spreads`: for each (agents mode, policy, scenario) and metric, the mean over seeds, the sample
  standard deviation (ddof = 1) and a 95 % Student-t interval of the mean.
- `pair_stability`: for each agents mode, metric and pair of policies, paired by seed. A seed's value
  for a policy is its mean over the scenarios both policies completed on that seed (the suite's score
  on that seed), and the pair's difference is taken seed by seed:
  - the flip rate: the fraction of seeds whose difference has the opposite sign of the mean
    difference over all seeds (a seed with no difference is a tie, counted apart, not a flip);
  - the seeds needed to separate the two: the smallest n >= 2 for which the 95 % Student-t interval of
    the mean paired difference, with the mean and spread measured here, excludes 0
    (`t_{0.975, n-1} s_d / sqrt(n) < |mean|`; a planning estimate, i.e. 50 % power: about half of the
    new n-seed runs would separate them, not all); None where the mean difference is 0;
  - whether the seeds at hand already separate them (the interval at the measured n excludes 0).

Only episodes with status "ok" count, and only (scenario, seed) cells both policies completed, so a
failed episode never makes a pair look different. Every choice is in `SEED_VARIANCE_CHOICES`.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import asdict, dataclass
from itertools import combinations
from typing import Iterable, Sequence

import numpy as np
from scipy import stats

CLOSED_LOOP_MODES = ("reactive", "non-reactive")
DEFAULT_METRICS = ("episode_score", "collisions_at_fault")
CONFIDENCE = 0.95
MAX_SEEDS_SEARCHED = 100_000  # seeds_to_separate gives None beyond this (a difference no benchmark resolves)

SEED_VARIANCE_CHOICES = {
    "spread": "per (agents mode, policy, scenario): mean over seeds, sample std (ddof=1), 95 % Student-t "
              "interval of the mean (none with fewer than 2 seeds; not clipped to the metric's range, so a "
              "bounded score near 0 or 1 can show an interval beyond it)",
    "pairing": "two policies are compared seed by seed; a seed's value is the mean over the scenarios both "
               "completed (status ok) on that seed",
    "flip_rate": "fraction of seeds whose paired difference has the opposite sign of the mean difference; "
                 "zero differences are ties, counted apart",
    "seeds_to_separate": "smallest n >= 2 with t_{0.975,n-1} * s_d / sqrt(n) < |mean paired difference|, the "
                         "mean and s_d as measured (50 % power); None when the mean difference is 0",
}


@dataclass(frozen=True)
class SeedSpread:
    """One metric of one (agents mode, policy, scenario) over its seeds."""

    agents: str
    policy: str
    scenario: str
    metric: str
    seeds: int
    mean: float
    std: float  # ddof = 1; nan with one seed
    ci_low: float  # 95 % Student-t interval of the mean; nan with one seed
    ci_high: float


@dataclass(frozen=True)
class PairStability:
    """Policy a against policy b on one metric, paired by seed (difference = a - b)."""

    agents: str
    metric: str
    policy_a: str
    policy_b: str
    seeds: int  # seeds with at least one scenario both completed
    mean_difference: float
    std_difference: float  # ddof = 1 over the seeds' differences
    ci_low: float  # 95 % Student-t interval of the mean difference
    ci_high: float
    flip_rate: float  # fraction of seeds ordered against the mean difference
    ties: int  # seeds with no difference
    separated: bool  # the interval excludes 0 with the seeds at hand
    seeds_to_separate: int | None


def t_interval(values: np.ndarray, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Student-t interval of the mean of `values` (nan, nan with fewer than 2)."""
    n = len(values)
    if n < 2:
        return math.nan, math.nan
    mean, sem = float(np.mean(values)), float(np.std(values, ddof=1)) / math.sqrt(n)
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * sem
    return mean - half, mean + half


def seeds_to_separate(mean_difference: float, std_difference: float, confidence: float = CONFIDENCE) -> int | None:
    """Smallest n >= 2 whose t interval of the mean, at this mean and spread, excludes 0 (None: never)."""
    d, s = abs(mean_difference), std_difference
    if not math.isfinite(d) or d == 0.0 or not math.isfinite(s):
        return None
    if s == 0.0:
        return 2

    def separates(n: int) -> bool:
        return float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * s / math.sqrt(n) < d

    z = float(stats.norm.ppf(0.5 + confidence / 2))
    n = max(2, int(math.ceil((z * s / d) ** 2)))  # the normal approximation: t needs at least this many
    if n > MAX_SEEDS_SEARCHED:
        return None
    while not separates(n):
        n += 1
    return n


def _value(record: dict, metric: str) -> float | None:
    v = record.get(metric)
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _cells(records: Iterable[dict], metric: str) -> dict[tuple[str, str], dict[tuple[str, object], float]]:
    """(agents, policy) -> {(scenario, seed): value} over the ok closed-loop records."""
    out: dict[tuple[str, str], dict[tuple[str, object], float]] = defaultdict(dict)
    for r in records:
        agents = r.get("agents", "reactive")
        if agents not in CLOSED_LOOP_MODES or r.get("status", "ok") != "ok":
            continue
        v = _value(r, metric)
        if v is not None:
            out[(agents, r["policy"])][(r["scenario"], r["seed"])] = v
    return out


def seed_spreads(records: Sequence[dict], metrics: Sequence[str] = DEFAULT_METRICS) -> list[SeedSpread]:
    rows = []
    for metric in metrics:
        for (agents, policy), cells in sorted(_cells(records, metric).items()):
            by_scenario: dict[str, list[float]] = defaultdict(list)
            for (scenario, _), v in sorted(cells.items(), key=lambda kv: (kv[0][0], str(kv[0][1]))):
                by_scenario[scenario].append(v)
            for scenario, values in sorted(by_scenario.items()):
                x = np.asarray(values, dtype=np.float64)
                lo, hi = t_interval(x)
                rows.append(SeedSpread(agents, policy, scenario, metric, len(x), float(x.mean()),
                                       float(x.std(ddof=1)) if len(x) > 1 else math.nan, lo, hi))
    return rows


def seed_differences(a: dict[tuple[str, object], float], b: dict[tuple[str, object], float]) -> np.ndarray:
    """Per seed, the mean over the scenarios both have of a - b (seeds in sorted order)."""
    per_seed: dict[object, list[float]] = defaultdict(list)
    for key in sorted(a.keys() & b.keys(), key=lambda k: (k[0], str(k[1]))):  # a fixed order: the same sums
        per_seed[key[1]].append(a[key] - b[key])
    return np.array([np.mean(per_seed[s]) for s in sorted(per_seed, key=str)], dtype=np.float64)


def pair_stability(records: Sequence[dict], metrics: Sequence[str] = DEFAULT_METRICS) -> list[PairStability]:
    rows = []
    for metric in metrics:
        cells = _cells(records, metric)
        for agents in CLOSED_LOOP_MODES:
            policies = sorted(p for (m, p) in cells if m == agents)
            for pa, pb in combinations(policies, 2):
                d = seed_differences(cells[(agents, pa)], cells[(agents, pb)])
                if len(d) == 0:
                    continue
                mean = float(d.mean())
                std = float(d.std(ddof=1)) if len(d) > 1 else math.nan
                lo, hi = t_interval(d)
                sign = np.sign(mean)
                flips = int(np.sum(np.sign(d) == -sign)) if sign != 0 else 0
                ties = int(np.sum(d == 0.0))
                rows.append(PairStability(
                    agents, metric, pa, pb, len(d), mean, std, lo, hi, flips / len(d), ties,
                    bool(math.isfinite(lo) and (lo > 0 or hi < 0)), seeds_to_separate(mean, std),
                ))
    return rows


def seed_variance_summary(records: Sequence[dict], metrics: Sequence[str] = DEFAULT_METRICS) -> dict:
    """Both tables as JSON-ready lists, with the choices."""
    return {
        "spreads": [asdict(r) for r in seed_spreads(records, metrics)],
        "pairs": [asdict(r) for r in pair_stability(records, metrics)],
        "choices": SEED_VARIANCE_CHOICES,
    }


def print_pair_stability(rows: Sequence[dict], console, agents: str = "reactive") -> None:
    """The pairs of one agents mode as a rich table."""
    from rich.console import Console
    from rich.table import Table

    mine = [r for r in rows if r["agents"] == agents]
    if not mine:
        return
    console = Console(width=max(140, (console or Console()).width))  # a wide table; do not squeeze it
    table = Table(title=f"Seed stability, {agents} agents: policy a - policy b, paired by seed "
                        "(mean over the scenarios of each seed; 95 % t interval)")
    for col in ("metric", "a", "b", "seeds", "mean diff", "95 % interval", "flip rate", "separated",
                "seeds to separate"):
        table.add_column(col, justify="left" if col in ("metric", "a", "b") else "right")
    for r in mine:
        need = r["seeds_to_separate"]
        table.add_row(
            r["metric"], r["policy_a"], r["policy_b"], str(r["seeds"]), f"{r['mean_difference']:+.3f}",
            "-" if not math.isfinite(r["ci_low"]) else f"[{r['ci_low']:+.3f}, {r['ci_high']:+.3f}]",
            f"{r['flip_rate']:.2f}" + (f" ({r['ties']} tied)" if r["ties"] else ""),
            "yes" if r["separated"] else "no", "-" if need is None else str(need),
        )
    console.print(table)
