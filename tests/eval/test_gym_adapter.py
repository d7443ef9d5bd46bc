"""Agents trained on our Gymnasium env as harness policies: plan and control actions, hand-checked
kinematics, bad actions named, and a closed-loop episode through the runner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.env import ClosedLoopEnv
from envs.trajectory import InvalidActionError
from eval.policies.adapter import GymAgentPolicy, control_to_waypoints
from eval.rollout import rollout


def test_holding_no_control_drives_straight_at_the_current_speed():
    wp = control_to_waypoints(10.0, 0.0, 0.0, 5.0)
    np.testing.assert_allclose(wp, np.stack([10.0 * 0.5 * np.arange(1, 7), np.zeros(6)], 1), atol=1e-9)


def test_braking_to_rest_stops_where_the_kinematics_say():
    wp = control_to_waypoints(4.0, -2.0, 0.0, 5.0)  # 4 m/s at -2 m/s^2: rest after 2 s, 4 m on
    np.testing.assert_allclose(wp[:, 0], [1.75, 3.0, 3.75, 4.0, 4.0, 4.0], atol=1e-9)


def test_a_held_steering_angle_drives_the_bicycles_circle():
    # centre-referenced bicycle: tan(beta) = tan(delta) / 2, yaw rate = v sin(beta) / (L / 2);
    # the centre moves on a circle of radius (L / 2) / sin(beta)
    v, delta, length = 5.0, 0.2, 5.0
    beta = math.atan(0.5 * math.tan(delta))
    radius = 0.5 * length / math.sin(beta)
    wp = control_to_waypoints(v, 0.0, delta, length)
    centre = np.array([-radius * math.sin(beta), radius * math.cos(beta)])  # left of the start, rotated by beta
    # midpoint steps of 0.1 s: on the circle to within a millimetre over the 3 s
    np.testing.assert_allclose(np.linalg.norm(wp - centre, axis=1), radius, atol=1e-3)
    assert np.all(np.diff(np.arctan2(wp[:, 1] - centre[1], wp[:, 0] - centre[0])) > 0)  # counter-clockwise: left


def test_bad_actions_are_refused_with_the_agents_name():
    obs = {"ego_status": np.array([10.0, 0, 0, 5.0, 2.0], np.float32)}
    with pytest.raises(InvalidActionError, match="ppo: a trajectory action has 12 numbers"):
        GymAgentPolicy(lambda o: np.zeros(5), name="ppo").act(obs)
    with pytest.raises(InvalidActionError, match="ppo's action"):
        GymAgentPolicy(lambda o: np.full(12, np.nan), name="ppo").act(obs)
    with pytest.raises(InvalidActionError, match=r"control action \[1.0, 2.0\] outside"):
        GymAgentPolicy(lambda o: np.array([1.0, 2.0]), action_mode="control", name="ppo").act(obs)
    with pytest.raises(ValueError, match="action_mode"):
        GymAgentPolicy(lambda o: o, action_mode="steer")


def test_an_agent_of_the_env_drives_a_closed_loop_episode_in_either_action_mode():
    env = ClosedLoopEnv("merge")
    straight = GymAgentPolicy(lambda o: np.stack([2.0 * np.arange(1, 7), np.zeros(6)], 1).ravel(), name="plan-agent")
    gentle = GymAgentPolicy(lambda o: np.array([0.5, 0.0], np.float32), action_mode="control", name="control-agent")
    for policy in (straight, gentle):
        result = rollout(env, policy, seed=0)
        assert result.end_reason != "error", result.error
        assert result.steps > 5 and result.log.ego_speed_mps.max() > 1.0
    env.close()
