import math

import numpy as np
import pytest

from envs.geometry import box_corners, boxes_overlap, ego_to_world, project_on_polyline, world_to_ego, wrap_angle


def test_world_ego_round_trip_and_known_case():
    # Ego at (10, 5) heading north: a point 3 m north of it is 3 m ahead; 2 m west is 2 m to the left.
    ego_xy, yaw = np.array([10.0, 5.0]), np.pi / 2
    pts = np.array([[10.0, 8.0], [8.0, 5.0]])
    local = world_to_ego(pts, ego_xy, yaw)
    np.testing.assert_allclose(local, [[3.0, 0.0], [0.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(ego_to_world(local, ego_xy, yaw), pts, atol=1e-12)


def test_box_corners_order():
    corners = box_corners(np.array([0.0, 0.0, 0.0, 4.0, 2.0]))
    np.testing.assert_allclose(corners, [[2, 1], [-2, 1], [-2, -1], [2, -1]])


@pytest.mark.parametrize(
    "b, expected",
    [
        ([4.0, 0.0, 0.0, 4.0, 2.0], True),  # edges touch exactly
        ([4.01, 0.0, 0.0, 4.0, 2.0], False),  # one centimetre apart
        ([0.0, 2.0, 0.0, 4.0, 2.0], True),  # touch side by side
        ([0.0, 2.01, 0.0, 4.0, 2.0], False),
        ([2.8, 0.9, np.pi / 4, 2.0, 2.0], True),  # rotated: a corner dips into the box
        ([2.9, 1.9, np.pi / 4, 2.0, 2.0], False),  # rotated: clear, though the axis-aligned hulls overlap
    ],
)
def test_boxes_overlap_cases(b, expected):
    a = np.array([0.0, 0.0, 0.0, 4.0, 2.0])
    assert bool(boxes_overlap(a, np.array(b))) is expected
    assert bool(boxes_overlap(np.array(b), a)) is expected


def test_boxes_overlap_broadcasts():
    ego = np.array([[0.0, 0.0, 0.0, 4.0, 2.0]])
    others = np.array([[10.0, 0, 0, 4, 2], [1.0, 0.5, 1.0, 4, 2]])
    assert boxes_overlap(ego, others).tolist() == [False, True]


def test_project_on_polyline_and_wrap():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    s, lateral, heading = project_on_polyline(np.array([12.0, 5.0]), line)
    assert s == pytest.approx(15.0) and lateral == pytest.approx(-2.0) and heading == pytest.approx(np.pi / 2)
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)


def box(x, y, yaw=0.0, length=4.0, width=2.0):
    return np.array([x, y, yaw, length, width])


def test_corners_of_a_box_turned_a_quarter():
    corners = box_corners(box(1.0, 2.0, math.pi / 2, 4.0, 2.0))
    expected = np.array([[0.0, 4.0], [0.0, 0.0], [2.0, 0.0], [2.0, 4.0]])
    assert np.allclose(corners, expected, atol=1e-12)


@pytest.mark.parametrize(
    "other, overlap",
    [
        (box(4.0, 0.0), True),  # end to end, touching: 2 + 2 = 4 m apart
        (box(4.01, 0.0), False),  # a centimetre short
        (box(0.0, 2.0), True),  # side by side, touching (1 + 1 = 2 m)
        (box(0.0, 2.01), False),
        (box(3.0, 1.5), True),  # corner overlap
        (box(0.0, 0.0, math.pi / 2, 10.0, 0.5), True),  # a cross: no corner of either inside the other
        # rotated 45 deg, centre 3.5 m ahead: its nearest corner reaches 3.5 - sqrt(2) * 1.0 = 2.09 m
        (box(3.5, 0.0, math.pi / 4, 2.0, 2.0), False),
        (box(3.4, 0.0, math.pi / 4, 2.0, 2.0), True),  # 3.4 - 1.414 = 1.99 < 2
    ],
)
def test_oriented_box_overlap_by_hand(other, overlap):
    ego = box(0.0, 0.0)
    assert bool(boxes_overlap(ego, other)) is overlap
    assert bool(boxes_overlap(other, ego)) is overlap  # symmetric


def test_box_overlap_broadcasts():
    a = np.stack([box(0.0, 0.0), box(100.0, 0.0)])[:, None]  # (2, 1, 5)
    b = np.stack([box(1.0, 0.0), box(100.0, 1.0), box(50.0, 0.0)])[None]  # (1, 3, 5)
    assert boxes_overlap(a, b).tolist() == [[True, False, False], [False, True, False]]
