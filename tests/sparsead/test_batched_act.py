"""Batched act: several episodes' frames in one forward pass give each episode what its own act gives, up to rounding."""

from __future__ import annotations

import numpy as np
import pytest

from envs.env import ClosedLoopEnv
from eval.policies import make_policy
from sparsead.batched_act import LOCKSTEP_PLAN_TOLERANCE_M, LOCKSTEP_PREDICTION_TOLERANCE_M
from tests.sparsead.conftest import build_model

STEPS = 6


def _observation_runs(scenario: str, seeds: tuple[int, ...]) -> list[list[dict]]:
    """Each seed's first STEPS observations, the ego driving straight on at 5 m/s."""
    env = ClosedLoopEnv(scenario)
    runs = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        run = [obs]
        for _ in range(STEPS - 1):
            obs, *_ = env.step(np.stack([5.0 * 0.5 * np.arange(1, 7), np.zeros(6)], 1))
            run.append(obs)
        runs.append(run)
    env.close()
    return runs


def _assert_close(a, b, where: str, atol: float) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _assert_close(a[k], b[k], f"{where}.{k}", atol)
    elif np.asarray(a).dtype.kind in "fc":
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=atol, err_msg=where)
    else:  # labels, track ids, the chosen mode: exactly
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=where)


@pytest.mark.parametrize("scenario", ["highway-dense", "sumo-merge-light"])
def test_act_batch_gives_every_episode_the_plans_and_outputs_of_its_own_act_up_to_rounding(scenario):
    seeds = (0, 1, 2)
    runs = _observation_runs(scenario, seeds)
    single = make_policy("sparsead")
    alone = []
    for seed, run in zip(seeds, runs):
        single.reset(seed)
        alone.append([single.act(obs) for obs in run])
    lead = make_policy("sparsead")
    peers = [lead] + [lead.spawn() for _ in seeds[1:]]
    for peer, seed in zip(peers, seeds):
        peer.reset(seed)
    for step in range(STEPS):
        # the third episode leaves after step 3: the others go on undisturbed
        active = [i for i in range(len(seeds)) if step < 4 or i < 2]
        plans = lead.act_batch([runs[i][step] for i in active], [peers[i] for i in active])
        for i, plan in zip(active, plans):
            where = f"seed {seeds[i]} step {step}"
            mine = alone[i][step]
            np.testing.assert_allclose(plan.waypoints_xy_m, mine.waypoints_xy_m, rtol=0, atol=LOCKSTEP_PLAN_TOLERANCE_M,
                                       err_msg=where)
            np.testing.assert_array_equal(plan.predictions.agent_ids, mine.predictions.agent_ids, err_msg=where)
            _assert_close(plan.predictions.trajectories_xy_m, mine.predictions.trajectories_xy_m, where,
                          LOCKSTEP_PREDICTION_TOLERANCE_M)
            _assert_close(plan.extras, mine.extras, where, LOCKSTEP_PREDICTION_TOLERANCE_M)


def test_act_batch_refuses_peers_of_another_model_and_a_noisy_source_is_not_lockstep_exact():
    from sparsead.policy import SparseADPolicy

    a, b = SparseADPolicy(build_model("tiny")), SparseADPolicy(build_model("tiny"))
    with pytest.raises(ValueError, match="share this policy's model"):
        a.act_batch([{}, {}], [a, b])
    with pytest.raises(ValueError, match="one peer per observation"):
        a.act_batch([{}], [a, a.spawn()])
    assert a.lockstep_exact and a.spawn().memory is not a.memory
    assert not make_policy("sparsead-degraded").lockstep_exact
