"""Rank correlation between open-loop and closed-loop metrics (METRICS.md, "Open loop against closed loop").

Does a policy's open-loop L2 or collision rate predict how it drives? For each open-loop metric and
each closed-loop metric we report Spearman's rho and Kendall's tau-b with paired bootstrap 95 %
intervals, at two levels of aggregation:

- ``level="policy"``: one point per policy, the mean over all its (ok) episodes;
- ``level="policy_scenario"``: one point per (policy, scenario), the mean over seeds.

and separately for each closed-loop agents mode ("reactive", "non-reactive"). Open-loop records
(``agents == "open-loop"``) are paired with closed-loop records on (policy) or (policy, scenario).

The bootstrap resamples *pairs* with replacement (a seeded ``numpy.random.Generator``) and gives
*percentile* intervals. It is computed exactly but without materialising the resamples: a resample is
a vector of multiplicities ``c`` over the original pairs, and for rank statistics

- Kendall's tau-b numerator is ``sum_{i,j} c_i c_j sx_ij sy_ij / 2`` and its tie terms
  ``sum c_i c_j sx_ij^2 / 2`` (copies of one pair are tied in both coordinates and add nothing), and
- the (average, tie-corrected) rank of pair i inside the resample is
  ``sum_j c_j ([x_j < x_i] + [x_j == x_i] / 2) + 1/2``, after which Spearman's rho is the
  multiplicity-weighted Pearson correlation of those ranks,

so the whole bootstrap is a few (n_boot x n) @ (n x n) products (above 3000 pairs it falls back to
one scipy call per replicate, same indices, same result). Replicates where a coordinate is
constant (rho and tau undefined) are dropped from the percentiles; ``n_boot_valid`` counts the rest.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from typing import Iterable, Sequence

import numpy as np
from scipy import stats

from eval.metrics.catalogue import CORRELATION_CLOSED, CORRELATION_OPEN, find_tier

OPEN_LOOP = "open-loop"
CLOSED_LOOP_MODES = ("reactive", "non-reactive")
LEVELS = ("policy", "policy_scenario")

# The default selection for reports and `sparsead compare` (eval.metrics.catalogue's correlation views).
DEFAULT_OPEN_METRICS = tuple(c.key for c in CORRELATION_OPEN)
DEFAULT_CLOSED_METRICS = tuple(c.key for c in CORRELATION_CLOSED)

_NAN_CI = (math.nan, math.nan)
_MATRIX_MAX_N = 3000  # above this many pairs the bootstrap loops over replicates instead


@dataclass(frozen=True)
class CorrelationResult:
    """Rank correlation of n paired values, with bootstrap percentile intervals.

    ``reason`` is None when the statistics are defined, else why they are NaN (too few pairs, a
    constant column). ``ci_method`` names the interval method ("percentile bootstrap, pairs resampled").
    """

    n: int
    spearman_rho: float
    spearman_ci: tuple[float, float]
    spearman_p: float
    kendall_tau: float  # tau-b
    kendall_ci: tuple[float, float]
    kendall_p: float
    n_boot: int
    n_boot_valid: int
    confidence: float
    reason: str | None = None
    ci_method: str = "percentile bootstrap, pairs resampled"

    def as_dict(self) -> dict:
        return asdict(self)


def rank_correlation(x: Sequence[float], y: Sequence[float], n_boot: int = 2000, seed: int = 0,
                     confidence: float = 0.95) -> CorrelationResult:
    """Spearman's rho and Kendall's tau-b of paired samples with paired-bootstrap percentile intervals.

    Pairs where either value is NaN (or None) are dropped; +-inf are kept as extreme ranks. Fewer than
    3 pairs, or a constant column, give NaN everywhere and a ``reason`` instead of an exception.
    Point estimates and p-values are scipy's (``spearmanr``; ``kendalltau``, variant "b"); the
    intervals are the (1 - confidence) / 2 and (1 + confidence) / 2 percentiles of ``n_boot``
    replicates, each resampling the n pairs with replacement from ``np.random.default_rng(seed)``.
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.shape != y.shape:
        raise ValueError(f"x and y differ in length: {x.size} vs {y.size}")
    keep = ~(np.isnan(x) | np.isnan(y))
    x, y = x[keep], y[keep]
    n = int(x.size)

    def undefined(reason: str) -> CorrelationResult:
        return CorrelationResult(n, math.nan, _NAN_CI, math.nan, math.nan, _NAN_CI, math.nan,
                                 int(n_boot), 0, confidence, reason)

    if n < 3:
        return undefined(f"fewer than 3 pairs (n={n})")
    if np.all(x == x[0]):
        return undefined("x is constant")
    if np.all(y == y[0]):
        return undefined("y is constant")

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sp = stats.spearmanr(x, y)
        kt = stats.kendalltau(x, y, variant="b")
    rho_boot, tau_boot = bootstrap_rank_correlations(x, y, n_boot, seed)
    valid = ~(np.isnan(rho_boot) | np.isnan(tau_boot))
    alpha = (1.0 - confidence) / 2.0
    q = [100 * alpha, 100 * (1 - alpha)]
    if valid.any():
        rho_ci = tuple(float(v) for v in np.percentile(rho_boot[valid], q))
        tau_ci = tuple(float(v) for v in np.percentile(tau_boot[valid], q))
    else:
        rho_ci = tau_ci = _NAN_CI
    return CorrelationResult(n, float(sp.statistic), rho_ci, float(sp.pvalue), float(kt.statistic), tau_ci,
                             float(kt.pvalue), int(n_boot), int(valid.sum()), confidence, None)


def bootstrap_rank_correlations(x: np.ndarray, y: np.ndarray, n_boot: int, seed: int,
                                chunk: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """(rho, tau_b) of ``n_boot`` paired resamples, each of shape (n_boot,); NaN where undefined.

    Replicate b resamples indices ``rng.integers(0, n, n)`` (drawn for all replicates at once), so a
    replicate is the same as ``spearmanr(x[idx], y[idx])`` / ``kendalltau(x[idx], y[idx])``.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = x.size
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_boot, n))
    if n > _MATRIX_MAX_N:  # the n x n matrices would not fit: one scipy call per replicate
        return _bootstrap_loop(x, y, idx)
    flat = (idx + n * np.arange(n_boot)[:, None]).ravel()
    counts = np.bincount(flat, minlength=n_boot * n).reshape(n_boot, n).astype(float)

    sx = np.sign(x[:, None] - x[None, :]) if np.all(np.isfinite(x)) else _sign_by_rank(x)
    sy = np.sign(y[:, None] - y[None, :]) if np.all(np.isfinite(y)) else _sign_by_rank(y)
    concord, tied_x, tied_y = sx * sy, sx * sx, sy * sy  # tied_*: 1 where the pair is NOT tied
    # Rank of pair i among the resample: sum_j c_j ([v_j < v_i] + [v_j == v_i]/2) + 1/2.
    lx = (sx > 0) + 0.5 * (sx == 0)
    ly = (sy > 0) + 0.5 * (sy == 0)

    rho = np.empty(n_boot)
    tau = np.empty(n_boot)
    with np.errstate(invalid="ignore", divide="ignore"):
        for start in range(0, n_boot, chunk):
            c = counts[start:start + chunk]
            num = np.einsum("bi,bi->b", c @ concord, c)
            dx = np.einsum("bi,bi->b", c @ tied_x, c)
            dy = np.einsum("bi,bi->b", c @ tied_y, c)
            tau[start:start + chunk] = num / np.sqrt(dx * dy)

            rx = c @ lx.T + 0.5
            ry = c @ ly.T + 0.5
            mean = (n + 1) / 2.0  # weighted mean of the ranks of n resampled points
            ex, ey = rx - mean, ry - mean
            cov = np.einsum("bi,bi,bi->b", c, ex, ey)
            vx = np.einsum("bi,bi,bi->b", c, ex, ex)
            vy = np.einsum("bi,bi,bi->b", c, ey, ey)
            rho[start:start + chunk] = cov / np.sqrt(vx * vy)
    bad = ~(np.isfinite(rho) & np.isfinite(tau))  # a constant coordinate in the resample: 0 / 0
    rho[bad] = np.nan
    tau[bad] = np.nan
    return np.clip(rho, -1.0, 1.0), np.clip(tau, -1.0, 1.0)


def _bootstrap_loop(x: np.ndarray, y: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rho = np.full(len(idx), np.nan)
    tau = np.full(len(idx), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for b, i in enumerate(idx):
            xb, yb = x[i], y[i]
            if np.all(xb == xb[0]) or np.all(yb == yb[0]):
                continue
            rho[b] = stats.spearmanr(xb, yb).statistic
            tau[b] = stats.kendalltau(xb, yb).statistic
    return rho, tau


def _sign_by_rank(v: np.ndarray) -> np.ndarray:
    r = stats.rankdata(v)
    return np.sign(r[:, None] - r[None, :])


# --------------------------------------------------------------------------------------------------
# The table over records


def _value(record: dict, name: str) -> float:
    v = record.get(name)
    if v is None:
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def group_means(records: Iterable[dict], metrics: Sequence[str], level: str) -> dict[tuple, dict[str, float]]:
    """{group key: {metric: mean over the group's ok records, NaN values skipped}}.

    The key is (policy,) for level "policy" and (policy, scenario) for "policy_scenario".
    """
    if level not in LEVELS:
        raise ValueError(f"unknown level {level!r}; expected one of {LEVELS}")
    fields = ("policy",) if level == "policy" else ("policy", "scenario")
    sums: dict[tuple, dict[str, list[float]]] = {}
    for r in records:
        if r.get("status", "ok") != "ok":
            continue
        key = tuple(r.get(f) for f in fields)
        bucket = sums.setdefault(key, {m: [] for m in metrics})
        for m in metrics:
            v = _value(r, m)
            if not math.isnan(v):
                bucket[m].append(v)
    return {key: {m: (float(np.mean(vals)) if vals else math.nan) for m, vals in bucket.items()}
            for key, bucket in sums.items()}


def correlation_table(rows: Iterable[dict], open_metrics: Sequence[str] = DEFAULT_OPEN_METRICS,
                      closed_metrics: Sequence[str] = DEFAULT_CLOSED_METRICS,
                      group_by: Sequence[str] = LEVELS, agents: Sequence[str] = CLOSED_LOOP_MODES,
                      n_boot: int = 2000, seed: int = 0, confidence: float = 0.95) -> list[dict]:
    """Rank correlations between every open-loop and every closed-loop metric.

    ``rows`` are episode records (plain dicts; failed ones are skipped). ``group_by`` lists the levels
    ("policy": one point per policy, the mean over its episodes; "policy_scenario": one point per
    (policy, scenario), the mean over seeds). ``agents`` lists the closed-loop modes; each is paired
    with the open-loop records (``agents == "open-loop"``) on the level's key. Metrics absent from
    every record give rows with n=0 and a reason. One output row per (level, agents, open, closed):
    open_metric, closed_metric, level, agents, n, rho, rho_lo, rho_hi, tau, tau_lo, tau_hi,
    rho_p, tau_p, n_boot_valid, reason.
    """
    rows = list(rows)
    open_rows = [r for r in rows if r.get("agents") == OPEN_LOOP]
    out = []
    for level in group_by:
        open_means = group_means(open_rows, open_metrics, level)
        for mode in agents:
            closed_means = group_means([r for r in rows if r.get("agents") == mode], closed_metrics, level)
            keys = sorted(set(open_means) & set(closed_means), key=lambda k: tuple(map(str, k)))
            for om in open_metrics:
                xs = np.array([open_means[k][om] for k in keys], dtype=float)
                for cm in closed_metrics:
                    ys = np.array([closed_means[k][cm] for k in keys], dtype=float)
                    res = rank_correlation(xs, ys, n_boot=n_boot, seed=seed, confidence=confidence)
                    out.append({
                        "open_metric": om, "closed_metric": cm, "level": level, "agents": mode, "n": res.n,
                        "rho": res.spearman_rho, "rho_lo": res.spearman_ci[0], "rho_hi": res.spearman_ci[1],
                        "tau": res.kendall_tau, "tau_lo": res.kendall_ci[0], "tau_hi": res.kendall_ci[1],
                        "rho_p": res.spearman_p, "tau_p": res.kendall_p, "n_boot_valid": res.n_boot_valid,
                        "reason": res.reason,
                    })
    return out


def paired_points(rows: Iterable[dict], open_metric: str, closed_metric: str, level: str = "policy_scenario",
                  agents: str = "reactive") -> list[tuple[tuple, float, float]]:
    """[(group key, open value, closed value)] for one metric pair, as correlated by correlation_table.

    For scatter plots: the key's first element is the policy.
    """
    rows = list(rows)
    open_means = group_means([r for r in rows if r.get("agents") == OPEN_LOOP], [open_metric], level)
    closed_means = group_means([r for r in rows if r.get("agents") == agents], [closed_metric], level)
    keys = sorted(set(open_means) & set(closed_means), key=lambda k: tuple(map(str, k)))
    return [(k, open_means[k][open_metric], closed_means[k][closed_metric]) for k in keys]


HEADLINE_CLOSED_METRICS = ("episode_score", "collisions_at_fault")


def tier_of(metric: str) -> str:
    """Which tier a predictor belongs to, as the headline prints it: its catalogue tier (pseudo-simulation,
    or open loop for the open-loop and perception columns and any undeclared one)."""
    return "pseudo-simulation" if find_tier(metric) == "pseudo_simulation" else "open loop"


def best_predictors(rows: Iterable[dict], closed_metrics: Sequence[str] = HEADLINE_CLOSED_METRICS,
                    level: str = "policy_scenario") -> list[dict]:
    """The headline: per (agents mode, closed-loop metric), the predictor with the largest |Spearman rho| at
    `level` (rows of `correlation_table`, those with values), and the runner-up, each with its interval and
    tier. Only predictors defined on every pair of the cell compete (the largest n there: a motion metric
    that only the predicting policies have is ranked on fewer points and left out). `clear` says whether
    the best's |rho| interval lies above the runner-up's |rho|, i.e. whether the lead is more than this
    sample's noise."""
    rows = [r for r in rows if r.get("level") == level and r.get("n") and not math.isnan(r.get("rho", math.nan))]
    out = []
    for mode in CLOSED_LOOP_MODES:
        for cm in closed_metrics:
            mine = [r for r in rows if r["agents"] == mode and r["closed_metric"] == cm]
            if not mine:
                continue
            full = max(r["n"] for r in mine)
            mine = sorted((r for r in mine if r["n"] == full), key=lambda r: -abs(r["rho"]))
            best = mine[0]
            second = mine[1] if len(mine) > 1 else None
            # the lower end of the best's |rho| interval: 0 when the interval spans 0
            abs_lo = min(abs(best["rho_lo"]), abs(best["rho_hi"])) if best["rho_lo"] * best["rho_hi"] > 0 else 0.0
            out.append({
                "agents": mode, "closed_metric": cm, "level": level, "n": best["n"],
                "best": best["open_metric"], "tier": tier_of(best["open_metric"]), "rho": best["rho"],
                "rho_lo": best["rho_lo"], "rho_hi": best["rho_hi"],
                "runner_up": second["open_metric"] if second else None,
                "runner_up_tier": tier_of(second["open_metric"]) if second else None,
                "runner_up_rho": second["rho"] if second else math.nan,
                "clear": bool(second is not None and abs(second["rho"]) < abs_lo),
            })
    return out
