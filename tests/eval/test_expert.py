"""The privileged expert in real highway-env episodes, and the trajectory tracker it drives through."""

import dataclasses

import numpy as np
import pytest

from envs.controller import TrajectoryController
from envs.env import ClosedLoopEnv
from envs.geometry import world_to_ego
from envs.scene import EgoState
from envs.sumo.kinematics import BicycleState, bicycle_step
from envs.trajectory import PLAN_DT_S, PLAN_STEPS
from eval.metrics.closed_loop import compute_closed_loop_metrics
from eval.policies import make_policy
from eval.rollout import rollout
from scenarios.catalog import get_scenario

EPISODE_S = 10.0


@pytest.mark.parametrize("scenario, seed, min_progress_m", [("merge", 0, 100.0), ("intersection", 1, 15.0)])
def test_expert_drives_without_fault(scenario, seed, min_progress_m):
    env = ClosedLoopEnv(dataclasses.replace(get_scenario(scenario), duration_s=EPISODE_S))
    result = rollout(env, make_policy("expert"), seed)
    env.close()
    assert result.log is not None, result.error
    metrics = compute_closed_loop_metrics(result.log, None)
    assert metrics["collisions_at_fault"] == 0
    assert metrics["ego_progress_m"] > min_progress_m


WHEELBASE_M = 5.0
DT_S = 0.1
TICKS_PER_PLAN = round(PLAN_DT_S / DT_S)


def _ego(state: BicycleState) -> EgoState:
    return EgoState(state.x_m, state.y_m, state.yaw_rad, state.speed_mps, state.acceleration_mps2,
                    state.yaw_rate_radps, length_m=5.0, width_m=2.0)


def _track(plan_world, state: BicycleState, seconds: float) -> list[BicycleState]:
    """Replan every 0.5 s with `plan_world(state)` ((6, 2) world waypoints) and drive the bicycle."""
    controller = TrajectoryController(WHEELBASE_M)
    states = [state]
    for tick in range(round(seconds / DT_S)):
        ego = _ego(state)
        if tick % TICKS_PER_PLAN == 0:
            controller.set_plan(world_to_ego(plan_world(state), ego.xy, ego.yaw_rad), ego, tick * DT_S)
        accel, steer = controller.control(ego, tick * DT_S, DT_S)
        state = bicycle_step(state, accel, steer, DT_S, WHEELBASE_M, max_speed_mps=50.0)
        states.append(state)
    return states


def test_tracker_reaches_the_speed_of_a_straight_plan():
    speed = 12.0
    t = PLAN_DT_S * np.arange(1, PLAN_STEPS + 1)

    def plan(state):  # straight along the x axis at `speed`, from where the ego is
        return np.stack([state.x_m + speed * t, np.zeros(PLAN_STEPS)], axis=1)

    states = _track(plan, BicycleState(0.0, 0.0, 0.0, 6.0), seconds=8.0)
    assert abs(states[-1].speed_mps - speed) < 0.3
    assert max(abs(s.y_m) for s in states) < 0.05
    assert max(abs(s.acceleration_mps2) for s in states) <= 3.0 + 1e-9  # within the actuator's limits


def test_tracker_follows_a_gentle_left_curve():
    radius, speed = 60.0, 8.0
    t = PLAN_DT_S * np.arange(1, PLAN_STEPS + 1)

    def plan(state):  # along the circle x = R sin(a), y = R (1 - cos(a)), from the ego's angle on it
        start = np.arctan2(state.x_m, radius - state.y_m)
        angle = start + speed * t / radius
        return np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle))], axis=1)

    states = _track(plan, BicycleState(0.0, 0.0, 0.0, speed), seconds=6.0)
    end = states[-1]
    assert end.yaw_rad > 0.5 and end.y_m > 10.0  # turned left, about 48 m along the curve
    assert abs(np.hypot(end.x_m, radius - end.y_m) - radius) < 0.3  # on the curve


@pytest.mark.parametrize("scenario, seed, seconds", [
    ("merge", 202, 9.0),  # the on-ramp car is steered into the ego's lane where its acceleration lane ends
    ("highway-dense", 233, 3.0),  # spawned 8 m behind a leader that brakes at 6 m/s^2 for its own leader
    ("intersection-dense", 293, 12.0),  # crept into the junction, then into a car crossing it
])
def test_expert_has_no_at_fault_collision_where_it_once_had(scenario, seed, seconds):
    """Seeds from the expert's tuning range (200-299) on which the expert before these fixes collided at
    fault (at 7.5 s, 1.4 s and 10.3 s)."""
    env = ClosedLoopEnv(dataclasses.replace(get_scenario(scenario), duration_s=seconds))
    result = rollout(env, make_policy("expert"), seed)
    env.close()
    assert result.log is not None, result.error
    assert compute_closed_loop_metrics(result.log, None)["collisions_at_fault"] == 0


@pytest.mark.parametrize("seed, terminal_stop_check", [(108, False), (102, True), (108, True)])
def test_expert_stops_behind_a_lead_car_braking_hard(seed, terminal_stop_check):
    """lead-brake seeds of the tuning range (100-109) where the expert ran into the braking car. At 7.3 and
    7.6 m/s^2 it took the car for a sliding wreck (its mean speed over the last history frame lay 2 m/s
    above its speed now) and ignored its braking; fixed, it still hits it on seed 102 unless a proposal
    must leave room to stop beyond the plan's 3 s (`terminal_stop_check`, off by default)."""
    env = ClosedLoopEnv(dataclasses.replace(get_scenario("lead-brake"), duration_s=9.0))
    result = rollout(env, make_policy("expert", terminal_stop_check=terminal_stop_check), seed)
    assert result.log is not None, result.error
    assert compute_closed_loop_metrics(result.log, None)["collisions_at_fault"] == 0
    assert env.backend.scenario_parameters()["deceleration_mps2"] > 7.0


def _merging_expert(headway_s: float = 0.5):
    from eval.policies.expert import ExpertPolicy

    return ExpertPolicy(use_autopilot=False, merge_headway_s=headway_s)


def _ego_at(speed_mps: float) -> EgoState:
    return EgoState(0.0, 0.0, 0.0, speed_mps, 0.0, 0.0, length_m=5.0, width_m=2.0)


AGENT_SIZE_M = np.array([5.0, 2.0])  # length, width


@pytest.mark.parametrize("t_in, conflict", [(3.2, False), (3.1, True)])
def test_merging_ahead_from_rest_needs_the_headway_and_the_followers_braking(t_in, conflict):
    """Ego at rest (it starts at 3 m/s, speeding up at 1.5 m/s^2), 4.5 m from an agent at 10 m/s that joins
    its path. Its front is in after (sqrt(3^2 + 2 1.5 4.5) - 3) / 1.5 = 1.162 s, its rear (4.5 + 5 + 2 m)
    after (sqrt(43.5) - 3) / 1.5 = 2.397 s at 6.596 m/s; the agent closes (10 - 6.596)^2 / (2 * 2) = 2.898 m
    braking to that speed, 0.290 s at 10 m/s. Ahead: t_in >= 2.397 + 0.5 + 0.290 = 3.187 s. Behind it can
    not be: its rear passes at t_in + 0.7 s, after the ego's front is in."""
    expert = _merging_expert()
    assert expert._merge_conflict(10.0, t_in, 4.5, _ego_at(0.0), AGENT_SIZE_M) is conflict


@pytest.mark.parametrize("t_in, conflict", [(1.0, False), (1.4, True)])
def test_merging_behind_needs_the_agents_rear_past_by_the_headway(t_in, conflict):
    """Ego at 10 m/s, 30 m before an agent at 10 m/s that joins its path: its front is in after
    (sqrt(10^2 + 2 1.5 30) - 10) / 1.5 = 2.523 s; the agent's rear (5 + 2 m at 10 m/s) is past 0.7 s after it
    is in: behind if t_in + 0.7 + 0.5 <= 2.523, t_in <= 1.323 s. Ahead would need t_in >= 3.517 s (its rear
    in after 37 m, 3.017 s, at 14.5 m/s, faster than the agent)."""
    expert = _merging_expert()
    assert expert._merge_conflict(10.0, t_in, 30.0, _ego_at(10.0), AGENT_SIZE_M) is conflict


def test_the_merge_rule_is_an_option_off_by_default():
    assert make_policy("expert").config.merge_headway_s is None
    assert make_policy("expert", merge_headway_s=0.5).config.merge_headway_s == 0.5
    with pytest.raises(ValueError, match="merge_headway_s"):
        make_policy("expert", merge_headway_s=-1.0)


def test_merging_enters_a_dense_roundabout_where_crossing_gap_acceptance_waits():
    """Our planner on SUMO (validation seed 133): ring traffic that passes the entry goes on along the ego's
    path, so the crossing rule waits for it to leave a corridor it never leaves and the ego stands at the
    entry; merging with it (headway 0.5 s), the ego enters the ring, without an at-fault collision."""
    progress = {}
    for headway in (None, 0.5):
        env = ClosedLoopEnv(dataclasses.replace(get_scenario("sumo-roundabout-dense"), duration_s=35.0))
        options = {"use_autopilot": False} | ({"merge_headway_s": headway} if headway is not None else {})
        result = rollout(env, make_policy("expert", **options), 133)
        env.close()
        assert result.log is not None, result.error
        metrics = compute_closed_loop_metrics(result.log, None)
        assert metrics["collisions_at_fault"] == 0
        progress[headway] = metrics["ego_progress_m"]
    assert progress[None] < 120.0 < 150.0 < progress[0.5]


@pytest.mark.parametrize("lane_change_heading_rad, at_fault", [(None, 1), (0.087, 0)])
def test_a_lane_change_hypothesis_sees_the_cut_in_it_missed(lane_change_heading_rad, at_fault):
    """cut-in seed 103 (tuning range): 0.2 s after the onset the cutter heads 11.8 degrees towards the ego's
    lane but is still within 1 m and 20 degrees of its own lane, so lane-following alone predicts it stays
    there and the expert brakes too late; predicted straight along its heading as well, it does not."""
    env = ClosedLoopEnv("cut-in")
    result = rollout(env, make_policy("expert", lane_change_heading_rad=lane_change_heading_rad), 103)
    assert result.log is not None, result.error
    assert compute_closed_loop_metrics(result.log, None)["collisions_at_fault"] == at_fault


def test_an_agent_heading_off_its_lane_is_also_predicted_straight_on():
    import shapely

    from envs.scene import AgentsSnapshot, MapElementType, MapPolyline, StaticMap
    from eval.policies.agent_prediction import RoadMap

    lane = MapPolyline(MapElementType.CENTERLINE, np.array([[0.0, 0.0], [200.0, 0.0]]), "lane0", lane_width_m=4.0)
    road = RoadMap(StaticMap((lane,), shapely.box(0.0, -10.0, 200.0, 10.0)), 8.0, np.pi / 4)
    yaw = np.deg2rad([10.0, 2.0])  # one changing lanes, one wobbling along its lane
    boxes = np.array([[50.0, 0.5, yaw[0], 5.0, 2.0], [80.0, -0.3, yaw[1], 5.0, 2.0]])
    agents = AgentsSnapshot(np.array([1, 2]), np.zeros(2, dtype=np.int64), boxes, np.zeros((2, 2)))
    times = np.array([1.0, 2.0])
    travelled = np.array([[10.0, 20.0], [10.0, 20.0]])
    speed = np.full((2, 2), 10.0)
    args = (agents, np.ones(2, bool), times, travelled, speed, np.pi / 9, 1.0, 4)
    plain, with_it = road.lane_futures(*args), road.lane_futures(*args, lane_change_heading_rad=np.deg2rad(5.0))
    assert [len(h) for h in plain] == [1, 1] and [len(h) for h in with_it] == [2, 1]
    np.testing.assert_allclose(with_it[0][0], plain[0][0])  # the lane's hypothesis stays as it was
    straight = with_it[0][1]  # 10 and 20 m along 10 degrees from (50, 0.5), yaw held, the given speed
    np.testing.assert_allclose(straight[:, :2], [[50 + 10 * np.cos(yaw[0]), 0.5 + 10 * np.sin(yaw[0])],
                                                 [50 + 20 * np.cos(yaw[0]), 0.5 + 20 * np.sin(yaw[0])]])
    np.testing.assert_allclose(straight[:, 2:], [[yaw[0], 10.0], [yaw[0], 10.0]])


def test_the_lane_change_hypothesis_is_an_option_off_by_default():
    assert make_policy("expert").config.lane_change_heading_rad is None
    assert make_policy("expert", lane_change_heading_rad=0.087).config.lane_change_heading_rad == 0.087
    for bad in (0.0, -0.1, 0.5):  # at most lane_match_heading_rad (20 degrees): beyond it no agent is on a lane
        with pytest.raises(ValueError, match="lane_change_heading_rad"):
            make_policy("expert", lane_change_heading_rad=bad)
