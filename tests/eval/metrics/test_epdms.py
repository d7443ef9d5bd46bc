"""EPDMS (NAVSIM v2) on hand-built logs and maps: the formula and its missing EC, v2.2's EP, lane keeping's 2 s
run, the route's extended ends, the lane under the ego (DDC), stop lines crossed on red (TLC), history and
extended comfort, the human filter, and the map read from observations."""

import math

import numpy as np
import pytest

from envs.factory import EgoVehicleModel
from envs.scene import MapElementType, TrafficLight
from eval.epdms import (
    EPDMS_COLUMNS,
    FrameMap,
    ego_progress_v2,
    epdms_columns,
    extended_comfort,
    extended_score,
    frame_maps,
    history_comfort,
    lane_headings,
    lane_keeping,
    red_light_crossings,
    route_distances,
)
from eval.pseudo_sim import logged_stretch, pseudo_sim_columns, score_plans
from tests.eval.metrics.log_builder import make_log, straight_ego

VEHICLE = EgoVehicleModel(wheelbase_m=2.8, max_speed_mps=40.0)
SPEED = 10.0
TICKS = 61
T_PLAN = 0.5 * np.arange(1, 7)
ONES = dict(nc=1.0, dac=1.0, ddc=1.0, tlc=1.0, ep=1.0, ttc=1.0, lk=1.0, hc=1.0, ec=1.0)


def line(x0, x1, y=0.0, points=21):
    return np.stack([np.linspace(x0, x1, points), np.full(points, y)], -1)


def road_map(lights=(TrafficLight.NONE,), centerlines=None, route=None):
    lines = np.stack(centerlines) if centerlines is not None else line(-100.0, 400.0)[None]
    return FrameMap(lines, np.array(lights, dtype=np.int64), np.zeros(len(lines), bool),
                    line(-100.0, 400.0) if route is None else route)


def test_the_formula_and_a_missing_extended_comfort():
    assert extended_score(ONES) == 1.0
    assert extended_score({**ONES, "lk": 0.0}) == pytest.approx(14 / 16)
    assert extended_score({**ONES, "lk": 0.0, "ec": math.nan}) == pytest.approx(12 / 14)  # EC and its weight out
    assert extended_score({**ONES, "ddc": 0.5, "ep": 0.5}) == pytest.approx(0.5 * 13.5 / 16)
    assert extended_score({**ONES, "tlc": 0.0}) == 0.0


def test_v2_ego_progress():
    assert ego_progress_v2(3.0, 10.0, 1.0) == pytest.approx(0.3)
    assert ego_progress_v2(12.0, 10.0, 1.0) == 1.0
    assert ego_progress_v2(2.0, 4.0, 1.0) == 1.0  # both under 5 m
    assert ego_progress_v2(4.0, 4.9, 0.0) == 1.0  # v2.2: under 5 m is 1 even for a failing plan (v1: 0)
    assert ego_progress_v2(8.0, 10.0, 0.0) == pytest.approx(0.8)  # raw progress over the reference
    assert ego_progress_v2(20.0, 10.0, 0.0) == 1.0  # clipped at 1 (the plan's share is masked to 0)
    assert ego_progress_v2(-1.0, 10.0, 1.0) == 0.0


def test_lane_keeping_needs_two_seconds_in_a_row():
    off = np.zeros(31)
    off[3:22] = 0.6  # 19 ticks at 10 Hz: 1.9 s
    assert lane_keeping(off, 0.1) == 1.0
    off[22] = 0.6  # the 20th: 2 s
    assert lane_keeping(off, 0.1) == 0.0
    assert lane_keeping(np.full(31, 0.5), 0.1) == 1.0  # at the bound is within it
    assert lane_keeping(np.full(31, np.nan), 0.1) == 1.0  # no route: never off it
    split = np.full(31, 0.6)
    split[15] = 0.0  # two runs of 15 and 15 ticks
    assert lane_keeping(split, 0.1) == 1.0


def test_route_distance_extends_the_route_ends():
    m = road_map(route=np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 10.0]]))
    d = route_distances(np.array([[-3.0, 0.4], [5.0, -0.3], [25.0, 15.0 - 0.5 * math.sqrt(2)]]), [m] * 3)
    np.testing.assert_allclose(d, [0.4, 0.3, 0.5], atol=1e-9)  # behind the start; on the way; beyond the end
    empty = road_map(route=np.zeros((1, 2)))
    assert math.isnan(route_distances(np.zeros((1, 2)), [empty])[0])


def test_the_lane_under_the_ego_and_the_opposing_one():
    ahead, back = line(-100.0, 100.0), line(100.0, -100.0, y=3.5)
    m = road_map((TrafficLight.NONE,) * 2, [ahead, back])
    h = lane_headings(np.array([[0.0, 0.2], [0.0, 3.4], [0.0, 10.0], [0.0, 1.75]]), np.zeros(4), [m] * 4)
    assert h[0] == pytest.approx(0.0)
    assert abs(h[1]) == pytest.approx(math.pi)  # only the opposing lane holds it: the ego drives the wrong way
    assert math.isnan(h[2])  # off every lane
    assert h[3] == pytest.approx(0.0)  # both hold it: the one along the ego's heading


def junction(light=TrafficLight.RED, junction_lane_m=20.0, incoming=None):
    """An incoming lane ending at x = 0 with `light`, the junction's lane from there; the route along x."""
    inc = line(-60.0, 0.0) if incoming is None else incoming
    return road_map((light, TrafficLight.GREEN), [inc, line(0.0, junction_lane_m)])


def crossing_ego(x0=-6.0, ticks=30, y=0.0):
    """An ego (4 m long) driving along x from x0 at 10 m/s: its front passes x = 0 after 0.4 s."""
    xy, _ = straight_ego(x0, SPEED, ticks, y_m=y)
    return xy, np.zeros(ticks), np.full(ticks, 4.0)


def test_a_stop_line_crossed_on_red():
    xy, yaw, length = crossing_ego()
    crossed = red_light_crossings(xy, yaw, length, [junction()] * len(xy))
    assert np.flatnonzero(crossed).tolist() == [4]  # the front (x0 + 2 m) reaches x = 0 at tick 4
    assert not red_light_crossings(xy, yaw, length, [junction(TrafficLight.GREEN)] * len(xy)).any()
    assert not red_light_crossings(xy, yaw, length, [junction(TrafficLight.YELLOW)] * len(xy)).any()
    # a red lane running on into a long road is a lane inside a junction: a light turning red on it is no violation
    assert not red_light_crossings(xy, yaw, length, [junction(junction_lane_m=60.0)] * len(xy)).any()
    # another movement's red lane merging at the same point: not the ego's lane, nor the route's
    merging = np.stack([np.linspace(-10.0, 0.0, 21), np.linspace(-10.0, 0.0, 21)], -1)
    assert not red_light_crossings(xy, yaw, length, [junction(incoming=merging)] * len(xy)).any()
    # stopping with the front short of the line
    stop = np.array([[-2.5, 0.0]] * 10)
    assert not red_light_crossings(stop, np.zeros(10), np.full(10, 4.0), [junction()] * 10).any()
    # a lane 3.5 m to the side: not the one the ego crosses
    side, _, _ = crossing_ego(y=3.5)
    assert not red_light_crossings(side, yaw, length, [junction()] * len(xy)).any()


def test_history_comfort_sees_the_past_before_the_plan():
    t = np.arange(TICKS) * 0.1
    speed = np.where(t < 1.0, 20.0 - 6.0 * t, 14.0)  # a hard brake (-6 m/s^2) for the first second
    x = np.concatenate([[0.0], np.cumsum(speed[:-1] * 0.1)])
    log = make_log(np.stack([x, np.zeros(TICKS)], -1), speed)
    calm = logged_stretch(log, 20, 30)  # from 2 s on the ego cruises at 14 m/s
    assert history_comfort(log, 40, logged_stretch(log, 40, 20)) == 1.0  # its past 1.5 s are calm
    assert history_comfort(log, 20, calm) == 0.0  # its past 1.5 s hold the end of the brake


def test_extended_comfort_compares_consecutive_plans():
    xy, speed = straight_ego(0.0, SPEED, TICKS)
    cruise = make_log(xy, speed)
    first, second = logged_stretch(cruise, 0, 30), logged_stretch(cruise, 5, 30)
    assert extended_comfort(first, second, 5) == 1.0  # the same drive seen twice
    assert math.isnan(extended_comfort(None, second, 5))  # no previous plan
    assert math.isnan(extended_comfort(first, second, 10))  # 1 s apart: not consecutive frames
    t = np.arange(TICKS) * 0.1
    accel = make_log(np.stack([SPEED * t + 0.5 * 1.5 * t**2, np.zeros(TICKS)], -1), SPEED + 1.5 * t)
    assert extended_comfort(first, logged_stretch(accel, 0, 30), 5) == 0.0  # 1.5 m/s^2 more than planned before


def test_the_human_filter_drops_what_the_expert_also_does():
    xy, speed = straight_ego(0.0, SPEED, TICKS, y_m=9.5)  # the expert drives with its left side off the road
    log = make_log(xy, speed)
    plan = np.stack([SPEED * T_PLAN, np.zeros(6)], -1)
    maps = [road_map(route=line(-100.0, 400.0, y=9.5))] * 2
    (s,) = score_plans(log, np.array([0]), plan[None], VEHICLE, maps)
    assert s.dac == 0.0 and s.pdms == 0.0  # v1 has no filter
    e = s.extended
    assert e.dac == 1.0 and "dac" in e.filtered and e.epdms_unfiltered == 0.0 and e.epdms > 0.9
    # the same plan where the expert keeps on the road: no filter
    on_road = make_log(*straight_ego(0.0, SPEED, TICKS, y_m=7.0))
    drift = np.stack([SPEED * T_PLAN, 3.0 * T_PLAN / 3.0], -1)  # ends 3 m to the left: off the road
    (d,) = score_plans(on_road, np.array([0]), drift[None], VEHICLE, [road_map(route=line(-100.0, 400.0, y=7.0))] * 2)
    assert d.extended.dac == 0.0 and d.extended.filtered == () and d.extended.epdms == 0.0


def test_the_expert_own_future_scores_about_one():
    xy, speed = straight_ego(0.0, SPEED, TICKS)
    log = make_log(xy, speed)
    plans = np.stack([np.stack([SPEED * T_PLAN, np.zeros(6)], -1)] * 3)
    scores = score_plans(log, np.array([0, 5, 10]), plans, VEHICLE, [road_map()] * 3)
    first, second, third = (s.extended for s in scores)
    assert math.isnan(first.ec) and second.ec == 1.0 and third.ec == 1.0
    for e in (first, second, third):
        assert (e.nc, e.dac, e.ddc, e.tlc, e.ttc, e.lk, e.hc) == (1.0,) * 7
        assert e.epdms == pytest.approx(1.0, abs=0.01)
    cols = pseudo_sim_columns(scores)
    assert all(c in cols for c in EPDMS_COLUMNS) and cols["epdms_ec"] == 1.0
    assert math.isnan(epdms_columns([None])["epdms"])


def test_the_map_from_observations_is_moved_to_the_world():
    f, m, p, r = 2, 3, 4, 5
    obs = {"map_points": np.zeros((f, m, p, 2), np.float32), "map_types": np.zeros((f, m), np.float32),
           "map_traffic_lights": np.zeros((f, m), np.float32), "map_mask": np.zeros((f, m), np.float32),
           "route": np.zeros((f, r, 2), np.float32)}
    obs["map_points"][1, 0] = np.stack([np.linspace(0.0, 51.0, p), np.zeros(p)], -1)  # ends at the range's edge
    obs["map_points"][1, 1] = np.stack([np.linspace(0.0, 10.0, p), np.zeros(p)], -1)
    obs["map_points"][1, 2] = np.stack([np.linspace(0.0, 10.0, p), np.ones(p)], -1)
    obs["map_types"][1] = [MapElementType.CENTERLINE, MapElementType.CENTERLINE, MapElementType.DIVIDER]
    obs["map_traffic_lights"][1] = [TrafficLight.RED, TrafficLight.GREEN, TrafficLight.NONE]
    obs["map_mask"][1] = 1.0
    obs["route"][1] = [[0.0, 0.0], [2.5, 0.0], [5.0, 0.0], [5.0, 0.0], [5.0, 0.0]]  # the last repeats at the end
    maps = frame_maps(obs, np.array([[0.0, 0.0, 0.0], [5.0, 5.0, math.pi / 2]]))
    assert len(maps[0].lights) == 0
    m1 = maps[1]
    assert m1.lights.tolist() == [TrafficLight.RED, TrafficLight.GREEN]  # the divider is not a centreline
    assert m1.cut_end.tolist() == [True, False]
    np.testing.assert_allclose(m1.centerlines[1, -1], [5.0, 15.0], atol=1e-6)  # 10 m ahead of an ego facing +y
    np.testing.assert_allclose(m1.route, [[5.0, 5.0], [5.0, 7.5], [5.0, 10.0]], atol=1e-6)

