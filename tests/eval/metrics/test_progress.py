import numpy as np
import pytest

from eval.metrics.closed_loop import Progress
from tests.eval.metrics.log_builder import make_log


def progress_log(start_m, end_m, route_length_m=103.0):
    """A 4 m ego from start_m to end_m along a 103 m route, whose goal is at 100 m (its front 1 m short of the end)."""
    xy = np.array([[start_m, 0.0], [end_m, 0.0]])
    return make_log(xy, 0.0, route_progress_m=np.array([start_m, end_m]), route_length_m=route_length_m)


@pytest.mark.parametrize(
    "ego_m, expert_m, progress, making_progress",
    [
        (0.0, 0.0, 1.0, 1.0),  # both clamp at 2 m
        (1.0, 0.0, 1.0, 1.0),
        (10.0, 40.0, 0.25, 1.0),
        (5.0, 40.0, 0.125, 0.0),
        (1.0, 20.0, 0.1, 0.0),  # ego clamps at 2 m: 2 / 20
        (-3.0, 20.0, 0.1, 0.0),  # going back also clamps at 2 m
        (50.0, 40.0, 1.0, 1.0),
    ],
)
def test_progress_ratio(ego_m, expert_m, progress, making_progress):
    result = Progress().compute(progress_log(10.0, 10.0 + ego_m), expert_m)
    assert result.ego_progress_m == pytest.approx(ego_m)
    assert result.progress == pytest.approx(progress)
    assert result.making_progress == making_progress


def test_no_expert_compares_the_ego_with_itself():
    result = Progress().compute(progress_log(0.0, 0.5), None)
    assert result.expert_progress_m == 0.5 and result.progress == 1.0


@pytest.mark.parametrize("end_m, completion", [(60.0, 0.5), (10.0, 0.0), (150.0, 1.0), (100.0, 1.0)])
def test_route_completion_of_the_route_left_at_start(end_m, completion):
    """Measured against the goal: 20 m -> 100 m is the 80 m left, 60 m is half of it."""
    assert Progress().compute(progress_log(20.0, end_m), None).route_completion == pytest.approx(completion)
