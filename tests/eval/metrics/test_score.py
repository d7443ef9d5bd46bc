import math

import numpy as np
import pytest

from envs.scene import AgentClass
from eval.metrics import catalogue
from eval.metrics.closed_loop import METRIC_CHOICES, RedLightViolations, compute_closed_loop_metrics
from tests.eval.metrics.log_builder import make_log, moving_agent, straight_ego

KEYS = (
    "no_at_fault_collision, drivable_area_compliance, driving_direction_compliance, making_progress, progress, "
    "ttc_within_bound, speed_limit_compliance, comfort, episode_score, route_completion, driving_score, "
    "collisions_total, collisions_at_fault, collisions_at_fault_vru, collisions_per_km, time_to_first_collision_s, min_ttc_s, "
    "max_outside_drivable_m, max_wrong_way_m_per_1s, red_light_violations, distance_driven_m, ego_progress_m"
).split(", ")
T = 31  # 3 s at 0.1 s, ego at 10 m/s: 30 m


def test_empty_scene_every_metric_defined_and_scored_from_the_weighted_terms():
    ego_xy, speed = straight_ego(0.0, 10.0, T)
    # route goal: 103 m less half the 4 m ego and the 1 m end margin = 100 m
    log = make_log(ego_xy, speed, speed_limit_mps=10.0, route_length_m=103.0)
    assert log.agent_boxes.shape == (T, 0, 5)
    m = compute_closed_loop_metrics(log, expert_progress_m=60.0)
    # the episode score's own fields first, then any further registered metric: every declared column
    assert list(m)[: len(KEYS)] == KEYS and set(m) == {c.key for c in catalogue.columns("closed_loop")}
    assert all(isinstance(v, float) for v in m.values())
    assert m["no_at_fault_collision"] == m["drivable_area_compliance"] == m["driving_direction_compliance"] == 1.0
    assert m["progress"] == pytest.approx(0.5) and m["making_progress"] == 1.0
    assert m["ttc_within_bound"] == 1.0 and m["min_ttc_s"] == math.inf
    assert m["speed_limit_compliance"] == 1.0 and m["comfort"] == 1.0
    assert m["episode_score"] == pytest.approx((5 * 0.5 + 5 + 4 + 2) / 16)
    assert m["route_completion"] == pytest.approx(0.3) and m["driving_score"] == pytest.approx(0.3)
    assert m["collisions_total"] == 0.0 and m["collisions_per_km"] == 0.0
    assert math.isnan(m["time_to_first_collision_s"])
    assert m["distance_driven_m"] == pytest.approx(30.0) and m["ego_progress_m"] == pytest.approx(30.0)


def test_aggregate_with_static_hit_overspeed_and_red_lights():
    ego_xy, speed = straight_ego(0.0, 10.0, T)
    cone = moving_agent(20.0, 0.0, T, agent_class=AgentClass.STATIC, length_m=1.0, width_m=1.0)
    red = np.zeros(T, dtype=bool)
    red[5:9] = red[20:22] = True  # two violations
    log = make_log(
        ego_xy, speed, agents=(cone,), speed_limit_mps=10.0 - 2.23 / 2, route_length_m=103.0, ran_red_light=red
    )
    m = compute_closed_loop_metrics(log, expert_progress_m=30.0)
    assert m["no_at_fault_collision"] == 0.5  # first at-fault static collision
    assert m["progress"] == pytest.approx(1.0)
    assert m["ttc_within_bound"] == 0.0  # closing on the cone at 10 m/s
    assert m["speed_limit_compliance"] == pytest.approx(0.5)  # half the normaliser, all the time
    assert m["comfort"] == 1.0
    assert m["episode_score"] == pytest.approx(0.5 * (5 * 1.0 + 5 * 0.0 + 4 * 0.5 + 2 * 1.0) / 16)
    assert m["red_light_violations"] == 2.0
    assert m["driving_score"] == pytest.approx(0.3 * 0.65 * 0.7**2)
    assert m["collisions_total"] == m["collisions_at_fault"] == 1.0 and m["collisions_at_fault_vru"] == 0.0
    assert m["time_to_first_collision_s"] == pytest.approx(1.8)  # ego front x + 2 passes 19.5 m at tick 18
    assert m["collisions_per_km"] == pytest.approx(1 / 0.030)


def test_driving_score_penalises_every_collision_at_fault_or_not():
    ego_xy, speed = straight_ego(0.0, 5.0, 5)
    follower = moving_agent(-4.5, 0.0, 5, velocity_xy_mps=(10.0, 0.0))  # rear-ends the ego: not at fault
    walker = moving_agent(0.0, -1.5, 5, velocity_xy_mps=(5.0, 0.0), agent_class=AgentClass.PEDESTRIAN,
                          length_m=0.5, width_m=1.0)  # alongside, lateral, not changing lanes
    m = compute_closed_loop_metrics(make_log(ego_xy, speed, agents=(follower, walker), route_length_m=2.0), None)
    assert m["collisions_total"] == 2.0 and m["collisions_at_fault"] == m["collisions_at_fault_vru"] == 0.0
    assert m["no_at_fault_collision"] == 1.0
    assert m["driving_score"] == pytest.approx(1.0 * 0.60 * 0.50)


def test_red_light_rising_edges_include_a_flag_set_at_the_start():
    log = make_log(np.zeros((6, 2)), 0.0, ran_red_light=np.array([True, True, False, True, False, True]))
    assert RedLightViolations().compute(log) == 3


def test_metric_choices_are_named():
    assert {"rear_axle", "cyclist_penalty", "static_at_fault", "reversing_ego"} <= set(METRIC_CHOICES)
    assert all(isinstance(v, str) and v for v in METRIC_CHOICES.values())
