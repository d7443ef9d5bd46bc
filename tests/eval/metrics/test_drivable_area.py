import numpy as np
import pytest
import shapely

from eval.metrics.closed_loop import DrivableAreaCompliance
from tests.eval.metrics.log_builder import make_log

ROAD = shapely.box(-100.0, -5.0, 100.0, 5.0)


@pytest.mark.parametrize("outside_m, compliance", [(0.0, 1.0), (0.29, 1.0), (0.31, 0.0)])
def test_left_corners_outside_the_road_edge(outside_m, compliance):
    # Ego (2 m wide) on tick 2 of 3 drifts so its left corners sit `outside_m` beyond y = 5.
    ego_xy = np.array([[0.0, 0.0], [1.0, 4.0 + outside_m], [2.0, 0.0]])
    result = DrivableAreaCompliance().compute(make_log(ego_xy, 10.0, drivable_area=ROAD))
    assert result.max_outside_m == pytest.approx(outside_m)
    assert result.compliance == compliance
    np.testing.assert_allclose(result.outside_m_per_tick, [0.0, outside_m, 0.0], atol=1e-12)


def test_rotated_ego_corner_distance():
    # Ego turned 90 deg at y = 3.5: its corners reach y = 3.5 + 2 = 5.5, 0.5 m outside.
    result = DrivableAreaCompliance().compute(make_log(np.array([[0.0, 3.5]]), 0.0, np.pi / 2, drivable_area=ROAD))
    assert result.max_outside_m == pytest.approx(0.5) and result.compliance == 0.0
