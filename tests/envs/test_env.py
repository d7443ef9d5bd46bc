import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.env import ClosedLoopEnv
from envs.trajectory import InvalidActionError


@pytest.mark.parametrize("env_id", sorted(i for i, s in envs.REGISTERED_IDS.items() if not s.startswith("sumo")))
def test_check_env_passes(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def _drive(env, seed, steps=8):
    obs, _ = env.reset(seed=seed)
    observations = [obs]
    for _ in range(steps):
        speed = float(obs["ego_status"][0])
        plan = np.stack([speed * 0.5 * np.arange(1, 7), np.zeros(6)], axis=1)
        obs, _, terminated, truncated, _ = env.step(plan)
        observations.append(obs)
        if terminated or truncated:
            break
    return observations, env.episode_log()


def test_reset_seed_reproduces_the_episode():
    env = ClosedLoopEnv("intersection")
    obs_a, log_a = _drive(env, 11)
    obs_b, log_b = _drive(env, 11)
    for a, b in zip(obs_a, obs_b):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    np.testing.assert_array_equal(log_a.agent_boxes, log_b.agent_boxes)
    _, log_c = _drive(env, 12)
    assert log_c.agent_boxes.shape != log_a.agent_boxes.shape or not np.allclose(log_c.agent_boxes, log_a.agent_boxes)


def test_observation_masks_and_frames():
    env = ClosedLoopEnv("highway-light")
    obs, _ = env.reset(seed=0)
    n = int(obs["agents_mask"].sum())
    assert 0 < n <= env.config.observation.max_agents
    assert np.all(obs["agents"][n:] == 0) and np.all(obs["agent_ids"][:n] > 0)
    # Nearest first, within the perception range, in the ego frame.
    dist = np.linalg.norm(obs["agents"][:n, :2], axis=1)
    assert np.all(np.diff(dist) >= 0) and dist.max() <= env.config.observation.perception_range_m + 1e-3
    assert obs["command"].sum() == 1.0
    assert obs["map_mask"].sum() > 0
    # The route starts at the ego and goes ahead (+x).
    assert abs(obs["route"][0, 1]) < 1.0 and obs["route"][-1, 0] > obs["route"][0, 0]
    # Agents' history fills in at 2 Hz from the episode's start: after 1 s two past frames exist.
    env.step(np.stack([np.arange(1, 7) * 10.0, np.zeros(6)], 1))
    obs, *_ = env.step(np.stack([np.arange(1, 7) * 10.0, np.zeros(6)], 1))
    seen = obs["agent_history_mask"][obs["agents_mask"] > 0.5]
    assert seen[:, :3].sum() == 0 and seen[:, 3:].all(1).any()
    assert obs["ego_history"][-1, 0] < 0  # the past ego lies behind


def test_ego_past_at_the_start_is_steady_motion_along_the_spawn_heading():
    """`ego_history_at_start="steady"`: five frames 0.5 s apart straight back at the spawn speed, in the
    ego frame at t = 0: x = -v 0.5 k for k = 5 .. 1 (oldest first), y = 0, yaw 0, speed v; agents have no
    past yet."""
    from envs.env import EnvConfig
    from envs.observation import ObservationConfig

    env = ClosedLoopEnv("highway-light", EnvConfig(observation=ObservationConfig(ego_history_at_start="steady")))
    obs, _ = env.reset(seed=0)
    v = float(obs["ego_status"][0])
    assert v > 1.0
    assert obs["ego_history_mask"].tolist() == [1, 1, 1, 1, 1]
    np.testing.assert_allclose(obs["ego_history"][:, 0], -v * 0.5 * np.arange(5, 0, -1), atol=1e-3)
    np.testing.assert_allclose(obs["ego_history"][:, 1:3], 0.0, atol=1e-4)
    np.testing.assert_allclose(obs["ego_history"][:, 3], v, atol=1e-4)
    assert obs["agent_history_mask"].sum() == 0
    # Then the driven past takes over a frame at a time: after 0.5 s the newest past frame is t = 0.
    obs, *_ = env.step(np.stack([v * 0.5 * np.arange(1, 7), np.zeros(6)], 1))
    assert obs["ego_history_mask"].tolist() == [1, 1, 1, 1, 1]
    assert np.all(np.diff(obs["ego_history"][:, 0]) > 0) and obs["ego_history"][-1, 0] < 0


def test_empty_ego_past_at_the_start_is_masked_and_fills_in_at_2_hz():
    env = ClosedLoopEnv("highway-light")  # the default
    obs, _ = env.reset(seed=0)
    assert obs["ego_history_mask"].sum() == 0 and np.all(obs["ego_history"] == 0)
    env.step(np.stack([np.arange(1, 7) * 10.0, np.zeros(6)], 1))
    obs, *_ = env.step(np.stack([np.arange(1, 7) * 10.0, np.zeros(6)], 1))
    assert obs["ego_history_mask"].tolist() == [0, 0, 0, 1, 1]


@pytest.mark.parametrize("bad", [np.full((6, 2), np.nan), np.zeros((5, 2)), np.full((6, 2), 1e4)])
def test_invalid_plans_are_refused_clearly(bad):
    env = ClosedLoopEnv("merge")
    env.reset(seed=0)
    with pytest.raises(InvalidActionError):
        env.step(bad)


def test_raw_control_mode():
    env = ClosedLoopEnv("merge", action_mode="control")
    obs, _ = env.reset(seed=0)
    v0 = obs["ego_status"][0]
    obs, *_ = env.step(np.array([2.0, 0.0], np.float32))
    assert obs["ego_status"][0] == pytest.approx(v0 + 1.0, abs=1e-4)  # 0.5 s at 2 m/s^2
    with pytest.raises(InvalidActionError):
        env.step(np.array([np.nan, 0.0]))


def test_collision_is_detected_and_terminates():
    env = ClosedLoopEnv("merge")
    obs, _ = env.reset(seed=0)
    info = {}
    for _ in range(30):  # full speed straight ahead into the traffic and the ramp's end
        obs, _, terminated, truncated, info = env.step(np.stack([np.arange(1, 7) * 20.0, np.zeros(6)], 1))
        if terminated or truncated:
            break
    log = env.episode_log()
    assert info["collided"] and terminated
    from envs.geometry import boxes_overlap

    last = log.agent_valid[-1]
    assert boxes_overlap(log.ego_boxes[-1][None], log.agent_boxes[-1][last]).any()


def test_history_fills_all_five_past_frames():
    env = ClosedLoopEnv("merge")
    obs, _ = env.reset(seed=0)
    for _ in range(6):  # 3 s: frames at 0.5 .. 2.5 s in the past all exist
        obs, *_ = env.step(np.stack([np.arange(1, 7) * 10.0, np.zeros(6)], 1))
    assert obs["ego_history_mask"].tolist() == [1, 1, 1, 1, 1]
    # 0.5 s apart and oldest first: x increases towards the present.
    assert np.all(np.diff(obs["ego_history"][:, 0]) > 0)


def test_the_episode_ends_at_the_tick_the_egos_front_reaches_the_route_end():
    """Checked every tick, not every plan: an ego driving 25 m/s covers 12.5 m per plan, and the route's end
    may be the map's edge. The episode ends once the ego's centre is half a length plus 1 m short of it."""
    import dataclasses

    from envs.episode_log import ROUTE_END_MARGIN_M
    from scenarios.catalog import get_scenario

    spec = get_scenario("highway-light")
    spec = dataclasses.replace(spec, params={**spec.params, "route_ahead_m": 33.0})
    env = ClosedLoopEnv(spec)
    obs, info = env.reset(seed=0)
    t = 0.5 * np.arange(1, 7)
    while True:
        speed = max(float(obs["ego_status"][0]), 5.0)
        obs, _, terminated, truncated, info = env.step(np.stack([speed * t, np.zeros(6)], -1))
        if terminated or truncated:
            break
    log = env.episode_log()
    env.close()
    assert info["route_completed"] and terminated
    length = float(log.ego_boxes[0, 3])
    front_short_of_end = log.route_length_m - (log.route_progress_m[-1] + length / 2)
    step_m = float(log.ego_speed_mps[-1]) * log.dt_s
    # stopped within one tick of the goal, not at the next plan boundary
    assert ROUTE_END_MARGIN_M - step_m - 1e-6 <= front_short_of_end <= ROUTE_END_MARGIN_M + 1e-6
