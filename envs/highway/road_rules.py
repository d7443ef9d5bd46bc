"""highway-env's intersection road rules with each vehicle's prediction made once per enforcement.

highway-env's `RegulatedRoad.enforce_road_rules` (every 5 ticks at 10 Hz) tests every vehicle pair for a
possible conflict, and its `is_conflict_possible` predicts both vehicles' constant-speed trajectories for
each pair: N(N-1) predictions for N vehicles, where N suffice. The kinematic ego's prediction is the
costly one: it deep-copies the ego, and with it the whole road (every vehicle and lane), to step the copy.
Here each vehicle is predicted once per enforcement and upstream's own test runs on the kept predictions,
and the ego's copy shares the road instead of copying it (the copy only reads the road while it steps).
The values are the same: nothing a prediction reads (position, heading, speed, lane, route, the ego's
steering) changes while the rules are enforced, which set only target speeds, colours and yield flags
(`tests/envs/test_highway_road_rules.py` steps the intersection beside upstream's rules and compares every
vehicle, tick by tick, and counts N predictions per enforcement).
"""

from __future__ import annotations

import copy

import numpy as np
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.kinematics import Vehicle


class _Predicted:
    """A vehicle as `RegulatedRoad.is_conflict_possible` reads it, its prediction already made."""

    __slots__ = ("LENGTH", "WIDTH", "_prediction")

    def __init__(self, vehicle, prediction) -> None:
        self.LENGTH, self.WIDTH, self._prediction = vehicle.LENGTH, vehicle.WIDTH, prediction

    def predict_trajectory_constant_speed(self, times):
        return self._prediction


class RoadRulesPredictingOnce(RegulatedRoad):
    """`RegulatedRoad` whose road rules predict each vehicle once per enforcement. Adds no state outside
    an enforcement, so a road upstream built can take this class (`road.__class__ = ...`) as it is."""

    _predictions: dict | None = None  # during an enforcement: (vehicle id, horizon, step) -> prediction

    def enforce_road_rules(self) -> None:
        self._predictions = {}
        try:
            super().enforce_road_rules()
        finally:
            self._predictions = None

    def is_conflict_possible(self, v1, v2, horizon: int = 3, step: float = 0.25) -> bool:
        if self._predictions is None:  # asked outside an enforcement: nothing kept to reuse
            return RegulatedRoad.is_conflict_possible(v1, v2, horizon, step)
        return RegulatedRoad.is_conflict_possible(self._predicted(v1, horizon, step),
                                                  self._predicted(v2, horizon, step), horizon, step)

    def _predicted(self, vehicle, horizon: int, step: float) -> _Predicted:
        key = (id(vehicle), horizon, step)  # the vehicles all live through the enforcement: ids stay theirs
        if key not in self._predictions:
            times = np.arange(step, horizon, step)  # the times upstream's test predicts at
            if type(vehicle).predict_trajectory_constant_speed is Vehicle.predict_trajectory_constant_speed:
                prediction = _kinematic_prediction_sharing_the_road(vehicle, times)
            else:
                prediction = vehicle.predict_trajectory_constant_speed(times)
            self._predictions[key] = _Predicted(vehicle, prediction)
        return self._predictions[key]


def _kinematic_prediction_sharing_the_road(vehicle: Vehicle, times: np.ndarray) -> tuple[list, list]:
    """`Vehicle.predict_trajectory_constant_speed` (highway-env 1.12) step for step, on a copy of the vehicle
    that shares its road: upstream's `copy.deepcopy(self)` copies the road with it, every vehicle and lane,
    though stepping the copy only reads the road (its closest lane; the copy's own history is its own)."""
    if vehicle.prediction_type == "zero_steering":
        action = {"acceleration": 0.0, "steering": 0.0}
    elif vehicle.prediction_type == "constant_steering":
        action = {"acceleration": 0.0, "steering": vehicle.action["steering"]}
    else:
        raise ValueError("Unknown predition type")
    dt = np.diff(np.concatenate(([0.0], times)))
    positions, headings = [], []
    v = copy.deepcopy(vehicle, memo={id(vehicle.road): vehicle.road})
    v.act(action)
    for t in dt:
        v.step(t)
        positions.append(v.position.copy())
        headings.append(v.heading)
    return positions, headings

