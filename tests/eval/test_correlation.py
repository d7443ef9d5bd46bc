import math

import numpy as np
import pytest
from scipy import stats

from eval.correlation import (CorrelationResult, bootstrap_rank_correlations, correlation_table, paired_points,
                              rank_correlation)


def test_perfectly_monotone_gives_one_and_a_collapsed_interval():
    x = np.arange(10.0)
    res = rank_correlation(x, x ** 3 + 1.0, n_boot=500, seed=0)
    assert isinstance(res, CorrelationResult)
    assert res.n == 10 and res.reason is None
    assert res.spearman_rho == pytest.approx(1.0) and res.kendall_tau == pytest.approx(1.0)
    # Every resample with two distinct pairs is still perfectly monotone.
    assert res.spearman_ci == pytest.approx((1.0, 1.0)) and res.kendall_ci == pytest.approx((1.0, 1.0))
    assert res.spearman_p < 1e-6


def test_reversed_gives_minus_one():
    x = np.arange(8.0)
    res = rank_correlation(x, -np.exp(x), n_boot=300, seed=1)
    assert res.spearman_rho == pytest.approx(-1.0) and res.kendall_tau == pytest.approx(-1.0)
    assert res.spearman_ci == pytest.approx((-1.0, -1.0)) and res.kendall_ci == pytest.approx((-1.0, -1.0))


def test_hand_computed_with_ties():
    # x = [1, 2, 2, 3], y = [1, 3, 2, 3]; the 6 pairs (i, j):
    #   (1,2) x up, y up: concordant      (2,3) x tied (2 = 2)
    #   (1,3) concordant                  (2,4) y tied (3 = 3)
    #   (1,4) concordant                  (3,4) concordant
    # nc = 4, nd = 0, n0 = 6, ties in x n1 = 1, ties in y n2 = 1:
    # tau_b = (nc - nd) / sqrt((n0 - n1)(n0 - n2)) = 4 / sqrt(5 * 5) = 0.8.
    # Spearman on average ranks: rx = [1, 2.5, 2.5, 4], ry = [1, 3.5, 2, 3.5], both with mean 2.5;
    # deviations dx = [-1.5, 0, 0, 1.5], dy = [-1.5, 1, -0.5, 1];
    # sum dx dy = 2.25 + 1.5 = 3.75, sum dx^2 = 4.5, sum dy^2 = 2.25 + 1 + 0.25 + 1 = 4.5: rho = 3.75 / 4.5 = 5/6.
    res = rank_correlation([1, 2, 2, 3], [1, 3, 2, 3], n_boot=200, seed=0)
    assert res.kendall_tau == pytest.approx(0.8)
    assert res.spearman_rho == pytest.approx(5 / 6)
    lo, hi = res.kendall_ci
    assert -1.0 <= lo <= hi <= 1.0


def test_bootstrap_replicates_equal_scipy_on_explicit_resamples():
    rng = np.random.default_rng(7)
    x = rng.integers(0, 6, 30).astype(float)  # many ties
    y = x + rng.integers(0, 4, 30)
    rho, tau = bootstrap_rank_correlations(x, y, n_boot=40, seed=11)
    idx = np.random.default_rng(11).integers(0, 30, size=(40, 30))
    for b in range(40):
        assert rho[b] == pytest.approx(stats.spearmanr(x[idx[b]], y[idx[b]]).statistic, abs=1e-12)
        assert tau[b] == pytest.approx(stats.kendalltau(x[idx[b]], y[idx[b]]).statistic, abs=1e-12)


def test_bootstrap_is_reproducible_with_the_seed():
    rng = np.random.default_rng(3)
    x = rng.normal(size=25)
    y = x + rng.normal(size=25)
    a = rank_correlation(x, y, n_boot=400, seed=5)
    b = rank_correlation(x, y, n_boot=400, seed=5)
    c = rank_correlation(x, y, n_boot=400, seed=6)
    assert a == b
    assert a.spearman_ci != c.spearman_ci
    assert a.spearman_ci[0] < a.spearman_rho < a.spearman_ci[1]


def test_nan_pairs_are_dropped():
    res = rank_correlation([1.0, np.nan, 2.0, 3.0, 4.0, None], [1.0, 5.0, 2.0, np.nan, 4.0, 0.0], n_boot=100)
    assert res.n == 3  # pairs (1, 1), (2, 2), (4, 4)
    assert res.spearman_rho == pytest.approx(1.0)


def test_too_few_pairs_and_constant_input_give_nan_with_a_reason():
    few = rank_correlation([1.0, 2.0, np.nan], [1.0, 2.0, 3.0])
    assert few.n == 2 and math.isnan(few.spearman_rho) and math.isnan(few.kendall_ci[0])
    assert "fewer than 3" in few.reason
    const = rank_correlation([1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 0.0, 0.0])
    assert math.isnan(const.spearman_rho) and math.isnan(const.kendall_tau) and "constant" in const.reason
    assert math.isnan(const.spearman_p)


def test_every_bootstrap_resample_of_varying_data_is_used():
    rng = np.random.default_rng(0)
    x = rng.normal(size=100)
    y = x + rng.normal(size=100)
    res = rank_correlation(x, y, n_boot=2000, seed=0)
    assert res.n_boot_valid == 2000


def _records():
    """4 policies x 3 scenarios x 2 seeds; open-loop L2 grows with the policy index, the closed-loop
    score falls with it under both agents modes; one column is constant."""
    recs = []
    for p in range(4):
        for s in range(3):
            for seed in range(2):
                base = {"policy": f"p{p}", "scenario": f"s{s}", "seed": seed, "family": "f",
                        "simulator": "highway", "status": "ok", "error": None}
                recs.append({**base, "agents": "open-loop", "l2_avg__running_mean": p + 0.1 * s + 0.01 * seed,
                             "epa": math.nan})
                for mode in ("reactive", "non-reactive"):
                    recs.append({**base, "agents": mode, "episode_score": 1.0 - 0.2 * p - 0.01 * s,
                                 "collisions_at_fault": 0.0})
    recs.append({"policy": "p0", "scenario": "s0", "seed": 9, "agents": "reactive", "status": "failed",
                 "episode_score": 100.0})  # failed episodes are skipped
    return recs


def test_correlation_table_levels_and_modes():
    table = correlation_table(_records(), ["l2_avg__running_mean", "epa"],
                              ["episode_score", "collisions_at_fault"], ("policy", "policy_scenario"), n_boot=200)
    assert len(table) == 2 * 2 * 2 * 2
    by = {(r["open_metric"], r["closed_metric"], r["level"], r["agents"]): r for r in table}
    for mode in ("reactive", "non-reactive"):
        pol = by[("l2_avg__running_mean", "episode_score", "policy", mode)]
        assert pol["n"] == 4 and pol["rho"] == pytest.approx(-1.0) and pol["tau"] == pytest.approx(-1.0)
        ps = by[("l2_avg__running_mean", "episode_score", "policy_scenario", mode)]
        assert ps["n"] == 12
        # L2 rises with s within a policy, score falls with s: perfectly anti-monotone overall.
        assert ps["rho"] == pytest.approx(-1.0) and ps["rho_lo"] == pytest.approx(-1.0)
        const = by[("l2_avg__running_mean", "collisions_at_fault", "policy", mode)]
        assert math.isnan(const["rho"]) and "constant" in const["reason"]
        missing = by[("epa", "episode_score", "policy_scenario", mode)]
        assert missing["n"] == 0 and math.isnan(missing["tau"])
    for key in ("open_metric", "closed_metric", "level", "agents", "n", "rho", "rho_lo", "rho_hi",
                "tau", "tau_lo", "tau_hi"):
        assert key in table[0]


def test_paired_points():
    pts = paired_points(_records(), "l2_avg__running_mean", "episode_score", "policy_scenario", "reactive")
    assert len(pts) == 12
    (key, x, y) = pts[0]
    assert key == ("p0", "s0") and x == pytest.approx(0.005) and y == pytest.approx(1.0)


def test_the_headline_names_the_best_predictor_its_tier_and_whether_it_leads_clearly():
    from eval.correlation import best_predictors

    def row(open_metric, closed, rho, lo, hi, agents="reactive", level="policy_scenario", n=32):
        return {"open_metric": open_metric, "closed_metric": closed, "level": level, "agents": agents, "n": n,
                "rho": rho, "rho_lo": lo, "rho_hi": hi}

    rows = [
        row("pdms", "episode_score", 0.62, 0.38, 0.79),
        row("obj_box_col_avg__running_mean", "episode_score", -0.50, -0.74, -0.17),  # |rho| 0.50 > 0.38: no clear lead
        row("l2_avg__running_mean", "episode_score", -0.16, -0.56, 0.24),
        row("obj_box_col_avg__running_mean", "collisions_at_fault", 0.43, 0.10, 0.72),
        row("pdms", "collisions_at_fault", -0.05, -0.40, 0.30),  # 0.05 < 0.10: a clear lead
        row("pdms", "episode_score", 0.99, 0.9, 1.0, level="policy", n=4),  # another level: not counted
        row("epa", "episode_score", math.nan, math.nan, math.nan, n=0),  # no values: not counted
        row("min_fde_m", "episode_score", -0.9, -0.95, -0.6, n=16),  # defined on half the pairs: not ranked
    ]
    best = {(b["agents"], b["closed_metric"]): b for b in best_predictors(rows)}
    score = best[("reactive", "episode_score")]
    assert (score["best"], score["tier"], score["runner_up"], score["clear"]) == (
        "pdms", "pseudo-simulation", "obj_box_col_avg__running_mean", False)
    at_fault = best[("reactive", "collisions_at_fault")]
    assert (at_fault["best"], at_fault["tier"], at_fault["runner_up_rho"], at_fault["clear"]) == (
        "obj_box_col_avg__running_mean", "open loop", -0.05, True)
    assert ("non-reactive", "episode_score") not in best
