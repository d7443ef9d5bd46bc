"""Backwards plans are not executed: the tracker brakes the ego to a stop instead of driving the
reversed path forwards, and leaves forward plans exactly as they were (envs.controller)."""

import numpy as np
import pytest

from envs.controller import ControllerConfig, TrajectoryController, forward_part
from envs.env import ClosedLoopEnv
from envs.geometry import world_to_ego
from envs.scene import EgoState
from envs.sumo.kinematics import BicycleState, bicycle_step
from envs.trajectory import PLAN_DT_S, PLAN_STEPS
from scenarios.spec import ScenarioSpec

T_S = PLAN_DT_S * np.arange(1, PLAN_STEPS + 1)  # waypoint times, s
ZEROS = np.zeros(PLAN_STEPS)
# A straight two-lane highway-env road with no other traffic: nothing can hit the ego while it stops.
EMPTY_ROAD = ScenarioSpec(name="empty-road", family="highway", simulator="highway-env", duration_s=30.0,
                          params={"layout": "highway", "config": {"lanes_count": 2, "vehicles_count": 0},
                                  "route_ahead_m": 700.0}, source=__file__)
# Below (max_deceleration - stop_brake_floor) / speed_gain = 3.3 m/s the stop brakes at
# 1.5 v + 1 m/s^2 instead of 6: about 0.5 m more than braking at 6 m/s^2 all the way.
LOW_SPEED_BRAKING_ALLOWANCE_M = 1.0
STILL_M = 1e-9  # "has not moved"


@pytest.fixture(scope="module")
def env():
    env = ClosedLoopEnv(EMPTY_ROAD)
    yield env
    env.close()


def _drive(env, plan, steps):
    """Send the same ego-frame plan `steps` times; the ego's (along, across, yaw, speed) after each
    step, in the frame of the ego when the first plan was sent."""
    start = env.scene.ego
    out = []
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(plan)
        assert not (terminated or truncated)
        ego = env.scene.ego
        along, across = world_to_ego(ego.xy[None], start.xy, start.yaw_rad)[0]
        out.append((along, across, ego.yaw_rad - start.yaw_rad, ego.speed_mps))
    return np.array(out)


def _bring_to_rest(env):
    for _ in range(20):
        env.step(np.zeros((PLAN_STEPS, 2)))
    assert env.scene.ego.speed_mps == 0.0


def test_plan_behind_the_moving_ego_brakes_it_to_a_stop_where_it_stays(env):
    env.reset(seed=0)
    v0 = env.scene.ego.speed_mps
    assert v0 > 10.0  # highway-env starts the ego at speed
    reverse = np.stack([-v0 * T_S, ZEROS], axis=1)  # (-k t, 0): straight back at the ego's speed
    track = _drive(env, reverse, steps=20)  # 10 s
    along, across, yaw, speed = track.T
    c = env.config.controller
    stopping_m = v0 * c.acceleration_lag_s + v0**2 / (2 * c.max_deceleration_mps2) + LOW_SPEED_BRAKING_ALLOWANCE_M
    assert np.all(np.diff(speed) <= 0.0) and np.all(speed[-6:] == 0.0)  # slows down, then 3 s at rest
    assert np.all(np.diff(along) >= 0.0)  # never reverses
    assert 0.0 < along[-1] <= stopping_m  # forwards only as far as braking takes it
    assert np.all(np.abs(across) < STILL_M) and np.all(np.abs(yaw) < STILL_M)  # never turns round


def test_plan_behind_the_ego_at_rest_leaves_it_in_place(env):
    env.reset(seed=0)
    _bring_to_rest(env)
    reverse = np.stack([-5.0 * T_S, ZEROS], axis=1)  # back at 5 m/s
    track = _drive(env, reverse, steps=6)
    assert np.all(np.abs(track[:, :3]) < STILL_M) and np.all(track[:, 3] == 0.0)


def test_plan_that_turns_back_ends_at_rest_where_it_turns():
    """One plan held for its 3 s: 1 s forwards at 10 m/s, then back. The ego (the SUMO backend's
    kinematic bicycle) stops by the turning point, 10 m ahead, and never reverses."""
    wheelbase_m, dt_s = 2.8, 0.1
    plan = np.stack([np.array([5.0, 10.0, 5.0, 0.0, -5.0, -10.0]), ZEROS], axis=1)
    turn_point_m = 10.0
    controller = TrajectoryController(wheelbase_m)
    state = BicycleState(0.0, 0.0, 0.0, 10.0)
    def ego(s):
        return EgoState(s.x_m, s.y_m, s.yaw_rad, s.speed_mps, s.acceleration_mps2, s.yaw_rate_radps, 5.0, 1.8)
    controller.set_plan(plan, ego(state), 0.0)
    xs, speeds = [state.x_m], [state.speed_mps]
    for tick in range(round(PLAN_STEPS * PLAN_DT_S / dt_s)):
        accel, steer = controller.control(ego(state), tick * dt_s, dt_s)
        state = bicycle_step(state, accel, steer, dt_s, wheelbase_m, max_speed_mps=40.0)
        xs.append(state.x_m)
        speeds.append(state.speed_mps)
    assert speeds[-1] == 0.0 and np.all(np.diff(xs) >= 0.0)
    assert turn_point_m - 1.0 < xs[-1] <= turn_point_m + ControllerConfig().min_direction_segment_m


def test_forward_plan_with_centimetre_jitter_at_rest_still_drives_off(env):
    """A learned policy's plan from standstill (ego-MLP, intersection): 0.6 m forward over 3 s with a
    6 cm step back at 1.5 s. The step back is held; the rest is driven."""
    env.reset(seed=0)
    _bring_to_rest(env)
    plan = np.array([[0.281, 0.07], [0.352, 0.13], [0.289, 0.131], [0.447, 0.157], [0.513, 0.151], [0.566, 0.256]])
    track = _drive(env, plan, steps=1)
    assert track[-1, 3] > 0.0 and track[-1, 0] > 0.0  # moving, forwards


def test_stopping_plan_with_centimetre_jitter_behind_the_origin_keeps_the_ego_at_rest(env):
    """The expert's plans at rest sit within centimetres of the origin, some just behind it."""
    env.reset(seed=0)
    _bring_to_rest(env)
    plan = np.array([[0.008, 0.001], [0.001, 0.007], [-0.03, 0.006], [-0.02, 0.005], [0.01, -0.004], [-0.01, 0.0]])
    track = _drive(env, plan, steps=4)
    assert np.all(np.abs(track[:, :3]) < STILL_M) and np.all(track[:, 3] == 0.0)


def _circle(radius_m, speed_mps, left=True):
    angle = speed_mps * T_S / radius_m
    side = 1.0 if left else -1.0
    return np.stack([radius_m * np.sin(angle), side * radius_m * (1 - np.cos(angle))], axis=1)


FORWARD_PLANS = {
    "straight": np.stack([12.0 * T_S, ZEROS], axis=1),
    "accelerating from rest": np.stack([0.5 * 2.0 * T_S**2, ZEROS], axis=1),
    "braking to rest": np.stack([np.where(T_S <= 2.0, 8.0 * T_S - 2.0 * T_S**2, 8.0), ZEROS], axis=1),  # 8 m/s, 2 m/s^2
    "left curve": _circle(60.0, 8.0),
    "right curve": _circle(25.0, 10.0, left=False),
    "turn of more than 90 degrees": _circle(8.0, 6.0),  # 129 degrees in 3 s
    "lane change": np.stack([10.0 * T_S, 3.5 / (1 + np.exp(-4.0 * (T_S - 1.5)))], axis=1),
    "at rest": np.zeros((PLAN_STEPS, 2)),
    "at rest, centimetre jitter": np.array([[0.01, 0.0], [0.005, 0.002], [-0.02, 0.01], [0.0, -0.01], [0.03, 0.0], [0.01, 0.0]]),
}


@pytest.mark.parametrize("name", sorted(FORWARD_PLANS))
def test_forward_plans_are_tracked_unchanged(name):
    plan = FORWARD_PLANS[name]
    np.testing.assert_array_equal(forward_part(plan, ControllerConfig().min_direction_segment_m), plan)


def test_backwards_waypoints_are_held_at_the_last_one_driven():
    plan = np.array([[1.0, 0.0], [2.0, 0.0], [1.5, 0.0], [2.5, 0.1], [-4.0, 0.0], [3.0, 0.1]])
    held = forward_part(plan, ControllerConfig().min_direction_segment_m)
    np.testing.assert_array_equal(held, [[1.0, 0.0], [2.0, 0.0], [2.0, 0.0], [2.5, 0.1], [2.5, 0.1], [3.0, 0.1]])
