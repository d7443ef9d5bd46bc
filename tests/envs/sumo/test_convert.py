import math

import numpy as np
import pytest

from envs.sumo import convert
from envs.sumo.kinematics import BicycleState, bicycle_step

# (SUMO angle deg, our yaw rad, unit heading vector)
CASES = [
    (90.0, 0.0, (1.0, 0.0)),  # east
    (0.0, math.pi / 2, (0.0, 1.0)),  # north
    (225.0, -3 * math.pi / 4, (-math.sqrt(0.5), -math.sqrt(0.5))),  # south-west
    (180.0, -math.pi / 2, (0.0, -1.0)),  # south
    (270.0, -math.pi, (-1.0, 0.0)),  # west (wrapped to [-pi, pi))
]


@pytest.mark.parametrize("angle_deg,yaw_rad,heading", CASES)
def test_angle_both_ways(angle_deg, yaw_rad, heading):
    assert convert.sumo_angle_to_yaw(angle_deg) == pytest.approx(yaw_rad, abs=1e-12)
    assert convert.yaw_to_sumo_angle(yaw_rad) == pytest.approx(angle_deg % 360.0, abs=1e-9)
    yaw = convert.sumo_angle_to_yaw(angle_deg)
    assert (math.cos(yaw), math.sin(yaw)) == pytest.approx(heading, abs=1e-12)


def test_angle_wraps():
    assert convert.sumo_angle_to_yaw(450.0) == pytest.approx(0.0)
    assert convert.sumo_angle_to_yaw(-90.0) == pytest.approx(-math.pi)
    assert convert.yaw_to_sumo_angle(2 * math.pi) == pytest.approx(90.0)
    assert convert.yaw_to_sumo_angle(-math.pi / 2) == pytest.approx(180.0)


@pytest.mark.parametrize("angle_deg,yaw_rad,heading", CASES)
def test_front_bumper_is_half_a_length_ahead(angle_deg, yaw_rad, heading):
    length, width = 5.0, 1.8
    front = np.array([100.0, -20.0])
    box = convert.sumo_to_box(front[0], front[1], angle_deg, length, width)
    expected_centre = front - 2.5 * np.array(heading)
    assert box[:2] == pytest.approx(expected_centre, abs=1e-9)
    assert box[2] == pytest.approx(yaw_rad, abs=1e-12)
    assert box[3:] == pytest.approx([length, width])
    xf, yf, angle = convert.box_to_sumo(box)
    assert (xf, yf) == pytest.approx(tuple(front), abs=1e-9)
    assert angle == pytest.approx(angle_deg % 360.0, abs=1e-9)


def test_hand_computed_east_and_north():
    # heading east, front bumper at (10, 0), 4 m long: centre at (8, 0)
    assert convert.sumo_to_box(10.0, 0.0, 90.0, 4.0, 2.0) == pytest.approx([8.0, 0.0, 0.0, 4.0, 2.0])
    # heading north, front bumper at (0, 10), 6 m long: centre at (0, 7)
    assert convert.sumo_to_box(0.0, 10.0, 0.0, 6.0, 2.0) == pytest.approx([0.0, 7.0, math.pi / 2, 6.0, 2.0])
    # heading south-west, centre (0, 0), 2*sqrt(2) m long: front at (-1, -1), SUMO angle 225
    xf, yf, angle = convert.box_to_sumo(np.array([0.0, 0.0, -3 * math.pi / 4, 2 * math.sqrt(2), 1.0]))
    assert (xf, yf, angle) == pytest.approx((-1.0, -1.0, 225.0))


def test_vectorised_and_velocity():
    angles = np.array([90.0, 0.0, 225.0])
    boxes = convert.sumo_to_box(np.zeros(3), np.zeros(3), angles, np.array([4.0, 4.0, 4.0]), np.ones(3))
    assert boxes.shape == (3, 5)
    assert boxes[:, 0] == pytest.approx([-2.0, 0.0, math.sqrt(2)])
    assert boxes[:, 1] == pytest.approx([0.0, -2.0, math.sqrt(2)])
    v = convert.sumo_velocity(np.array([10.0, 5.0, 2.0]), angles)
    assert v == pytest.approx(np.array([[10.0, 0.0], [0.0, 5.0], [-math.sqrt(2), -math.sqrt(2)]]))


def test_bicycle_straight_distance_and_no_reverse():
    s = BicycleState(0.0, 0.0, 0.0, 10.0)
    for _ in range(20):
        s = bicycle_step(s, 2.0, 0.0, 0.1, 2.8, 40.0)
    assert s.x_m == pytest.approx(10.0 * 2.0 + 0.5 * 2.0 * 4.0)
    assert s.speed_mps == pytest.approx(14.0)
    assert s.acceleration_mps2 == pytest.approx(2.0)
    for _ in range(100):
        s = bicycle_step(s, -8.0, 0.0, 0.1, 2.8, 40.0)
    assert s.speed_mps == 0.0


def test_bicycle_turns_left_with_positive_steering():
    s = BicycleState(0.0, 0.0, 0.0, 10.0)
    for _ in range(10):
        s = bicycle_step(s, 0.0, 0.1, 0.1, 2.8, 40.0)
    assert s.y_m > 0.0 and s.yaw_rad > 0.0
    # steady-state yaw rate of the centre-referenced model: v sin(beta) / (L / 2)
    beta = math.atan(0.5 * math.tan(0.1))
    assert s.yaw_rate_radps == pytest.approx(10.0 * math.sin(beta) / 1.4)
