"""The tracker drives a curved plan on the arc it plans, for both forms of the ego's bicycle
(`envs.sumo.kinematics`): the centre that slips (highway-env) and the centre that moves along its heading
(SUMO, as SUMO moves its own vehicles). The plan is sent afresh every 0.5 s from where the ego is, as a
policy sends it, and shaped as that simulator's expert drives: on SUMO the future leaves along the
heading, under slip it leaves along the centre's velocity."""

import math

import numpy as np
import pytest

from envs.controller import TrajectoryController
from envs.env import ClosedLoopEnv
from envs.factory import ego_vehicle_model
from envs.scene import EgoState
from envs.sumo.kinematics import BicycleState, bicycle_step
from envs.trajectory import PLAN_DT_S, PLAN_STEPS
from scenarios.catalog import get_scenario

WHEELBASE_M, DT_S, SPEED_MPS = 2.8, 0.1, 8.0
TICKS_PER_PLAN = round(PLAN_DT_S / DT_S)


def arc_plan(radius_m: float, start_angle_rad: float = 0.0) -> np.ndarray:
    """(6, 2) ego-frame waypoints on a left circle of `radius_m` at SPEED_MPS, leaving the ego at
    `start_angle_rad` to its heading."""
    s = SPEED_MPS * PLAN_DT_S * np.arange(1, PLAN_STEPS + 1)
    arc = np.stack([radius_m * np.sin(s / radius_m), radius_m * (1 - np.cos(s / radius_m))], axis=1)
    c, si = math.cos(start_angle_rad), math.sin(start_angle_rad)
    return arc @ np.array([[c, si], [-si, c]])


def driven_radius(radius_m: float, centre_slips: bool, start_angle_rad: float = 0.0, ticks: int = 150) -> float:
    """The radius the ego drives after the first 5 s, when every 0.5 s it is sent `arc_plan` again."""
    controller = TrajectoryController(WHEELBASE_M, centre_slips=centre_slips)
    state = BicycleState(0.0, 0.0, 0.0, SPEED_MPS)
    yaws, xy = [], []
    for tick in range(ticks):
        ego = EgoState(state.x_m, state.y_m, state.yaw_rad, state.speed_mps, 0.0, 0.0, 4.5, 1.8)
        if tick % TICKS_PER_PLAN == 0:
            controller.set_plan(arc_plan(radius_m, start_angle_rad), ego, tick * DT_S)
        accel, steer = controller.control(ego, tick * DT_S, DT_S)
        state = bicycle_step(state, accel, steer, DT_S, WHEELBASE_M, 40.0, centre_slips)
        yaws.append(state.yaw_rad)
        xy.append((state.x_m, state.y_m))
    yaws, xy = np.unwrap(yaws)[50:], np.array(xy)[50:]
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum() / (yaws[-1] - yaws[0]))


@pytest.mark.parametrize("radius_m", [15.0, 27.0, 50.0])
def test_sumo_form_drives_a_plan_that_leaves_along_the_heading_on_its_arc(radius_m):
    # Replanning every 0.5 s with the actuator's reaction gives about 7 % tighter, never wider.
    assert 0.9 * radius_m < driven_radius(radius_m, centre_slips=False) <= radius_m


@pytest.mark.parametrize("radius_m", [15.0, 27.0, 50.0])
def test_slipping_form_drives_a_plan_that_leaves_along_the_velocity_on_its_arc(radius_m):
    beta = math.asin(WHEELBASE_M / (2 * radius_m))  # the centre's slip angle on that circle
    assert 0.9 * radius_m < driven_radius(radius_m, centre_slips=True, start_angle_rad=beta) <= 1.02 * radius_m


def test_the_slipping_form_would_drive_sumo_shaped_plans_wide():
    """Why SUMO's ego does not slip: a plan that leaves along the heading, as SUMO's driver's future
    does, is driven on a circle about 1.3 times wider by the slipping bicycle."""
    assert driven_radius(27.0, centre_slips=True) > 1.25 * 27.0


def test_no_slip_bicycle_moves_along_its_heading_at_v_tan_delta_over_l():
    s = BicycleState(0.0, 0.0, 0.0, 10.0)
    for _ in range(10):
        prev = s
        s = bicycle_step(s, 0.0, 0.1, DT_S, WHEELBASE_M, 40.0, centre_slips=False)
    assert s.yaw_rate_radps == pytest.approx(10.0 * math.tan(0.1) / WHEELBASE_M)
    step = np.array([s.x_m - prev.x_m, s.y_m - prev.y_m])
    mid_heading = 0.5 * (s.yaw_rad + prev.yaw_rad)
    assert math.atan2(step[1], step[0]) == pytest.approx(mid_heading, abs=1e-12)


def test_sumo_ego_on_a_real_network_drives_the_planned_arc():
    """The real SUMO backend, an arc sent every planning step: the driven radius is the planned one."""
    spec = get_scenario("sumo-roundabout-dense")
    assert ego_vehicle_model(spec).centre_slips is False
    env = ClosedLoopEnv(spec)
    try:
        env.reset(seed=0)
        assert env.backend.ego_centre_slips is False
        yaws, xy = [], []
        for _ in range(12):
            yaws.append(env.scene.ego.yaw_rad)
            xy.append(env.scene.ego.xy)
            env.step(arc_plan(27.0))
        yaws, xy = np.unwrap(yaws)[4:], np.array(xy)[4:]
        radius = np.linalg.norm(np.diff(xy, axis=0), axis=1).sum() / (yaws[-1] - yaws[0])
        assert 0.9 * 27.0 < radius <= 1.02 * 27.0
    finally:
        env.close()
