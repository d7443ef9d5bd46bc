import numpy as np
import pytest

from eval.metrics.closed_loop import DrivingDirectionCompliance
from tests.eval.metrics.log_builder import make_log, straight_ego

TWO_SECONDS = 21  # ticks at 0.1 s


@pytest.mark.parametrize("reverse_mps, compliance", [(1.9, 1.0), (2.1, 0.5), (6.1, 0.0)])
def test_reversing_ego_drives_against_the_lane(reverse_mps, compliance):
    ego_xy, speed = straight_ego(0.0, -reverse_mps, TWO_SECONDS)  # body heading along the lane, backing up
    result = DrivingDirectionCompliance().compute(make_log(ego_xy, speed, lane_heading_rad=0.0))
    assert result.max_wrong_way_m == pytest.approx(reverse_mps)  # any 1 s window holds 10 steps
    assert result.compliance == compliance


def test_driving_forward_against_the_lane_counts_too():
    ego_xy, speed = straight_ego(0.0, 3.0, TWO_SECONDS, yaw_rad=np.pi)  # forwards, facing -x
    result = DrivingDirectionCompliance().compute(make_log(ego_xy, speed, np.pi, lane_heading_rad=0.0))
    assert result.max_wrong_way_m == pytest.approx(3.0) and result.compliance == 0.5


def test_forward_driving_and_no_lane_contribute_nothing():
    ego_xy, speed = straight_ego(0.0, -5.0, TWO_SECONDS)
    no_lane = DrivingDirectionCompliance().compute(make_log(ego_xy, speed, lane_heading_rad=np.nan))
    assert no_lane.max_wrong_way_m == 0.0 and no_lane.compliance == 1.0
    ego_xy, speed = straight_ego(0.0, 5.0, TWO_SECONDS)
    forward = DrivingDirectionCompliance().compute(make_log(ego_xy, speed, lane_heading_rad=0.0))
    assert forward.max_wrong_way_m == 0.0


def test_only_a_1s_window_counts_not_the_episode_total():
    ego_xy, speed = straight_ego(0.0, -1.5, 31)  # 4.5 m backwards in 3 s, 1.5 m in any 1 s
    result = DrivingDirectionCompliance().compute(make_log(ego_xy, speed))
    assert result.wrong_way_m_per_step.sum() == pytest.approx(4.5)
    assert result.max_wrong_way_m == pytest.approx(1.5) and result.compliance == 1.0


def test_burst_inside_one_window():
    # 0.5 s backwards at 5 m/s (2.5 m), then still: one window holds the whole burst.
    x = np.concatenate([-5.0 * 0.1 * np.arange(6), np.full(15, -2.5)])
    result = DrivingDirectionCompliance().compute(make_log(np.column_stack([x, np.zeros_like(x)]), 0.0))
    assert result.max_wrong_way_m == pytest.approx(2.5) and result.compliance == 0.5
