"""Which decoded obstacles enter the motion planner: confident ones nearest first, so the nearest agent
is never the one a cap leaves out (issue 10: the old top-16 by score dropped it in 15-19 % of frames)."""

from types import SimpleNamespace

import torch

from sparsead.config import get_config
from sparsead.model import MIN_MOTION_INSTANCES, SparseAD


def detections(xy: list[tuple[float, float]], scores: list[float], padded: list[bool] | None = None):
    n = len(xy)
    boxes = torch.zeros(1, n, 7)
    boxes[0, :, 0:2] = torch.tensor(xy)
    padding = torch.tensor([padded or [False] * n])
    return SimpleNamespace(boxes=boxes, scores=torch.tensor([scores]), padding=padding)


def selected(model: SparseAD, det) -> set[int]:
    return set(model._select_motion_instances(det)[0].tolist())


def test_the_nearest_confident_agent_enters_even_when_it_scores_lowest_of_too_many():
    model = SparseAD(get_config("tiny"))
    cap = model.config.motion_max_instances
    n = cap + 6
    # Query 0 is the nearest (5 m) and the least confident of all the confident ones.
    xy = [(5.0, 0.0)] + [(10.0 + 3.0 * i, 0.0) for i in range(1, n)]
    scores = [0.31] + [0.99] * (n - 1)
    chosen = selected(model, detections(xy, scores))
    assert len(chosen) == cap
    assert chosen == set(range(cap))  # the cap nearest confident ones; the farthest 6 are left out


def test_unconfident_queries_only_fill_up_to_the_minimum_and_by_score():
    model = SparseAD(get_config("tiny"))
    n = MIN_MOTION_INSTANCES + 4
    xy = [(1.0 + i, 0.0) for i in range(n)]
    # Two confident far ones (the last two), the near ones unconfident with rising scores.
    scores = [0.01 * (i + 1) for i in range(n - 2)] + [0.9, 0.8]
    chosen = model._select_motion_instances(detections(xy, scores))[0].tolist()
    assert len(chosen) == MIN_MOTION_INSTANCES
    assert chosen[:2] == [n - 2, n - 1]  # confident first, nearer first
    # then the unconfident ones by score, highest first
    assert chosen[2:] == list(range(n - 3, n - 3 - (MIN_MOTION_INSTANCES - 2), -1))


def test_padding_never_counts_as_confident():
    model = SparseAD(get_config("tiny"))
    n = MIN_MOTION_INSTANCES + 2
    xy = [(2.0 + i, 0.0) for i in range(n)]
    scores = [0.9] * n
    padded = [True] + [False] * (n - 1)  # the nearest slot is an empty memory entry
    chosen = model._select_motion_instances(detections(xy, scores, padded))[0].tolist()
    assert chosen[0] == 1 and 0 not in chosen[: n - 1]
