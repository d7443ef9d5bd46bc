"""The ego's kinematic bicycle, integrated in the scene's world frame (by the SUMO backend, and by the
pseudo-simulation for both simulators).

The reference point is the box centre. Two forms:

- `centre_slips=True`, highway-env's `Vehicle.step` (which uses the car length where this uses the
  wheelbase): the axles sit `wheelbase / 2` in front of and behind the centre, and the centre moves at
  the slip angle beta = atan(tan(steering) / 2) off the heading. With lr = wheelbase / 2:

      x'   = v cos(yaw + beta)        y' = v sin(yaw + beta)
      yaw' = v sin(beta) / lr         v' = acceleration

- `centre_slips=False`, how SUMO moves its own vehicles (their angle is the body's direction along
  the lane, and the centre moves along it): the rear axle at the centre, the front one a wheelbase
  ahead, beta = 0 and yaw' = v tan(steering) / wheelbase. The SUMO ego moves this way, so that its
  motion is the motion of SUMO's driver, whose logs are the expert's on SUMO.

Speed stays in [0, max_speed]: braking stops the car, it does not reverse. One step uses the mean
of the old and new speed and the mid-step heading, so a straight run covers v0 t + a t^2 / 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class BicycleState:
    x_m: float  # box centre, world frame
    y_m: float
    yaw_rad: float
    speed_mps: float
    acceleration_mps2: float = 0.0  # realised over the last step
    yaw_rate_radps: float = 0.0


def bicycle_step(
    state: BicycleState,
    acceleration_mps2: float,
    steering_rad: float,
    dt_s: float,
    wheelbase_m: float,
    max_speed_mps: float,
    centre_slips: bool = True,
) -> BicycleState:
    v0 = state.speed_mps
    v1 = min(max(v0 + acceleration_mps2 * dt_s, 0.0), max_speed_mps)
    v_mean = 0.5 * (v0 + v1)
    if centre_slips:
        beta = math.atan(0.5 * math.tan(steering_rad))
        yaw_rate = v_mean * math.sin(beta) / (0.5 * wheelbase_m)
    else:
        beta = 0.0
        yaw_rate = v_mean * math.tan(steering_rad) / wheelbase_m
    yaw_mid = state.yaw_rad + 0.5 * yaw_rate * dt_s
    x = state.x_m + v_mean * math.cos(yaw_mid + beta) * dt_s
    y = state.y_m + v_mean * math.sin(yaw_mid + beta) * dt_s
    yaw = math.remainder(state.yaw_rad + yaw_rate * dt_s, 2.0 * math.pi)
    return BicycleState(x, y, yaw, v1, (v1 - v0) / dt_s, yaw_rate)
