import numpy as np
import pytest

from eval.metrics.closed_loop import SpeedLimitCompliance
from tests.eval.metrics.log_builder import make_log

T = 20
LIMIT_MPS = 10.0


def compliance(speed_mps):
    return SpeedLimitCompliance().compute(make_log(np.zeros((T, 2)), speed_mps, speed_limit_mps=LIMIT_MPS))


def test_over_by_the_normaliser_the_whole_time_scores_zero():
    result = compliance(np.full(T, LIMIT_MPS + 2.23))
    assert result.compliance == pytest.approx(0.0, abs=1e-12)
    assert result.overspeed_integral_m == pytest.approx(2.23 * T * 0.1)


def test_over_by_the_normaliser_half_the_time_scores_half():
    speed = np.where(np.arange(T) < T // 2, LIMIT_MPS + 2.23, LIMIT_MPS - 3.0)
    assert compliance(speed).compliance == pytest.approx(0.5)


def test_far_over_clamps_at_zero_and_reversing_counts_by_magnitude():
    assert compliance(np.full(T, LIMIT_MPS + 10.0)).compliance == 0.0
    assert compliance(np.full(T, -(LIMIT_MPS + 2.23))).compliance == pytest.approx(0.0, abs=1e-12)


def test_at_the_limit_is_compliant():
    result = compliance(np.full(T, LIMIT_MPS))
    assert result.compliance == 1.0 and result.max_overspeed_mps == 0.0
