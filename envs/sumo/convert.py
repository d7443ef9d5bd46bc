"""SUMO pose conventions <-> the scene contract.

SUMO reports a vehicle's position as the centre of its FRONT bumper and its angle in degrees
clockwise from north (0 = north, 90 = east). The scene contract (`envs.scene`) uses the box centre
and yaw in radians counter-clockwise from east (x east, y north). So

    yaw_rad   = radians(90 - angle_deg)        angle_deg = 90 - degrees(yaw_rad)
    centre    = front - length / 2 * (cos yaw, sin yaw)
    front     = centre + length / 2 * (cos yaw, sin yaw)

All functions broadcast over numpy arrays.
"""

from __future__ import annotations

import numpy as np

from envs.geometry import wrap_angle


def sumo_angle_to_yaw(angle_deg: np.ndarray | float) -> np.ndarray | float:
    """SUMO angle (degrees, clockwise from north) -> yaw (radians, CCW from east) in [-pi, pi)."""
    return wrap_angle(np.radians(90.0 - np.asarray(angle_deg, dtype=np.float64)))


def yaw_to_sumo_angle(yaw_rad: np.ndarray | float) -> np.ndarray | float:
    """Yaw (radians, CCW from east) -> SUMO angle (degrees, clockwise from north) in [0, 360)."""
    return np.mod(90.0 - np.degrees(np.asarray(yaw_rad, dtype=np.float64)), 360.0)


def front_to_centre(
    x_front_m: np.ndarray | float, y_front_m: np.ndarray | float, yaw_rad: np.ndarray | float, length_m: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Front-bumper centre -> box centre (moves back by half the length along the heading)."""
    half = 0.5 * np.asarray(length_m, dtype=np.float64)
    return (
        np.asarray(x_front_m, dtype=np.float64) - half * np.cos(yaw_rad),
        np.asarray(y_front_m, dtype=np.float64) - half * np.sin(yaw_rad),
    )


def centre_to_front(
    x_m: np.ndarray | float, y_m: np.ndarray | float, yaw_rad: np.ndarray | float, length_m: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Box centre -> front-bumper centre; inverse of `front_to_centre`."""
    half = 0.5 * np.asarray(length_m, dtype=np.float64)
    return (
        np.asarray(x_m, dtype=np.float64) + half * np.cos(yaw_rad),
        np.asarray(y_m, dtype=np.float64) + half * np.sin(yaw_rad),
    )


def sumo_to_box(
    x_front_m: np.ndarray | float,
    y_front_m: np.ndarray | float,
    angle_deg: np.ndarray | float,
    length_m: np.ndarray | float,
    width_m: np.ndarray | float,
) -> np.ndarray:
    """SUMO pose (front bumper, angle) + size -> (..., 5) boxes (x_m, y_m, yaw_rad, length_m, width_m)."""
    yaw = sumo_angle_to_yaw(angle_deg)
    x, y = front_to_centre(x_front_m, y_front_m, yaw, length_m)
    length = np.asarray(length_m, dtype=np.float64)
    width = np.asarray(width_m, dtype=np.float64)
    return np.stack(np.broadcast_arrays(x, y, yaw, length, width), axis=-1)


def box_to_sumo(box: np.ndarray) -> tuple[float, float, float]:
    """(5,) box -> (x_front_m, y_front_m, angle_deg) as `vehicle.moveToXY` wants them."""
    x, y, yaw, length, _ = (float(v) for v in box)
    xf, yf = centre_to_front(x, y, yaw, length)
    return float(xf), float(yf), float(yaw_to_sumo_angle(yaw))


def sumo_velocity(speed_mps: np.ndarray | float, angle_deg: np.ndarray | float) -> np.ndarray:
    """Speed along the heading -> (..., 2) world-frame velocity."""
    yaw = sumo_angle_to_yaw(angle_deg)
    speed = np.asarray(speed_mps, dtype=np.float64)
    return np.stack([speed * np.cos(yaw), speed * np.sin(yaw)], axis=-1)
