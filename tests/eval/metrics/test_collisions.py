import numpy as np
import pytest
import shapely

from envs.scene import AgentClass
from eval.metrics.closed_loop import CollisionRates, CollisionType, NoAtFaultCollisions
from tests.eval.metrics.log_builder import make_log, moving_agent, straight_ego

T = 5  # ticks in the short scenes


def one_tick_log(agent, ego_speed_mps=5.0, **kwargs):
    """Ego at the origin heading +x (4 m x 2 m box: x in [-2, 2], y in [-1, 1])."""
    return make_log(np.zeros((1, 2)), ego_speed_mps, agents=(agent,), **kwargs)


def test_boxes_touching_exactly_collide_and_front_into_moving_leader_is_at_fault():
    leader = moving_agent(4.0, 0.0, 1, velocity_xy_mps=(3.0, 0.0))  # rear edge x = 2 = ego front edge
    result = NoAtFaultCollisions().compute(one_tick_log(leader))
    (event,) = result.events
    assert event.collision_type == CollisionType.ACTIVE_FRONT
    assert event.at_fault and event.agent_id == 100 and event.agent_class == AgentClass.VEHICLE
    assert result.no_at_fault_collision == 0.0


def test_boxes_a_centimetre_apart_do_not_collide():
    leader = moving_agent(4.01, 0.0, 1, velocity_xy_mps=(3.0, 0.0))
    result = NoAtFaultCollisions().compute(one_tick_log(leader))
    assert result.events == () and result.no_at_fault_collision == 1.0


@pytest.mark.parametrize("offset_m, collides", [(0.65, True), (0.75, False)])
def test_45_degree_box_against_ego_corner(offset_m, collides):
    # A 2 m x 2 m square turned 45 deg, centred diagonally off the ego front-left corner (2, 1):
    # its facing edge is 1 m from its centre, the corner is offset * sqrt(2) away. Axis-aligned
    # bounding boxes overlap in both cases (offset < sqrt(2)); only the oriented test separates them.
    square = moving_agent(
        2.0 + offset_m, 1.0 + offset_m, 1, yaw_rad=np.pi / 4, velocity_xy_mps=(0.0, 3.0), length_m=2.0, width_m=2.0
    )
    result = NoAtFaultCollisions().compute(one_tick_log(square))
    assert len(result.events) == int(collides)


def test_ego_reversing_into_stopped_car_behind_is_stopped_track_at_fault():
    ego_xy, speed = straight_ego(0.0, -2.0, T)  # backing up along -x
    parked = moving_agent(-4.1, 0.0, T)  # front edge x = -2.1; the ego rear (x - 2) passes it at tick 1
    result = NoAtFaultCollisions().compute(make_log(ego_xy, speed, agents=(parked,)))
    (event,) = result.events
    assert event.tick == 1 and event.collision_type == CollisionType.STOPPED_TRACK and event.at_fault
    assert result.no_at_fault_collision == 0.0


def test_struck_from_behind_is_active_rear_not_at_fault():
    ego_xy, speed = straight_ego(0.0, 5.0, T)
    follower = moving_agent(-4.5, 0.0, T, velocity_xy_mps=(10.0, 0.0))  # closes the 0.5 m gap in 0.1 s
    log = make_log(ego_xy, speed, agents=(follower,))
    result = NoAtFaultCollisions().compute(log)
    (event,) = result.events
    assert event.tick == 1 and event.collision_type == CollisionType.ACTIVE_REAR and not event.at_fault
    assert result.no_at_fault_collision == 1.0 and result.num_total == 1 and result.num_at_fault == 0
    rates = CollisionRates().compute(log, result)
    assert rates.time_to_first_collision_s == pytest.approx(0.1)
    assert rates.collisions_per_km == pytest.approx(1 / (4 * 0.5 / 1000))  # 2 m driven


def side_by_side_log(**kwargs):
    # Agent alongside, its right edge on the ego's left edge (y = 1), ending 0.5 m behind the ego front.
    neighbour = moving_agent(-0.5, 2.0, 1, velocity_xy_mps=(5.0, 0.0))
    return one_tick_log(neighbour, **kwargs)


@pytest.mark.parametrize(
    "kwargs, at_fault",
    [
        ({"in_multiple_lanes": True}, True),
        ({"in_multiple_lanes": False}, False),
        ({"drivable_area": shapely.box(-100.0, -1.0, 100.0, 0.95)}, True),  # left corners 5 cm off the road
    ],
)
def test_lateral_strike_at_fault_only_when_changing_lanes_or_off_road(kwargs, at_fault):
    result = NoAtFaultCollisions().compute(side_by_side_log(**kwargs))
    (event,) = result.events
    assert event.collision_type == CollisionType.ACTIVE_LATERAL
    assert event.at_fault is at_fault
    assert result.no_at_fault_collision == (0.0 if at_fault else 1.0)


def test_stopped_ego_hit_is_not_at_fault():
    result = NoAtFaultCollisions().compute(side_by_side_log(ego_speed_mps=0.05))
    (event,) = result.events
    assert event.collision_type == CollisionType.STOPPED_EGO and not event.at_fault


def test_static_objects_first_at_fault_halves_second_zeroes():
    ego_xy, speed = straight_ego(0.0, 10.0, 20)  # x = 0 .. 19 m
    cone_a = moving_agent(5.0, 0.0, 20, agent_class=AgentClass.STATIC, length_m=0.5, width_m=0.5)
    cone_b = moving_agent(15.0, 0.0, 20, agent_class=AgentClass.STATIC, length_m=0.5, width_m=0.5)
    one = NoAtFaultCollisions().compute(make_log(ego_xy, speed, agents=(cone_a,)))
    assert [e.collision_type for e in one.events] == [CollisionType.STOPPED_TRACK]
    assert one.num_at_fault_static == 1 and one.no_at_fault_collision == 0.5
    two = NoAtFaultCollisions().compute(make_log(ego_xy, speed, agents=(cone_a, cone_b)))
    assert [e.tick for e in two.events] == [3, 13]  # ego front (x + 2) reaches 4.75 m and 14.75 m
    assert two.num_at_fault_static == 2 and two.no_at_fault_collision == 0.0


def test_at_fault_pedestrian_gives_zero():
    walker = moving_agent(2.2, 0.0, 1, velocity_xy_mps=(0.0, 1.0), agent_class=AgentClass.PEDESTRIAN,
                          length_m=0.5, width_m=0.5)
    result = NoAtFaultCollisions().compute(one_tick_log(walker))
    assert result.events[0].collision_type == CollisionType.ACTIVE_FRONT
    assert result.num_at_fault_vru == 1 and result.no_at_fault_collision == 0.0


def test_lasting_overlap_is_one_event_at_its_first_tick():
    ego_xy, speed = straight_ego(0.0, 5.0, T)
    # Invalid at tick 0 (its box there would overlap), then enters overlapping and stays.
    pest = moving_agent(0.0, 1.5, T, velocity_xy_mps=(5.0, 0.0))
    pest.valid = np.array([False, False, True, True, True])
    result = NoAtFaultCollisions().compute(make_log(ego_xy, speed, agents=(pest,)))
    (event,) = result.events
    assert event.tick == 2 and event.time_s == pytest.approx(0.2)
