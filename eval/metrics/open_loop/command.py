"""Driving command derived from the ego's logged future (nuScenes planning protocol)."""

from __future__ import annotations

import numpy as np

from envs.scene import Command

COMMAND_LATERAL_THRESHOLD_M = 2.0  # |final lateral offset| at which the command turns


def command_from_future(future_xy: np.ndarray) -> int | np.ndarray:
    """(T, 2) or (..., T, 2) ego-frame future (x forward, y left) -> `Command` value(s).

    RIGHT if the final lateral offset y <= -2 m, LEFT if y >= 2 m, else STRAIGHT (both
    thresholds inclusive). Returns an int for a single trajectory, else an int array (...,).
    """
    future_xy = np.asarray(future_xy, dtype=np.float64)
    if future_xy.ndim < 2 or future_xy.shape[-1] != 2 or future_xy.shape[-2] == 0:
        raise ValueError(f"future_xy must be (..., T>0, 2), got {future_xy.shape}")
    final_y_m = future_xy[..., -1, 1]
    command = np.full(final_y_m.shape, int(Command.STRAIGHT), dtype=np.int64)
    command[final_y_m >= COMMAND_LATERAL_THRESHOLD_M] = int(Command.LEFT)
    command[final_y_m <= -COMMAND_LATERAL_THRESHOLD_M] = int(Command.RIGHT)
    return int(command) if command.ndim == 0 else command
