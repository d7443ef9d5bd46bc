"""Contracts every simulator backend and every registered policy must keep. A new backend (a scenario
of its simulator in `BACKEND_SCENARIOS`) or a new built-in policy gets these tests for free."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from envs.env import ClosedLoopEnv, EnvConfig
from envs.factory import make_backend
from envs.geometry import world_to_ego
from envs.observation import ObservationConfig
from eval.policies import POLICIES, make_policy
from scenarios.catalog import all_scenarios, get_scenario

BACKEND_SCENARIOS = {"highway-env": "merge", "sumo": "sumo-merge-light"}  # a small scenario per simulator
TICKS = 15


def test_every_simulator_has_a_contract_scenario():
    assert {spec.simulator for spec in all_scenarios().values()} == set(BACKEND_SCENARIOS)
    assert all(get_scenario(s).simulator == sim for sim, s in BACKEND_SCENARIOS.items())


def drive(backend, seed: int, ticks: int = TICKS):
    """Reset, hold a gentle control, and record (ego state, agents snapshot) per tick."""
    backend.reset(seed)
    backend.set_ego_control(0.5, 0.0)
    states = []
    for _ in range(ticks):
        backend.tick()
        states.append((backend.ego_state(), backend.agents()))
    return states


@pytest.fixture(scope="module", params=sorted(BACKEND_SCENARIOS))
def backend(request):
    b = make_backend(get_scenario(BACKEND_SCENARIOS[request.param]))
    yield b
    b.close()


def test_the_same_seed_gives_the_same_scene(backend):
    a, b = drive(backend, 3), drive(backend, 3)
    for (ea, aa), (eb, ab) in zip(a, b):
        np.testing.assert_array_equal(ea.box, eb.box)
        np.testing.assert_array_equal(aa.ids, ab.ids)
        np.testing.assert_array_equal(aa.boxes, ab.boxes)


def test_agent_ids_are_stable_and_agents_move_continuously(backend):
    states = drive(backend, 1)
    dt = backend.sim_dt_s
    for (_, before), (_, after) in zip(states, states[1:]):
        common = np.intersect1d(before.ids, after.ids)
        assert len(common) > 0
        i = {k: j for j, k in enumerate(before.ids.tolist())}
        j = {k: m for m, k in enumerate(after.ids.tolist())}
        for agent in common.tolist():
            moved = np.linalg.norm(after.boxes[j[agent], :2] - before.boxes[i[agent], :2])
            assert moved <= 40.0 * dt + 0.5, (agent, moved)  # an id is one car: no jumps between ticks


def test_the_frame_is_right_handed_and_the_ego_moves_along_its_heading(backend):
    states = drive(backend, 0)
    (e0, _), (e1, _) = states[4], states[5]
    step = e1.xy - e0.xy
    heading = np.array([np.cos(e0.yaw_rad), np.sin(e0.yaw_rad)])
    assert step @ heading > 0.9 * np.linalg.norm(step) > 0  # forward is along +yaw
    # +y of the ego frame is the ego's left: a point 90 deg counter-clockwise of the heading
    left = e0.xy + 3.0 * np.array([-np.sin(e0.yaw_rad), np.cos(e0.yaw_rad)])
    np.testing.assert_allclose(world_to_ego(left, e0.xy, e0.yaw_rad), [0.0, 3.0], atol=1e-9)


def test_traffic_switches_off_for_replay_and_the_episode_is_otherwise_the_same(backend):
    with_traffic = drive(backend, 2, ticks=3)
    backend.set_traffic_enabled(False)
    try:
        without = drive(backend, 2, ticks=TICKS)
    finally:
        backend.set_traffic_enabled(True)
    assert all(len(agents.ids) == 0 for _, agents in without)
    np.testing.assert_allclose(without[0][0].box, with_traffic[0][0].box, atol=1e-6)  # same ego start


def test_the_map_has_a_drivable_area_under_the_ego_and_along_the_route(backend):
    backend.reset(0)
    area = backend.static_map().drivable_area
    assert not area.is_empty and area.area > 100.0
    ego = backend.ego_state()
    assert area.covers(shapely.Point(ego.x_m, ego.y_m))
    route = shapely.LineString(backend.route().points_xy_m)
    assert area.buffer(0.5).covers(route)


# ------------------------------------------------------------------ policies
POLICY_SCENARIOS = ("merge", "sumo-merge-light")


@pytest.fixture(scope="module")
def observations():
    out = {}
    for scenario in POLICY_SCENARIOS:  # with the bird's-eye raster, for the policies that read it
        env = ClosedLoopEnv(scenario, EnvConfig(observation=ObservationConfig(bev_raster=True)))
        obs, _ = env.reset(seed=0)
        obs, *_ = env.step(np.stack([5.0 * 0.5 * np.arange(1, 7), np.zeros(6)], 1))  # a frame with history
        out[scenario] = (env, obs)
    yield out
    for env, _ in out.values():
        env.close()


@pytest.mark.parametrize("name", sorted(POLICIES))
@pytest.mark.parametrize("scenario", POLICY_SCENARIOS)
def test_every_policy_plans_finite_waypoints_and_the_same_plan_for_the_same_seed(name, scenario, observations):
    env, obs = observations[scenario]
    plans = []
    for _ in range(2):
        policy = make_policy(name)
        if POLICIES[name].privileged:
            policy.attach(env)
        policy.reset(7)
        plans.append(policy.act(obs).waypoints_xy_m)
    assert plans[0].shape == (6, 2) and np.isfinite(plans[0]).all()
    np.testing.assert_array_equal(plans[0], plans[1])


def test_every_simulator_declares_its_capabilities_and_the_runner_asks_for_them(monkeypatch):
    from dataclasses import replace

    from envs import factory
    from eval.runner import NON_REACTIVE, applicable

    assert set(factory.CAPABILITIES) == set(BACKEND_SCENARIOS)
    assert not applicable("expert", "sumo-merge-light", NON_REACTIVE)  # SUMO's expert is its own driver
    assert applicable("expert", "merge", NON_REACTIVE)
    # the capability decides, not the simulator's name
    monkeypatch.setitem(factory.CAPABILITIES, "sumo", replace(factory.CAPABILITIES["sumo"], expert_is_autopilot=False))
    assert applicable("expert", "sumo-merge-light", NON_REACTIVE)
    with pytest.raises(ValueError, match="unknown simulator 'carla'"):
        factory.capabilities("carla")
