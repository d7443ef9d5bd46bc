"""The expert planner's traffic lights: it stands before a red (or a stoppable yellow) stop line on its path
and does not yield to traffic that a red light holds. Hand-built scenes on a straight road along +x (the
junction's internal lanes, ids ':...', start at the stop line x = 30 m), then a real SUMO episode."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from envs.env import ClosedLoopEnv
from envs.geometry import polyline_arclength
from envs.scene import (
    HISTORY_FRAMES,
    AgentsInRange,
    AgentsSnapshot,
    Command,
    EgoState,
    MapElementsInRange,
    MapElementType,
    Route,
    SceneFrame,
    TrafficLight,
)
from eval.metrics.closed_loop import compute_closed_loop_metrics
from eval.policies import make_policy
from eval.policies.expert import ExpertConfig, ExpertPolicy
from eval.rollout import rollout
from scenarios.catalog import get_scenario

EGO_LENGTH_M = 4.5
STOP_LINE_M = 30.0
RED, YELLOW, GREEN = int(TrafficLight.RED), int(TrafficLight.YELLOW), int(TrafficLight.GREEN)


def _line(x0: float, x1: float, y0: float = 0.0, y1: float | None = None, n: int = 20) -> np.ndarray:
    y1 = y0 if y1 is None else y1
    return np.stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)], axis=1)


def _scene(elements: list[tuple[str, np.ndarray, int]], ego_x_m: float = 0.0, speed_mps: float = 10.0,
           agents: AgentsSnapshot | None = None) -> SceneFrame:
    """A scene on the road y = 0 along +x with the given centerlines (id, points (P, 2), TrafficLight)."""
    agents = AgentsSnapshot.empty() if agents is None else agents
    ego = EgoState(ego_x_m, 0.0, 0.0, speed_mps, 0.0, 0.0, EGO_LENGTH_M, 1.8)
    route = _line(-100.0, 300.0, n=401)
    none = AgentsInRange(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 5)), np.zeros((0, 2)),
                         np.zeros((0, HISTORY_FRAMES, 5)), np.zeros((0, HISTORY_FRAMES), bool))
    return SceneFrame(
        time_s=0.0, ego=ego, ego_history_boxes=np.zeros((HISTORY_FRAMES, 5)),
        ego_history_speeds_mps=np.zeros(HISTORY_FRAMES), ego_history_valid=np.zeros(HISTORY_FRAMES, bool),
        agents=none,
        map_elements=MapElementsInRange(
            types=np.full(len(elements), int(MapElementType.CENTERLINE), np.int64),
            points_xy_m=np.stack([p for _, p, _ in elements]) if elements else np.zeros((0, 20, 2)),
            element_ids=tuple(i for i, _, _ in elements),
            traffic_lights=np.array([light for _, _, light in elements], np.int64)),
        route=Route(route, 400.0), route_progress_m=ego_x_m + 100.0, command=Command.STRAIGHT,
        speed_limit_mps=15.0, perception_range_m=51.2, all_agents=agents)


def _stops(scene: SceneFrame) -> list[float]:
    expert = ExpertPolicy()
    path = expert._path_ahead(scene)
    return [gap for gap, _, _ in expert._signal_stops(scene, path, polyline_arclength(path))]


INCOMING = ("in_0", _line(-40.0, STOP_LINE_M))
STRAIGHT = (":J_0_0", _line(STOP_LINE_M, STOP_LINE_M + 15.0))


@pytest.mark.parametrize("light, stops", [(RED, [STOP_LINE_M - EGO_LENGTH_M / 2]), (GREEN, []),
                                          (int(TrafficLight.NONE), [])])
def test_a_red_internal_lane_on_the_path_is_a_standing_leader_at_its_start(light, stops):
    # The incoming lane holds the same state (envs.sumo.backend.traffic_lights) but is not read: it ends at
    # the same line, its start lies behind the ego.
    scene = _scene([(*INCOMING, light), (*STRAIGHT, light)])
    assert _stops(scene) == pytest.approx(stops)


def test_the_incoming_lane_ahead_is_not_the_stop_line():
    # the ego on the road before it: the incoming lane starts 20 m ahead and holds the route link's red
    scene = _scene([(*INCOMING, RED), (*STRAIGHT, RED)], ego_x_m=-60.0)
    assert _stops(scene) == [pytest.approx(STOP_LINE_M + 60.0 - EGO_LENGTH_M / 2)]


@pytest.mark.parametrize("speed_mps, stands", [(10.0, True), (12.0, False)])
def test_yellow_stops_only_where_the_ego_can_stop_comfortably(speed_mps, stands):
    # front 27.75 m from the line; at 2 m/s^2 the ego stops in 25.0 m from 10 m/s, 36.0 m from 12 m/s
    scene = _scene([(*STRAIGHT, YELLOW)], speed_mps=speed_mps)
    assert _stops(scene) == ([pytest.approx(STOP_LINE_M - EGO_LENGTH_M / 2)] if stands else [])


def test_a_turn_leaving_the_same_stop_line_is_not_the_paths_signal():
    # a left turn's internal lane: from the line, 5 m to the left of the straight path at its end
    left = (":J_0_1", _line(STOP_LINE_M, STOP_LINE_M + 10.0, 0.0, 5.0), RED)
    assert _stops(_scene([left, (*STRAIGHT, GREEN)])) == []
    assert len(_stops(_scene([left, (*STRAIGHT, RED)]))) == 1


def test_a_lane_just_off_the_path_and_one_against_it_are_not_read():
    beside = (":J_1_0", _line(STOP_LINE_M, STOP_LINE_M + 15.0, 1.1, 1.1), RED)  # 1.1 m across: another lane
    against = (":J_2_0", _line(STOP_LINE_M + 15.0, STOP_LINE_M), RED)  # the oncoming direction
    near = (":J_3_0", _line(STOP_LINE_M, STOP_LINE_M + 15.0, 0.9, 0.9), RED)  # 0.9 m across: the path's
    assert _stops(_scene([beside, against])) == []
    assert len(_stops(_scene([near]))) == 1


def test_past_the_stop_line_the_ego_clears_the_junction_even_where_its_link_goes_on_red():
    # the link runs over two internal lanes, both holding its state; the ego's front is past the line
    second = (":J_0_2", _line(STOP_LINE_M + 15.0, STOP_LINE_M + 25.0), RED)
    assert _stops(_scene([(*STRAIGHT, RED), second], ego_x_m=STOP_LINE_M - 1.0)) == []
    assert _stops(_scene([(*STRAIGHT, RED), second], ego_x_m=STOP_LINE_M - 3.0)) == [pytest.approx(0.75)]


def test_the_planned_stop_ends_before_the_red_line_and_green_drives_on():
    expert = ExpertPolicy()
    red = expert.plan(_scene([(*STRAIGHT, RED)], ego_x_m=10.0, speed_mps=5.0))
    green = expert.plan(_scene([(*STRAIGHT, GREEN)], ego_x_m=10.0, speed_mps=5.0))
    front_at_end = red[-1, 0] + EGO_LENGTH_M / 2
    assert front_at_end < STOP_LINE_M - 10.0  # ego-frame x: the line lies 20 m ahead of the centre
    assert green[-1, 0] > red[-1, 0] + 1.0
    unread = ExpertPolicy(ExpertConfig(obey_signals=False)).plan(_scene([(*STRAIGHT, RED)], ego_x_m=10.0, speed_mps=5.0))
    np.testing.assert_allclose(unread, green)


def _agents(x_m: float, y_m: float, yaw_rad: float, speed_mps: float) -> AgentsSnapshot:
    return AgentsSnapshot(np.array([7]), np.zeros(1, np.int64), np.array([[x_m, y_m, yaw_rad, 4.5, 1.8]]),
                          speed_mps * np.array([[np.cos(yaw_rad), np.sin(yaw_rad)]]))


CROSS_LANE = _line(40.0, 40.0, 60.0, 4.0)  # the cross street, heading -y, its stop line at y = 4 m


@pytest.mark.parametrize("light, y_m, yaw_rad, speed_mps, held", [
    (RED, 30.0, -np.pi / 2, 10.0, True),  # approaching its red line
    (RED, 30.0, np.pi / 2, 10.0, False),  # heading the other way: not that lane's traffic
    (RED, 30.0, 0.0, 10.0, False),  # across the lane
    (RED, 1.0, -np.pi / 2, 10.0, False),  # past the line's end: in the junction
    (RED, 5.0, -np.pi / 2, 2.0, False),  # its centre before the line, its front 1.25 m over it: going through
    (RED, 7.0, -np.pi / 2, 0.0, True),  # standing with its front 0.75 m before the line
    (YELLOW, 30.0, -np.pi / 2, 10.0, True),  # 23.75 m to the line, stops in 11.1 m at 4.5 m/s^2
    (YELLOW, 12.0, -np.pi / 2, 10.0, False),  # 5.75 m to the line: goes on through
    (GREEN, 30.0, -np.pi / 2, 10.0, False),
])
def test_traffic_a_signal_holds_before_its_line(light, y_m, yaw_rad, speed_mps, held):
    agents = _agents(40.0, y_m, yaw_rad, speed_mps)
    lanes = [(CROSS_LANE, light)] if light != GREEN else []  # `_stopping_lanes` passes only red and yellow
    assert ExpertPolicy()._held_by_signals(agents, lanes).tolist() == [held]


def test_the_ego_does_not_wait_for_cross_traffic_a_red_light_holds():
    # a car on the cross street 26 m from the path at 10 m/s: predicted across the ego's corridor in the
    # junction at x = 40 m, unless its red light holds it
    agents = _agents(40.0, 30.0, -np.pi / 2, 10.0)
    elements = [(*STRAIGHT, GREEN), ("cross_in", CROSS_LANE, RED)]
    held = ExpertPolicy().plan(_scene(elements, ego_x_m=10.0, speed_mps=8.0, agents=agents))
    yielding = ExpertPolicy().plan(_scene([(*STRAIGHT, GREEN), ("cross_in", CROSS_LANE, GREEN)], ego_x_m=10.0,
                                          speed_mps=8.0, agents=agents))
    assert held[-1, 0] > yielding[-1, 0] + 1.0


@pytest.mark.parametrize("obey_signals, violations", [(True, 0), (False, 1)])
def test_the_planner_stands_at_a_red_light_it_once_ran(obey_signals, violations):
    """sumo-grid-dense seed 136 (validation range): the planner without signals crossed a red stop line at
    about 9 s, the first junction of its route; reading them it stands there until green."""
    env = ClosedLoopEnv(dataclasses.replace(get_scenario("sumo-grid-dense"), duration_s=14.0))
    result = rollout(env, make_policy("expert", use_autopilot=False, obey_signals=obey_signals), 136)
    env.close()
    assert result.log is not None, result.error
    metrics = compute_closed_loop_metrics(result.log, None)
    assert metrics["red_light_violations"] == violations
    assert metrics["collisions_at_fault"] == 0
