"""Pseudo-simulation (NAVSIM v1 PDM score) on hand-built logs: the formula, EP's small-progress rule, a plan
that leaves the road, a plan into a stopped car, the expert's own future, and a plan that stops."""

import math

import numpy as np
import pytest

from envs.factory import EgoVehicleModel
from eval.metrics.closed_loop.common import STOPPED_SPEED_MPS
from eval.pseudo_sim import (
    PSEUDO_SIM_COLUMNS,
    ego_progress,
    pdm_score,
    pseudo_sim_columns,
    score_plans,
    simulate_plan,
)
from tests.eval.metrics.log_builder import make_log, moving_agent, straight_ego

VEHICLE = EgoVehicleModel(wheelbase_m=2.8, max_speed_mps=40.0)
SPEED = 10.0
TICKS = 61  # 6 s at 10 Hz: frames at 0 and 0.5 s have their 3 s of log
T_PLAN = 0.5 * np.arange(1, 7)


def expert_log(agents=()):
    xy, speed = straight_ego(0.0, SPEED, TICKS)
    return make_log(xy, speed, agents=agents)


def straight_plan(speed=SPEED, lateral_m=0.0):
    return np.stack([speed * T_PLAN, lateral_m * T_PLAN / T_PLAN[-1]], -1)


def test_the_formula_and_the_small_progress_rule():
    assert pdm_score(1, 1, 1, 1, 1) == 1.0
    assert pdm_score(1, 1, 1, 0.5, 0) == pytest.approx((5 + 2.5) / 12)
    assert pdm_score(0.5, 1, 1, 1, 1) == 0.5 and pdm_score(1, 0, 1, 1, 1) == 0.0
    assert ego_progress(3.0, 10.0, 1.0) == pytest.approx(0.3)
    assert ego_progress(12.0, 10.0, 1.0) == 1.0  # more than the reference is 1
    assert ego_progress(2.0, 4.0, 1.0) == 1.0  # both under 5 m: the small-progress rule gives 1
    assert ego_progress(4.0, 4.9, 0.0) == 0.0  # ... unless the multipliers are 0
    assert ego_progress(-1.0, 10.0, 1.0) == 0.0  # backwards is no progress


def test_the_expert_own_future_scores_one():
    log = expert_log()
    scores = score_plans(log, np.array([0, 5, 40]), np.stack([straight_plan()] * 3), VEHICLE)
    assert scores[2] is None  # 4 s into a 6 s log: no 3 s left
    for s in scores[:2]:
        assert (s.nc, s.dac, s.ttc, s.comfort) == (1.0, 1.0, 1.0, 1.0)
        assert s.reference_progress_m == pytest.approx(30.0)
        assert s.progress_m == pytest.approx(30.0, abs=0.5) and s.ep == pytest.approx(1.0, abs=0.02)
        assert s.pdms == pytest.approx(1.0, abs=0.01)
    cols = pseudo_sim_columns(scores)
    assert set(cols) == set(PSEUDO_SIM_COLUMNS) and cols["pdms_frames"] == 2.0


def test_a_plan_that_leaves_the_road_scores_zero():
    # the road is 20 m wide (y in [-10, 10]); the plan ends 25 m to the left
    (s,) = score_plans(expert_log(), np.array([0]), straight_plan(lateral_m=25.0)[None], VEHICLE)
    assert s.dac == 0.0 and s.pdms == 0.0 and s.ep == 0.0


def test_a_plan_into_a_stopped_car_is_an_at_fault_collision():
    parked = moving_agent(20.0, 0.0, TICKS)  # stopped 20 m ahead in the ego's lane
    assert np.linalg.norm(parked.velocities_xy_mps[0]) <= STOPPED_SPEED_MPS
    (s,) = score_plans(expert_log((parked,)), np.array([0]), straight_plan()[None], VEHICLE)
    assert s.nc == 0.0 and s.pdms == 0.0
    # a plan that stops short of it does not collide, but makes no progress against the expert's 30 m
    (stop,) = score_plans(expert_log((parked,)), np.array([0]), np.zeros((1, 6, 2)), VEHICLE)
    assert stop.nc == 1.0 and stop.dac == 1.0 and stop.ep < 0.35


def test_the_stretch_is_the_log_with_the_ego_replaced():
    far = moving_agent(400.0, 0.0, TICKS)  # never near: left out of the stretch
    near = moving_agent(30.0, 5.0, TICKS, velocity_xy_mps=(10.0, 0.0))
    log = expert_log((far, near))
    stretch = simulate_plan(log, 5, straight_plan(), VEHICLE, 30)
    assert stretch.num_ticks == 31 and stretch.time_s[0] == 0.0 and stretch.time_s[-1] == pytest.approx(3.0)
    assert np.allclose(stretch.ego_boxes[0], log.ego_boxes[5])  # starts from the logged state
    assert list(stretch.agent_ids) == [log.agent_ids[1]]
    np.testing.assert_array_equal(stretch.agent_boxes[:, 0], log.agent_boxes[5:36, 1])
    with pytest.raises(ValueError, match="runs past"):
        simulate_plan(log, 40, straight_plan(), VEHICLE, 30)


def test_no_scored_frame_gives_nan_columns():
    cols = pseudo_sim_columns([None, None])
    assert cols["pdms_frames"] == 0.0 and math.isnan(cols["pdms"]) and math.isnan(cols["pdms_ep"])
