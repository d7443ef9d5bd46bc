"""EAR labels (the paper's Algorithm 1) on hand-made trajectories."""

import torch

from sparsead.losses import EAR_BACK, EAR_FRONT, EAR_LEFT, EAR_NONE, EAR_RIGHT, IGNORE, ear_labels

T = torch.arange(1, 13, dtype=torch.float32) * 0.5  # 12 agent steps; the ego has 6


def _straight(x0, y0, vx, vy):
    return torch.stack([x0 + vx * T, y0 + vy * T], -1)


def test_ear_labels_hand_made():
    ego = torch.stack([4.0 * T[:6], torch.zeros(6)], -1)  # straight ahead at 4 m/s
    agents = torch.stack(
        [
            # crosses from the left 18 m ahead: at t = 2 s it is at (18, 0) where the sped-up ego
            # (s (1 + 0.5) + t^2 / 2 = 14 m) is within 5 m -> FRONT; never alongside -> lateral NONE
            _straight(18.0, 6.0, 0.0, -3.0),
            # follows 8 m behind at the same speed: the slowed ego (s / 2) falls back to within 5 m
            # of it from t = 2 s -> BACK; never alongside -> NONE
            _straight(-8.0, 0.0, 4.0, 0.0),
            # far away, parked -> NONE / NONE
            _straight(50.0, 40.0, 0.0, 0.0),
            # alongside on the left lane, same speed -> LEFT; other lane, so no longitudinal label
            _straight(1.0, 3.5, 4.0, 0.0),
            # alongside on the right lane -> RIGHT
            _straight(-1.0, -3.5, 4.0, 0.0),
            # no valid future -> ignored
            _straight(0.0, 10.0, 0.0, 0.0),
        ]
    )
    valid = torch.ones(6, 12, dtype=torch.bool)
    valid[5] = False
    labels = ear_labels(ego, agents, valid)
    expected = torch.tensor(
        [
            [EAR_NONE, EAR_FRONT],
            [EAR_NONE, EAR_BACK],
            [EAR_NONE, EAR_NONE],
            [EAR_LEFT, EAR_NONE],
            [EAR_RIGHT, EAR_NONE],
            [IGNORE, IGNORE],
        ]
    )
    assert torch.equal(labels, expected), labels


def test_ear_labels_follow_the_ego_heading():
    """'Left' is relative to the ego's heading at that step, not the current frame's y axis."""
    # the ego drives along +y (it turned left by 90 degrees already): positions (0, 4t)
    ego = torch.stack([torch.zeros(6), 4.0 * T[:6]], -1)
    # an agent alongside at x = -3.5 is on the ego's left when heading +y
    agent = torch.stack([torch.full((12,), -3.5), 4.0 * T], -1)[None]
    labels = ear_labels(ego, agent)
    assert labels[0, 0] == EAR_LEFT


def test_stationary_ego_front_and_back():
    ego = torch.zeros(6, 2)
    agents = torch.stack([_straight(3.0, 0.0, 0.0, 0.0), _straight(-3.0, 0.0, 0.0, 0.0)])
    labels = ear_labels(ego, agents)
    assert labels[:, 1].tolist() == [EAR_FRONT, EAR_BACK]
    assert labels[:, 0].tolist() == [EAR_NONE, EAR_NONE]  # in the ego's path: not a lateral matter
