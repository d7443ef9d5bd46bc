"""Seed variance and ranking stability, on hand-computed cases."""

import math

import pytest

from eval.seed_variance import pair_stability, seed_spreads, seed_variance_summary, seeds_to_separate, t_interval


def _rec(policy, scenario, seed, score, agents="reactive", status="ok", at_fault=0.0):
    return {"policy": policy, "scenario": scenario, "seed": seed, "agents": agents, "status": status,
            "episode_score": score, "collisions_at_fault": at_fault}


# A on s1 over seeds 0-3, B on s1; both 0.4 on s2. B's seed-3 s1 episode failed (its score must not count).
A_S1, B_S1 = (0.8, 0.6, 0.9, 0.5), (0.6, 0.7, 0.5, 0.0)


def _records():
    recs = []
    for seed in range(4):
        recs.append(_rec("A", "s1", seed, A_S1[seed]))
        recs.append(_rec("B", "s1", seed, B_S1[seed], status="failed" if seed == 3 else "ok"))
        recs.append(_rec("A", "s2", seed, 0.4))
        recs.append(_rec("B", "s2", seed, 0.4))
        recs.append(_rec("A", "s1", seed, 0.0, agents="open-loop"))  # not closed loop: ignored
    return recs


def test_t_interval_by_hand():
    lo, hi = t_interval([1.0, 2.0, 3.0])
    half = 4.302652729911275 / math.sqrt(3)  # t_{0.975, 2} * s / sqrt(n), s = 1
    assert lo == pytest.approx(2.0 - half) and hi == pytest.approx(2.0 + half)
    assert all(math.isnan(v) for v in t_interval([1.0]))


def test_seeds_to_separate_by_hand():
    # mean 1, sd 1: n = 6 gives t_{.975,5} / sqrt(6) = 2.5706 / 2.4495 = 1.049 (no), n = 7: 2.4469 / 2.6458 = 0.925
    assert seeds_to_separate(1.0, 1.0) == 7
    assert seeds_to_separate(-1.0, 1.0) == 7  # the sign does not matter
    assert seeds_to_separate(0.0, 1.0) is None  # no difference: never separated
    assert seeds_to_separate(0.3, 0.0) == 2  # no spread: the smallest sample separates them
    assert seeds_to_separate(1e-6, 1.0) is None  # beyond any benchmark


def test_spread_per_policy_and_scenario():
    rows = {(r.agents, r.policy, r.scenario, r.metric): r for r in seed_spreads(_records())}
    a1 = rows[("reactive", "A", "s1", "episode_score")]
    assert a1.seeds == 4 and a1.mean == pytest.approx(0.7)
    assert a1.std == pytest.approx(math.sqrt(0.1 / 3))  # deviations .1 -.1 .2 -.2
    half = 3.182446305284263 * math.sqrt(0.1 / 3) / 2  # t_{0.975, 3} s / sqrt(4)
    assert (a1.ci_low, a1.ci_high) == (pytest.approx(0.7 - half), pytest.approx(0.7 + half))
    b1 = rows[("reactive", "B", "s1", "episode_score")]
    assert b1.seeds == 3 and b1.mean == pytest.approx(0.6)  # the failed episode is not a 0
    assert rows[("reactive", "A", "s2", "episode_score")].std == 0.0
    assert not any(key[0] == "open-loop" for key in rows)


def test_pair_flip_rate_ties_and_seeds_needed():
    (pair,) = [r for r in pair_stability(_records()) if r.metric == "episode_score"]
    assert (pair.policy_a, pair.policy_b, pair.agents, pair.seeds) == ("A", "B", "reactive", 4)
    # per seed, mean over the scenarios both completed of A - B: (.2 + 0)/2, (-.1 + 0)/2, (.4 + 0)/2, and
    # seed 3 has only s2 (B's s1 failed): 0
    d = [0.1, -0.05, 0.2, 0.0]
    mean = sum(d) / 4
    sd = math.sqrt(sum((x - mean) ** 2 for x in d) / 3)
    assert pair.mean_difference == pytest.approx(0.0625) and pair.std_difference == pytest.approx(sd)
    assert pair.flip_rate == 0.25 and pair.ties == 1  # seed 1 flips, seed 3 ties
    assert not pair.separated  # the interval at 4 seeds contains 0
    assert pair.ci_low < 0 < pair.ci_high
    assert pair.seeds_to_separate == seeds_to_separate(0.0625, sd) > 4


def test_a_clear_difference_is_separated_and_never_flips():
    recs = [_rec("good", "s", seed, 0.9 + 0.01 * seed) for seed in range(5)]
    recs += [_rec("bad", "s", seed, 0.1) for seed in range(5)]
    (pair,) = [r for r in pair_stability(recs) if r.metric == "episode_score"]
    assert (pair.policy_a, pair.policy_b) == ("bad", "good")  # sorted names; the difference is bad - good
    assert pair.mean_difference == pytest.approx(-0.82) and pair.flip_rate == 0.0 and pair.separated
    assert pair.seeds_to_separate == 2


def test_summary_is_json_ready_and_names_its_choices():
    import json

    summary = seed_variance_summary(_records())
    assert {"spreads", "pairs", "choices"} <= set(summary)
    assert "seeds_to_separate" in summary["choices"] and "flip_rate" in summary["choices"]
    json.dumps(summary, allow_nan=True)
    assert {r["metric"] for r in summary["pairs"]} == {"episode_score", "collisions_at_fault"}
