"""Non-reactive closed loop: the other agents replay a logged episode while the policy drives the ego."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from envs.env import ClosedLoopEnv
from envs.episode_log import EpisodeLog
from envs.replay import LoggedAgents
from eval.policies import make_policy
from eval.rollout import rollout
from scenarios.catalog import get_scenario

MERGE_SEED = 24  # the car starting 21 m behind the ego, in its lane, reacts to a braking ego within 4 s


class Replaying(gym.Wrapper):
    """Passes `replay_log` on every reset, so that `eval.rollout.rollout` runs the episode non-reactive."""

    def __init__(self, env: ClosedLoopEnv, log: EpisodeLog | LoggedAgents):
        super().__init__(env)
        self._log = log

    def reset(self, *, seed=None, options=None):
        return self.env.reset(seed=seed, options={**(options or {}), "replay_log": self._log})


def _env(name: str, duration_s: float, **changes) -> ClosedLoopEnv:
    return ClosedLoopEnv(dataclasses.replace(get_scenario(name), duration_s=duration_s, **changes))


def _run(env, policy: str, seed: int) -> EpisodeLog:
    result = rollout(env, make_policy(policy), seed)
    assert result.end_reason != "error", result.error
    return result.log


def _assert_agents_as_logged(replayed: EpisodeLog, source: EpisodeLog) -> None:
    """Every tick of `replayed` holds exactly the agents `source` logged at that tick."""
    t = replayed.num_ticks
    assert t <= source.num_ticks
    np.testing.assert_array_equal(replayed.agent_ids, source.agent_ids[: len(replayed.agent_ids)])
    n = len(replayed.agent_ids)
    np.testing.assert_array_equal(replayed.agent_valid, source.agent_valid[:t, :n])
    assert not source.agent_valid[:t, n:].any()  # no logged agent left out
    valid = replayed.agent_valid
    np.testing.assert_array_equal(replayed.agent_boxes[valid], source.agent_boxes[:t, :n][valid])
    np.testing.assert_array_equal(replayed.agent_velocities_xy_mps[valid],
                                  source.agent_velocities_xy_mps[:t, :n][valid])


@pytest.fixture(scope="module")
def merge_env():
    env = _env("merge", 4.0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def merge_expert_log(merge_env) -> EpisodeLog:
    return _run(merge_env, "expert", MERGE_SEED)


def test_expert_replaying_its_own_log_reproduces_it(merge_env, merge_expert_log):
    log = merge_expert_log
    replayed = _run(Replaying(merge_env, log), "expert", MERGE_SEED)
    assert replayed.num_ticks == log.num_ticks
    np.testing.assert_allclose(replayed.ego_boxes, log.ego_boxes, rtol=0, atol=1e-9)
    np.testing.assert_allclose(replayed.ego_speed_mps, log.ego_speed_mps, rtol=0, atol=1e-9)
    _assert_agents_as_logged(replayed, log)
    # the simulator itself holds the ego only, and says so
    assert merge_env.backend.highway_env.road.vehicles == [merge_env.backend.highway_env.vehicle]
    assert merge_env.agents_mode == "non-reactive"


def test_logged_agents_drive_on_while_the_ego_brakes(merge_env, merge_expert_log):
    log = merge_expert_log
    replayed = _run(Replaying(merge_env, log), "brake", MERGE_SEED)
    assert replayed.ego_speed_mps[-1] < 0.5 * log.ego_speed_mps[-1]  # the ego did something else
    _assert_agents_as_logged(replayed, log)

    # Reactive, the same braking ego changes what the traffic does: the car behind stays back.
    reactive = _run(merge_env, "brake", MERGE_SEED)
    _, info = merge_env.reset(seed=MERGE_SEED)
    assert info["agents"] == "reactive" and len(merge_env.backend.agents()) > 0  # traffic is back
    behind = int(np.argmin(log.agent_boxes[0, :, 0] - log.ego_boxes[0, 0]))
    slot = list(reactive.agent_ids).index(log.agent_ids[behind])
    t = min(reactive.num_ticks, log.num_ticks)
    deviation_m = np.abs(reactive.agent_boxes[:t, slot, :2] - log.agent_boxes[:t, behind, :2]).max()
    assert log.agent_boxes[0, behind, 0] < log.ego_boxes[0, 0] and deviation_m > 1.0


def _drive_sumo(env: ClosedLoopEnv, seed: int, log: EpisodeLog | None) -> list[dict]:
    """Brake through one episode (replaying `log` if given); returns the signal states per step."""
    from envs.sumo.backend import libsumo

    obs, info = env.reset(seed=seed, options={"replay_log": log} if log is not None else None)
    assert info["agents"] == ("non-reactive" if log is not None else "reactive")
    brake, lights, tick, done = make_policy("brake"), [], 0, False
    while not done:
        lights.append(env.backend.traffic_lights())
        if log is not None:  # SUMO holds the ego only, and we see exactly the logged agents
            assert libsumo().vehicle.getIDList() == ("ego",) and libsumo().person.getIDList() == ()
            expected = LoggedAgents(log).snapshot(tick)
            np.testing.assert_array_equal(env.scene.all_agents.ids, expected.ids)
            np.testing.assert_array_equal(env.scene.all_agents.boxes, expected.boxes)
        obs, _, terminated, truncated, info = env.step(brake.act(obs).waypoints_xy_m)
        tick += env.spec_scenario.ticks_per_plan
        done = terminated or truncated
    return lights


# sumo-intersection-dense seed 2: traffic delays the ego's insertion by 1.4 s, across a signal change.
@pytest.mark.parametrize("scenario, seed", [("sumo-merge-light", 0), ("sumo-intersection-dense", 2)])
def test_sumo_replay_has_no_simulator_traffic(scenario, seed):
    pytest.importorskip("libsumo")
    env = _env(scenario, 5.0)
    try:
        log = _run(env, "expert", seed)  # SUMO's own driver, with reactive traffic
        assert len(log.agent_ids) > 0
        replay_lights = _drive_sumo(env, seed, log)
        _assert_agents_as_logged(env.episode_log(), log)
        # The ego starts at the same simulation time as in the logged run: the signals agree throughout.
        assert replay_lights == _drive_sumo(env, seed, None)
        # SUMO's autopilot cannot see the logged agents: a non-reactive expert fails clearly.
        failed = rollout(Replaying(env, log), make_policy("expert"), seed)
        assert failed.end_reason == "error" and "autopilot" in failed.error
    finally:
        env.close()


def test_snapshot_returns_valid_agents_and_nothing_beyond_the_log(merge_expert_log):
    log = merge_expert_log
    agents = LoggedAgents(log)
    last = log.num_ticks - 1
    snap = agents.snapshot(last)
    assert len(snap) == int(log.agent_valid[last].sum())
    np.testing.assert_array_equal(snap.ids, log.agent_ids[log.agent_valid[last]])
    assert len(agents.snapshot(last + 1)) == 0 and agents.snapshot(last + 1).boxes.shape == (0, 5)
    with pytest.raises(ValueError, match="tick"):
        agents.snapshot(-1)


def test_mismatched_or_malformed_logs_are_rejected(merge_expert_log):
    log = merge_expert_log
    env = _env("merge", 1.0, sim_hz=20.0)
    with pytest.raises(ValueError, match="dt_s"):
        env.reset(seed=MERGE_SEED, options={"replay_log": log})
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((6, 2)))  # the rejected episode never started
    env.close()
    env = _env("highway-light", 1.0)
    with pytest.raises(ValueError, match="drivable_area"):
        env.reset(seed=MERGE_SEED, options={"replay_log": log})
    with pytest.raises(ValueError, match="scenario 'merge'"):
        env.reset(seed=MERGE_SEED, options={"replay_log": LoggedAgents(log, scenario="merge")})
    other_seed = _run(env, "brake", 3)  # highway-env draws the ego's lane from the seed
    with pytest.raises(ValueError, match="another scenario or seed"):
        env.reset(seed=4, options={"replay_log": other_seed})
    env.close()
    t = log.num_ticks
    with pytest.raises(ValueError, match="agent_boxes"):
        LoggedAgents(dataclasses.replace(log, agent_boxes=log.agent_boxes[:, :, :2]))
    with pytest.raises(ValueError, match="time_s"):
        LoggedAgents(dataclasses.replace(log, time_s=np.arange(t) * 0.2))
    with pytest.raises(TypeError, match="EpisodeLog"):
        LoggedAgents({"dt_s": 0.1})
