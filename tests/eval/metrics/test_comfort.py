import numpy as np
import pytest

from eval.metrics.closed_loop import Comfort
from tests.eval.metrics.log_builder import DT_S, make_log, straight_ego

T = 31


def test_constant_speed_is_comfortable():
    ego_xy, speed = straight_ego(0.0, 15.0, T)
    result = Comfort().compute(make_log(ego_xy, speed))
    assert result.comfort == 1.0 and result.failed_bounds == ()
    np.testing.assert_allclose(result.series["lon_acceleration"], 0.0, atol=1e-9)


def test_hard_brake_fails_the_longitudinal_acceleration_bound():
    t = np.arange(T) * DT_S
    speed = 25.0 - 8.0 * t  # -8 m/s^2 for 3 s
    x = 25.0 * t - 4.0 * t**2
    result = Comfort().compute(make_log(np.column_stack([x, np.zeros(T)]), speed))
    np.testing.assert_allclose(result.series["lon_acceleration"], -8.0, atol=1e-9)
    assert result.comfort == 0.0 and result.failed_bounds == ("lon_acceleration",)


def test_mild_brake_within_bound():
    t = np.arange(T) * DT_S
    speed = 25.0 - 4.0 * t
    result = Comfort().compute(make_log(np.column_stack([25.0 * t - 2.0 * t**2, np.zeros(T)]), speed))
    assert result.comfort == 1.0


def test_fast_turn_fails_yaw_rate_and_lateral_acceleration():
    yaw = 1.2 * np.arange(T) * DT_S  # 1.2 rad/s at 5 m/s: lateral 6 m/s^2, steady
    result = Comfort().compute(make_log(np.zeros((T, 2)), 5.0, yaw))
    np.testing.assert_allclose(result.series["yaw_rate"], 1.2, atol=1e-9)
    np.testing.assert_allclose(result.series["lat_acceleration"], 6.0, atol=1e-9)
    np.testing.assert_allclose(result.series["jerk"], 0.0, atol=1e-9)  # body-frame acceleration is constant
    assert set(result.failed_bounds) == {"lat_acceleration", "yaw_rate"}


def test_yaw_wrapping_is_unwrapped():
    yaw = np.angle(np.exp(1j * (np.pi - 0.5 + 0.5 * np.arange(T) * DT_S)))  # crosses +pi -> -pi
    result = Comfort().compute(make_log(np.zeros((T, 2)), 1.0, yaw))
    np.testing.assert_allclose(result.series["yaw_rate"], 0.5, atol=1e-9)
    assert result.comfort == 1.0


@pytest.mark.parametrize("ticks", [1, 2])
def test_too_short_to_fit_is_comfortable(ticks):
    assert Comfort().compute(make_log(np.zeros((ticks, 2)), 1.0)).comfort == 1.0


def test_rising_lateral_acceleration_fails_only_the_jerk_bound():
    t = np.arange(6) * DT_S  # 0.5 s, yaw acceleration 0.9 rad/s^2 at 10 m/s: lateral jerk 9 m/s^3
    result = Comfort().compute(make_log(np.zeros((6, 2)), 10.0, 0.45 * t**2))
    np.testing.assert_allclose(result.series["jerk"], 9.0, atol=1e-9)
    assert result.failed_bounds == ("jerk",)


@pytest.mark.parametrize("ticks", [5, 14, 46, 128])
def test_the_cached_filter_matrix_of_short_series_is_scipy_filter(ticks):
    from scipy.signal import savgol_filter

    from eval.metrics.closed_loop.comfort import SAVGOL_MATRIX_MAX_TICKS

    assert ticks <= SAVGOL_MATRIX_MAX_TICKS  # these take the matrix path
    rng = np.random.default_rng(ticks)
    speed, yaw = 10.0 + rng.normal(size=ticks), rng.normal(size=ticks) * 0.1
    series = Comfort().ego_kinematics(speed, yaw, DT_S)
    window = min(15, ticks) - (min(15, ticks) % 2 == 0)
    expected = savgol_filter(speed, window, 2, deriv=1, delta=DT_S)
    np.testing.assert_allclose(series["lon_acceleration"], expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(series["yaw_rate"], savgol_filter(yaw, window, 2, deriv=1, delta=DT_S), rtol=0, atol=1e-9)


def test_out_of_bounds_marks_the_ticks_beyond_each_inclusive_bound_and_nan():
    series = {
        "lon_acceleration": np.array([2.40, 2.41, -4.05, -4.06]),
        "lat_acceleration": np.array([4.89, -4.89, -4.90, 0.0]),
        "jerk": np.array([8.37, 8.38, 0.0, 0.0]),
        "lon_jerk": np.array([-4.13, 4.14, 0.0, np.nan]),
        "yaw_rate": np.array([0.95, -0.96, 0.0, 0.0]),
        "yaw_acceleration": np.array([-1.93, 1.94, 0.0, 0.0]),
    }
    out = Comfort().out_of_bounds(series)
    expected = {"lon_acceleration": [0, 1, 0, 1], "lat_acceleration": [0, 0, 1, 0], "jerk": [0, 1, 0, 0],
                "lon_jerk": [0, 1, 0, 1], "yaw_rate": [0, 1, 0, 0], "yaw_acceleration": [0, 1, 0, 0]}
    for name, ticks in expected.items():
        np.testing.assert_array_equal(out[name], np.array(ticks, bool), err_msg=name)
    assert Comfort().within_bounds(series).failed_bounds == tuple(expected)
    calm = {name: np.zeros(4) for name in series}
    assert Comfort().within_bounds(calm).comfort == 1.0
