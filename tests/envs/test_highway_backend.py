import numpy as np
import pytest

from envs.highway.backend import HighwayBackend
from envs.scene import AgentClass, MapElementType
from scenarios.catalog import get_scenario


@pytest.mark.parametrize("name", ["merge", "roundabout"])
def test_continuous_action_reset_bug_is_worked_around(name):
    # Upstream, merge and roundabout evaluate `action in [0, 2]` on the ContinuousAction array in
    # reset; our backend configures ContinuousAction and must still reset and tick.
    backend = HighwayBackend(get_scenario(name))
    assert backend.highway_env.config["action"]["type"] == "ContinuousAction"
    backend.reset(seed=3)
    before = backend.ego_state()
    backend.set_ego_control(1.0, 0.0)
    for _ in range(10):
        backend.tick()
    after = backend.ego_state()
    assert after.speed_mps == pytest.approx(before.speed_mps + 1.0, abs=1e-6)  # 1 s at 1 m/s^2
    assert np.hypot(after.x_m - before.x_m, after.y_m - before.y_m) > 5.0


def test_same_seed_same_scene_different_seed_different_scene():
    backend = HighwayBackend(get_scenario("highway-light"))

    def trajectory(seed):
        backend.reset(seed)
        out = []
        for _ in range(20):
            backend.tick()
            out.append(backend.agents().boxes.copy())
        return np.array(out)

    a, b, c = trajectory(5), trajectory(5), trajectory(6)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.allclose(a, c)


def test_frame_is_right_handed_with_right_hand_traffic():
    # highway-env's raw y axis points down on screen; ours is flipped, so a left steer turns left (CCW).
    backend = HighwayBackend(get_scenario("merge"))
    backend.reset(0)
    yaw0 = backend.ego_state().yaw_rad
    backend.set_ego_control(0.0, 0.1)
    for _ in range(10):
        backend.tick()
    state = backend.ego_state()
    assert state.yaw_rad > yaw0 and state.yaw_rate_radps > 0


def test_map_route_and_agents_are_consistent():
    backend = HighwayBackend(get_scenario("intersection"))
    backend.reset(1)
    static = backend.static_map()
    kinds = {p.element_type for p in static.polylines}
    assert {MapElementType.CENTERLINE, MapElementType.DIVIDER, MapElementType.BOUNDARY} <= kinds
    route = backend.route()
    assert route.length_m > 100
    # The whole route lies on the drivable area.
    import shapely

    assert shapely.distance(shapely.points(route.points_xy_m), static.drivable_area).max() < 1e-6
    agents = backend.agents()
    assert len(agents) > 0 and set(agents.classes.tolist()) == {int(AgentClass.VEHICLE)}
    assert len(set(agents.ids.tolist())) == len(agents)


def test_episodes_do_not_depend_on_what_ran_before_in_the_process():
    # highway-env's intersection writes IDM parameters onto the vehicle class at every reset;
    # each layout has its own subclass, so a merge episode is the same before and after one.
    from highway_env.vehicle.behavior import IDMVehicle

    distance = IDMVehicle.DISTANCE_WANTED
    merge = HighwayBackend(get_scenario("merge"))

    def run():
        merge.reset(0)
        for _ in range(30):
            merge.tick()
        return merge.agents().boxes.copy()

    before = run()
    HighwayBackend(get_scenario("intersection")).reset(0)
    np.testing.assert_array_equal(before, run())
    assert IDMVehicle.DISTANCE_WANTED == distance


@pytest.mark.parametrize("name, seed", [("roundabout", 0), ("roundabout", 1), ("merge", 2)])
def test_the_simulators_own_cars_stay_on_the_drivable_area(name, seed):
    """highway-env's cars track their lanes and cut across the kinks where lanes meet (roundabout
    entries and exits, the end of the merge's acceleration lane); the drivable area has the fillets a
    real road has there, so none of their corners leaves it by more than the metric's 0.3 m (cars that
    crashed into each other excepted)."""
    import shapely

    from envs.geometry import box_corners

    backend = HighwayBackend(get_scenario(name))
    backend.reset(seed)
    area = backend.static_map().drivable_area
    worst = 0.0
    for _ in range(150):
        backend.tick()
        agents = backend.agents()
        crashed = {getattr(v, "_sparsead_id", None) for v in backend.highway_env.road.vehicles if v.crashed}
        upright = ~np.isin(agents.ids, list(crashed))  # a wreck may slide off the road: not a map matter
        corners = box_corners(agents.boxes[upright]).reshape(-1, 2)
        x0, y0, x1, y1 = area.bounds  # cars driving on past the ends of the mapped roads are not on the map
        corners = corners[(corners[:, 0] > x0) & (corners[:, 0] < x1) & (corners[:, 1] > y0) & (corners[:, 1] < y1)]
        outside = corners[~shapely.contains_xy(area, corners[:, 0], corners[:, 1])]
        if len(outside):
            worst = max(worst, float(shapely.distance(shapely.points(outside), area.boundary).max()))
    assert worst <= 0.3


def test_the_static_map_is_built_once_per_road_and_again_for_another():
    from envs.highway.map import build_static_map, network_key, static_map_of

    backend = HighwayBackend(get_scenario("roundabout"))
    backend.reset(0)
    first = backend.static_map()
    backend.reset(7)  # highway-env rebuilds the same road: the same map object comes back
    assert backend.static_map() is first
    network = backend.highway_env.road.network
    fresh = build_static_map(network, backend.params.speed_limit_mps)
    assert [p.element_id for p in fresh.polylines] == [p.element_id for p in first.polylines]
    for a, b in zip(fresh.polylines, first.polylines):
        np.testing.assert_array_equal(a.points_xy_m, b.points_xy_m)
    assert fresh.drivable_area.equals_exact(first.drivable_area, 0.0)
    # another speed limit, or one lane moved by a millimetre, is another map
    assert static_map_of(network, 5.0) is not first
    lane = network.graph[next(iter(network.graph))]
    lane = next(iter(lane.values()))[0]
    key = network_key(network)
    lane.center = lane.center + np.array([1e-3, 0.0])
    assert network_key(network) != key
    assert static_map_of(network, backend.params.speed_limit_mps) is not first
