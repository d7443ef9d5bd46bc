import math
from pathlib import Path

import numpy as np
import pytest

from envs.backend import AutopilotBackend, SimulatorError
from envs.geometry import polyline_arclength, project_on_polyline
from envs.scene import AgentClass, TrafficLight
from envs.sumo.backend import SumoBackend, libsumo
from scenarios.spec import ScenarioSpec, load_scenario

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios" / "sumo"
MAIN = ["main_in", "merge", "main_out"]


def spec(family="sumo-merge", **params):
    return ScenarioSpec(name="t", family=family, simulator="sumo", duration_s=20.0, params=params, source="<test>")


def highway(**extra):
    params = dict(network="highway_merge", ego_route=MAIN, ego_depart_lane=1, ego_depart_pos_m=100.0,
                  ego_depart_speed_mps=20.0, warmup_s=20.0,
                  flows=[dict(route=MAIN, vehicles_per_hour=3000.0, depart_lane="random"),
                         dict(route=["ramp", "merge", "main_out"], vehicles_per_hour=400.0)])
    params.update(extra)
    return spec(**params)


@pytest.fixture
def backend():
    made = []

    def make(s):
        b = SumoBackend(s)
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


def pursuit_steer(b, lookahead_m=8.0):
    e = b.ego_state()
    pts = b.route().points_xy_m
    s, _, _ = project_on_polyline(e.xy, pts)
    arc = polyline_arclength(pts)
    target = np.array([np.interp(s + lookahead_m, arc, pts[:, 0]), np.interp(s + lookahead_m, arc, pts[:, 1])])
    d = target - e.xy
    alpha = math.remainder(math.atan2(d[1], d[0]) - e.yaw_rad, 2 * math.pi)
    return math.atan2(2.0 * b.ego_wheelbase_m * math.sin(alpha), float(np.linalg.norm(d)))


def rollout(b, seed, ticks=50):
    b.reset(seed)
    frames = []
    for _ in range(ticks):
        b.set_ego_control(0.0, 0.0)
        b.tick()
        a = b.agents()
        frames.append({int(i): box.copy() for i, box in zip(a.ids, a.boxes)})
    return frames


def test_is_an_autopilot_backend(backend):
    b = backend(highway())
    assert isinstance(b, AutopilotBackend)
    assert b.sim_dt_s == pytest.approx(0.1) and b.ego_wheelbase_m == pytest.approx(2.8)


def test_same_seed_same_traffic_different_seed_differs(backend):
    b = backend(highway())
    first = rollout(b, seed=11)
    second = rollout(b, seed=11)
    other = rollout(b, seed=12)
    assert len(first[-1]) > 10, "the default highway should carry traffic"
    assert [sorted(f) for f in first] == [sorted(f) for f in second]
    for f1, f2 in zip(first, second):
        for k in f1:
            np.testing.assert_array_equal(f1[k], f2[k])
    differs = [sorted(f1) != sorted(f3) or any(not np.array_equal(f1[k], f3[k]) for k in f1) for f1, f3 in zip(first, other)]
    assert all(differs)


def test_agents_match_sumo_and_ids_are_stable(backend):
    b = backend(highway())
    b.reset(3)
    ls = libsumo()
    seen: dict[int, str] = {}
    for _ in range(30):
        b.tick()
        a = b.agents()
        assert a.ids.dtype == np.int64 and a.boxes.shape == (len(a), 5) and a.velocities_xy_mps.shape == (len(a), 2)
        assert len(set(a.ids.tolist())) == len(a)
        assert (a.classes == AgentClass.VEHICLE).all()
        for i in a.ids[:5]:
            sid = b.sumo_id_of(int(i))
            assert seen.setdefault(int(i), sid) == sid
        assert "ego" not in {b.sumo_id_of(int(i)) for i in a.ids}
    # box centre = SUMO front bumper - length/2 along the heading; velocity along the heading
    k = 0
    sid = b.sumo_id_of(int(a.ids[k]))
    xf, yf = ls.vehicle.getPosition(sid)
    yaw = math.radians(90.0 - ls.vehicle.getAngle(sid))
    length = ls.vehicle.getLength(sid)
    assert a.boxes[k, :2] == pytest.approx([xf - 0.5 * length * math.cos(yaw), yf - 0.5 * length * math.sin(yaw)])
    assert a.boxes[k, 3:] == pytest.approx([length, ls.vehicle.getWidth(sid)])
    assert a.speeds_mps[k] == pytest.approx(ls.vehicle.getSpeed(sid))


def test_ego_follows_the_control(backend):
    b = backend(highway(flows=[]))  # empty road: nothing to interfere
    b.reset(0)
    ls = libsumo()
    e0 = b.ego_state()
    lane = b.static_map().centerlines()
    lane = next(p for p in lane if p.element_id == "main_in_1")
    assert e0.speed_mps == pytest.approx(20.0)
    assert e0.yaw_rad == pytest.approx(0.0, abs=1e-6)
    _, lat0, _ = project_on_polyline(e0.xy, lane.points_xy_m)
    assert abs(lat0) < 0.05
    a, n = 1.5, 30  # 3 s
    for _ in range(n):
        b.set_ego_control(a, 0.0)
        b.tick()
    e = b.ego_state()
    t = n * b.sim_dt_s
    assert e.x_m - e0.x_m == pytest.approx(20.0 * t + 0.5 * a * t * t, abs=0.05)
    assert e.y_m == pytest.approx(e0.y_m, abs=1e-6)
    assert e.speed_mps == pytest.approx(20.0 + a * t, abs=1e-6)
    assert e.acceleration_mps2 == pytest.approx(a)
    assert b.ego_lane_id == "main_in_1"
    # SUMO sees the ego where we put it: front bumper half a length ahead of the centre
    assert ls.vehicle.getPosition("ego") == pytest.approx((e.x_m + 2.5, e.y_m), abs=1e-6)
    assert ls.vehicle.getAngle("ego") == pytest.approx(90.0, abs=1e-6)
    # SUMO derives the ego's speed from the distance moved: the mean speed over the last tick
    assert ls.vehicle.getSpeed("ego") == pytest.approx(e.speed_mps - 0.5 * a * b.sim_dt_s, abs=1e-3)
    # steering left turns the ego left (yaw grows CCW, y grows north)
    for _ in range(10):
        b.set_ego_control(0.0, 0.05)
        b.tick()
    assert b.ego_state().yaw_rad > 0.01 and b.ego_state().y_m > e.y_m


def test_other_vehicles_react_to_the_ego(backend):
    b = backend(highway(flows=[], warmup_s=0.0, ego_depart_pos_m=60.0, ego_depart_speed_mps=0.0))
    b.reset(0)
    ls = libsumo()
    ls.vehicle.add("follower", "ego_route", departLane="1", departPos="5", departSpeed="15")
    ls.vehicle.setLaneChangeMode("follower", 0)  # no overtaking: it has to brake for the ego
    for _ in range(80):
        b.set_ego_control(0.0, 0.0)  # the ego stands still
        b.tick()
    gap = b.ego_state().x_m - 2.5 - ls.vehicle.getPosition("follower")[0]
    assert 0.0 < gap < 10.0 and ls.vehicle.getSpeed("follower") < 0.5
    assert not b.simulator_collision()


def test_simulator_collision_is_reported(backend):
    b = backend(highway(flows=[], warmup_s=0.0, ego_depart_pos_m=10.0, ego_depart_speed_mps=10.0))
    b.reset(0)
    ls = libsumo()
    ls.vehicle.add("blocker", "ego_route", departLane="1", departPos="60", departSpeed="0")
    ls.vehicle.setSpeed("blocker", 0.0)
    hits = []
    for k in range(50):
        b.set_ego_control(0.0, 0.0)
        b.tick()
        if b.simulator_collision():
            hits.append(k)
    assert hits and 40 <= hits[0] <= 46


def test_autopilot_drives_the_route(backend):
    b = backend(load_scenario(SCENARIOS / "merge_light.toml"))
    b.reset(5)
    route = b.route()
    s0, _, _ = project_on_polyline(b.ego_state().xy, route.points_xy_m)
    b.set_ego_autopilot(True)
    assert b.autopilot
    edges = set()
    for _ in range(150):
        b.set_ego_control(-5.0, 0.5)  # ignored while SUMO drives
        b.tick()
        edges.add(libsumo().vehicle.getRoadID("ego"))
        e = b.ego_state()
        _, lat, _ = project_on_polyline(e.xy, route.points_xy_m)
        assert abs(lat) < 4.0
    s1, _, _ = project_on_polyline(e.xy, route.points_xy_m)
    assert s1 - s0 > 150.0 and e.speed_mps > 10.0
    assert {"ramp", "merge"} <= edges
    # reported state is SUMO's: centre half a length behind the front bumper
    xf, yf = libsumo().vehicle.getPosition("ego")
    assert (e.x_m + 2.5 * math.cos(e.yaw_rad), e.y_m + 2.5 * math.sin(e.yaw_rad)) == pytest.approx((xf, yf))
    # handing back: the kinematic ego continues from SUMO's state
    b.set_ego_autopilot(False)
    v = b.ego_state().speed_mps
    b.set_ego_control(0.0, 0.0)
    b.tick()
    assert b.ego_state().speed_mps == pytest.approx(v)


def test_autopilot_through_the_signalised_junction(backend):
    b = backend(load_scenario(SCENARIOS / "intersection_light.toml"))
    b.reset(2)
    b.set_ego_autopilot(True)
    for _ in range(400):
        b.tick()
        assert not b.ego_ran_red_light()
        if b.ego_lane_id.startswith("N_out"):
            break
    assert b.ego_lane_id.startswith("N_out")


def test_traffic_lights_and_red_light_running(backend):
    s = spec(family="sumo-intersection", network="intersection4", ego_route=["W_in", "E_out"], ego_depart_lane=1,
             ego_depart_pos_m=150.0, ego_depart_speed_mps=10.0, warmup_s=0.0, randomize_signal_offsets=False)
    b = backend(s)
    b.reset(0)
    lights = b.traffic_lights()
    assert set(lights.values()) <= {TrafficLight.GREEN, TrafficLight.YELLOW, TrafficLight.RED}
    centre_ids = {p.element_id for p in b.static_map().centerlines()}
    assert set(lights) <= centre_ids
    assert {"W_in_1", ":C_13_1", "N_in_1"} <= set(lights)
    # the static program starts with north-south green: west approach red
    assert lights["W_in_1"] == TrafficLight.RED and lights[":C_13_1"] == TrafficLight.RED
    assert lights["N_in_1"] == TrafficLight.GREEN
    ran = []
    for k in range(60):
        b.set_ego_control(0.0, pursuit_steer(b))
        b.tick()
        if b.ego_ran_red_light():
            ran.append((k, b.ego_lane_id))
    assert len(ran) == 1 and ran[0][1].startswith(":C_")
    assert b.ego_lane_id.startswith(":C_") or b.ego_lane_id.startswith("E_out")


def test_signal_phase_follows_the_seed(backend):
    b = backend(load_scenario(SCENARIOS / "intersection_light.toml"))
    states = {}
    for seed in (1, 2, 3, 1):
        b.reset(seed)
        states.setdefault(seed, []).append(libsumo().trafficlight.getRedYellowGreenState("C") +
                                           str(libsumo().trafficlight.getNextSwitch("C")))
    assert states[1][0] == states[1][1]
    assert len({states[1][0], states[2][0], states[3][0]}) > 1


def test_map_and_route(backend):
    b = backend(load_scenario(SCENARIOS / "merge_light.toml"))
    b.reset(0)
    m, r = b.static_map(), b.route()
    e = b.ego_state()
    s, lat, heading = project_on_polyline(e.xy, r.points_xy_m)
    assert abs(lat) < 0.1 and abs(math.remainder(heading - e.yaw_rad, 2 * math.pi)) < 0.05
    assert r.length_m == pytest.approx(polyline_arclength(r.points_xy_m)[-1])
    assert r.length_m > 900.0
    assert b.route_lanes()[:3] == ("ramp_0", ":hw_merge_0_0", "merge_0")
    import shapely

    from envs.geometry import resample_polyline

    assert m.drivable_area.contains(shapely.Point(e.xy))
    dense = resample_polyline(r.points_xy_m, int(r.length_m))  # every metre of the route is on the road
    assert shapely.contains_xy(m.drivable_area.buffer(0.01), dense[:, 0], dense[:, 1]).all()
    heading = np.arctan2(np.diff(dense[:, 1]), np.diff(dense[:, 0]))
    assert np.abs(np.vectorize(math.remainder)(np.diff(heading), 2 * math.pi)).max() < 0.2  # smooth
    widths = {p.element_id: p.lane_width_m for p in m.centerlines()}
    assert widths["merge_0"] == pytest.approx(3.5)


def test_sumo_failure_surfaces_as_simulator_error(backend):
    b = backend(highway())
    b.reset(1)
    b.tick()
    libsumo().vehicle.remove("ego")  # behind the backend's back
    with pytest.raises(SimulatorError, match="ego"):
        for _ in range(3):
            b.tick()
    b.reset(1)  # the next episode works
    b.tick()
    libsumo().close()  # the whole simulation, behind its back
    with pytest.raises(SimulatorError):
        b.tick()
    b.reset(2)
    b.tick()
    assert len(b.agents()) > 0


def test_invalid_ego_placement_surfaces_as_simulator_error(backend):
    b = backend(highway())
    b.reset(1)
    with pytest.raises(SimulatorError):
        libsumo_call = libsumo().vehicle.moveTo
        with b._sumo_call("test"):
            libsumo_call("ego", "no_such_edge_0", 1.0)


def test_one_simulation_per_process(backend):
    a = backend(highway())
    c = backend(load_scenario(SCENARIOS / "roundabout_light.toml"))
    a.reset(1)
    a.tick()
    c.reset(1)  # takes libsumo over
    c.tick()
    with pytest.raises(SimulatorError, match="taken over"):
        a.tick()
    a.reset(1)
    a.tick()
    with pytest.raises(SimulatorError):
        c.tick()


def test_control_is_checked(backend):
    b = backend(highway())
    with pytest.raises(ValueError):
        b.set_ego_control(float("nan"), 0.0)
    with pytest.raises(RuntimeError):
        b.tick()  # before reset


def test_random_trips_are_seeded_and_cached(backend, sumo_cache_dir):
    b = backend(load_scenario(SCENARIOS / "grid_light.toml"))
    first = rollout(b, seed=4, ticks=20)
    demand = sorted((sumo_cache_dir / "sumo" / "demand").glob("*.rou.xml"))
    second = rollout(b, seed=4, ticks=20)
    assert sorted((sumo_cache_dir / "sumo" / "demand").glob("*.rou.xml")) == demand  # reused, not regenerated
    other = rollout(b, seed=5, ticks=20)
    assert len(first[-1]) > 10
    assert all(sorted(f1) == sorted(f2) and all(np.array_equal(f1[k], f2[k]) for k in f1) for f1, f2 in zip(first, second))
    assert any(sorted(f1) != sorted(f3) or any(not np.array_equal(f1[k], f3[k]) for k in f1) for f1, f3 in zip(first, other))


def test_autopilot_takes_over_after_the_ego_left_its_route(backend):
    b = backend(highway(flows=[], warmup_s=0.0, ego_route=["ramp", "merge", "main_out"], ego_depart_lane=0,
                        ego_depart_pos_m=300.0, ego_depart_speed_mps=15.0))
    b.reset(0)
    for _ in range(40):
        b.set_ego_control(0.0, 0.04)  # veer left, off the ramp and across the highway
        b.tick()
    assert b.ego_lane_id == ""  # off the road
    b.set_ego_autopilot(True)
    for _ in range(100):
        b.tick()
    assert b.ego_lane_id.split("_")[0] in {"merge", "main"} or b.ego_lane_id.startswith("main_out")
    assert tuple(libsumo().vehicle.getRoute("ego"))[-1] == "main_out"
    assert b.ego_state().speed_mps > 10.0
