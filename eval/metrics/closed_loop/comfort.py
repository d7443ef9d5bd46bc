"""Ego comfort (nuPlan `ego_is_comfortable`): smoothed kinematic derivatives within bounds.

Derivatives are Savitzky-Golay (polyorder 2, deriv 1, delta dt) over `window_ticks` ticks, or the
largest odd window that fits the episode. Series, all (T,):
- lon_acceleration: d(signed speed)/dt;  yaw_rate: d(unwrapped box yaw)/dt;
- lat_acceleration: speed * yaw_rate;  yaw_acceleration: d(yaw_rate)/dt;
- lon_jerk: d(lon_acceleration)/dt;
- jerk: |d/dt (lon_acceleration, lat_acceleration)|, the body-frame acceleration vector (what an
  occupant feels; a steady turn has none; never below nuPlan's d|a|/dt).
An episode shorter than polyorder + 1 ticks has no derivatives and is comfortable by default.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import ClassVar

import numpy as np
from scipy.signal import savgol_filter

from envs.episode_log import EpisodeLog
from eval.metrics.spec import Column, MetricSpec

SAVGOL_WINDOW_TICKS = 15
SAVGOL_POLYORDER = 2
SAVGOL_MATRIX_MAX_TICKS = 128  # series this short (pseudo-simulated stretches) use a cached filter matrix


@dataclass(frozen=True)
class ComfortBounds:
    """METRICS.md (nuPlan) bounds: m/s^2, m/s^3, rad/s, rad/s^2."""

    min_lon_acceleration_mps2: float = -4.05
    max_lon_acceleration_mps2: float = 2.40
    max_abs_lat_acceleration_mps2: float = 4.89
    max_abs_jerk_mps3: float = 8.37
    max_abs_lon_jerk_mps3: float = 4.13
    max_abs_yaw_rate_radps: float = 0.95
    max_abs_yaw_acceleration_radps2: float = 1.93

    def ranges(self) -> dict[str, tuple[float, float]]:
        """Series name -> (lowest, highest) value within bounds, both inclusive."""
        return {
            "lon_acceleration": (self.min_lon_acceleration_mps2, self.max_lon_acceleration_mps2),
            "lat_acceleration": (-self.max_abs_lat_acceleration_mps2, self.max_abs_lat_acceleration_mps2),
            "jerk": (-np.inf, self.max_abs_jerk_mps3),  # a norm: never below 0
            "lon_jerk": (-self.max_abs_lon_jerk_mps3, self.max_abs_lon_jerk_mps3),
            "yaw_rate": (-self.max_abs_yaw_rate_radps, self.max_abs_yaw_rate_radps),
            "yaw_acceleration": (-self.max_abs_yaw_acceleration_radps2, self.max_abs_yaw_acceleration_radps2),
        }


@dataclass(frozen=True, eq=False)
class ComfortResult:
    comfort: float  # 1 if every bound holds at every tick, else 0
    failed_bounds: tuple[str, ...]  # names of the series that left their bound
    series: dict[str, np.ndarray]  # name -> (T,) values (empty if too short)


@lru_cache(maxsize=64)
def _savgol_matrix(num_ticks: int, window: int, polyorder: int, dt_s: float) -> np.ndarray:
    """(T, T): the Savitzky-Golay first derivative of any (T,) series, which is linear in it (its edges
    too), as one matrix: the same values to float rounding, without refitting for every short series."""
    return savgol_filter(np.eye(num_ticks), window_length=window, polyorder=polyorder, deriv=1, delta=dt_s, axis=0)


def _window_ticks(num_ticks: int, preferred: int) -> int:
    window = min(preferred, num_ticks)
    return window if window % 2 == 1 else window - 1


@dataclass(frozen=True)
class Comfort:
    name: ClassVar[str] = "comfort"
    bounds: ComfortBounds = field(default_factory=ComfortBounds)
    window_ticks: int = SAVGOL_WINDOW_TICKS
    polyorder: int = SAVGOL_POLYORDER

    def kinematics(self, log: EpisodeLog) -> dict[str, np.ndarray]:
        """name -> (T,) smoothed series; empty arrays when the episode is too short to fit."""
        return self.ego_kinematics(log.ego_speed_mps, log.ego_boxes[:, 2], log.dt_s)

    def ego_kinematics(self, speed_mps: np.ndarray, yaw_rad: np.ndarray, dt_s: float) -> dict[str, np.ndarray]:
        """`kinematics` of any ego series (T,) ticks `dt_s` apart: signed speed m/s and box yaw rad."""
        window = _window_ticks(len(speed_mps), self.window_ticks)
        names = ("lon_acceleration", "lat_acceleration", "jerk", "lon_jerk", "yaw_rate", "yaw_acceleration")
        if window <= self.polyorder:
            return {name: np.zeros(0) for name in names}

        if len(speed_mps) <= SAVGOL_MATRIX_MAX_TICKS:
            matrix = _savgol_matrix(len(speed_mps), window, self.polyorder, float(dt_s))

            def derivative(y: np.ndarray) -> np.ndarray:
                return matrix @ y
        else:
            def derivative(y: np.ndarray) -> np.ndarray:
                return savgol_filter(y, window_length=window, polyorder=self.polyorder, deriv=1, delta=dt_s)

        speed = np.asarray(speed_mps, dtype=np.float64)
        yaw = np.unwrap(np.asarray(yaw_rad, dtype=np.float64))
        lon_acc = derivative(speed)
        yaw_rate = derivative(yaw)
        lat_acc = speed * yaw_rate
        return dict(
            zip(
                names,
                (
                    lon_acc,
                    lat_acc,
                    np.hypot(derivative(lon_acc), derivative(lat_acc)),
                    derivative(lon_acc),
                    yaw_rate,
                    derivative(yaw_rate),
                ),
            )
        )

    def compute(self, log: EpisodeLog) -> ComfortResult:
        return self.within_bounds(self.kinematics(log))

    def out_of_bounds(self, s: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Series name -> (T,) bool: the ticks where `kinematics` series `s` leave their bound (NaN does)."""
        return {name: ~((s[name] >= lo) & (s[name] <= hi)) for name, (lo, hi) in self.bounds.ranges().items()}

    def within_bounds(self, s: dict[str, np.ndarray]) -> ComfortResult:
        """The verdict on `kinematics` series."""
        failed = tuple(name for name, out in self.out_of_bounds(s).items() if out.any())
        return ComfortResult(comfort=float(not failed), failed_bounds=failed, series=s)


SPEC = MetricSpec(
    name=Comfort.name,
    tier="closed_loop",
    columns=(Column("comfort", "comfort"),),
    depends_on=("ego_speed_mps", "ego_boxes", "dt_s"),
    choices={
        "comfort_derivatives": f"Savitzky-Golay polyorder {SAVGOL_POLYORDER}, window {SAVGOL_WINDOW_TICKS} ticks "
        "(or the largest odd window <= T), deriv 1, delta dt; longitudinal acceleration from the signed speed, "
        "yaw rate from the unwrapped box yaw, lateral acceleration = speed x yaw rate; yaw acceleration and "
        "longitudinal jerk differentiate the smoothed series; jerk = |d/dt of the body-frame (lon, lat) "
        "acceleration vector| (nuPlan: d|a|/dt); episodes under 3 ticks are comfortable by default",
    },
)
