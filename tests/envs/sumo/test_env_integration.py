"""The SUMO backend behind the generic env and the runner's rollout (the expert uses the autopilot)."""

import pytest

pytest.importorskip("gymnasium")


def test_expert_and_baseline_rollouts_on_sumo():
    from envs.env import ClosedLoopEnv
    from eval.policies.baselines import ConstantVelocityPolicy
    from eval.policies.expert import ExpertPolicy
    from eval.rollout import rollout

    env = ClosedLoopEnv("sumo-intersection-light")
    try:
        expert = rollout(env, ExpertPolicy(), seed=0)
        assert expert.end_reason in ("time_limit", "route_completed"), expert.error
        assert env.unwrapped.backend.autopilot
        assert expert.log is not None
        baseline = rollout(env, ConstantVelocityPolicy(), seed=0)
        assert baseline.end_reason != "error", baseline.error
        assert not env.unwrapped.backend.autopilot  # reset hands the ego back to the harness
    finally:
        env.close()


def test_autopilot_request_before_the_first_reset_is_harmless():
    from envs.sumo.backend import SumoBackend
    from scenarios.catalog import get_scenario

    b = SumoBackend(get_scenario("sumo-merge-light"))
    b.set_ego_autopilot(True)  # no episode yet: nothing to hand over
    b.reset(0)
    assert not b.autopilot
    b.close()
