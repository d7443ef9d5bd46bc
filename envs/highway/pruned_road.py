"""highway-env's road with its all-pairs loops pre-filtered: the same answers, for a fraction of the work.

highway-env steps every vehicle pair through `handle_collisions` (a distance pre-check, then polygons) and
looks for a vehicle's leader and follower (`neighbour_vehicles`, asked several times per vehicle per tick
by IDM and MOBIL) by projecting every other vehicle and object onto the lane. Both are O(N^2) calls into
Python per tick. Here one numpy pass per call finds the pairs that can pass upstream's own tests, and only
those go on to upstream's code, in upstream's order:
- collisions: a pair is skipped where the centres are farther apart than upstream's pre-check allows,
  (diagonal_a + diagonal_b) / 2 + speed_a dt, by more than `PRUNE_SLACK_M` (upstream skips it too);
- neighbours: a road user is skipped where, in the lane's own coordinates (computed for all at once),
  it lies farther across or beyond the ends than `on_lane(..., margin=1)` admits (`_may_be_on_lane`).
  Lanes of other types, and connected-lane searches, are upstream's.
`install(env)` gives a freshly reset env these roads and `envs.highway.lane_search`'s network, on the
highway-env release whose code they mirror (`MIRRORED_RELEASE`); on another it leaves upstream's classes.
"""

from __future__ import annotations

import highway_env
import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.objects import Landmark

from envs.highway.lane_search import BoundedLaneSearch
from envs.highway.road_rules import RoadRulesPredictingOnce

MIRRORED_RELEASE = "1.12."  # the loops replaced here are highway-env 1.12's, line for line
PRUNE_SLACK_M = 1e-6  # pre-filters keep this much more than upstream's tests, so rounding cannot drop a pair
ON_LANE_MARGIN_M = 1.0  # `Road.neighbour_vehicles` asks `on_lane(..., margin=1)`


class PrunedRoad(Road):
    """`Road.step` and `Road.neighbour_vehicles` with their candidates pre-filtered (see the module)."""

    # While `act` runs: the road users and their positions (N, 2), gathered once for every neighbour search
    # the vehicles' decisions make (none of them moves or joins the road until `step`).
    _acting: tuple[list, np.ndarray] | None = None

    def act(self) -> None:
        others = self.vehicles + self.objects
        self._acting = (others, _positions(others))
        try:
            super().act()
        finally:
            self._acting = None

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            vehicle.step(dt)
        vehicles, others = self.vehicles, self.vehicles + self.objects
        n = len(vehicles)
        if n == 0:
            return
        xy = _positions(others)
        diagonal = np.array([o.diagonal for o in others], dtype=np.float64)
        speed = np.array([v.speed for v in vehicles], dtype=np.float64)
        distance = np.hypot(xy[None, :, 0] - xy[:n, None, 0], xy[None, :, 1] - xy[:n, None, 1])  # (n, n + objects)
        reach = 0.5 * (diagonal[:n, None] + diagonal[None, :]) + speed[:, None] * dt + PRUNE_SLACK_M
        candidate = ~(distance > reach)  # upstream skips a pair only where its pre-check's ">" holds
        candidate[:, :n] &= np.triu(np.ones((n, n), dtype=bool), 1)  # each vehicle pair once, i < j, as upstream
        for i, j in zip(*np.nonzero(candidate)):  # row by row, columns ascending: upstream's order
            vehicles[i].handle_collisions(others[j], dt)

    def neighbour_vehicles(self, vehicle, lane_index=None):
        lane_index = lane_index or vehicle.lane_index
        if not lane_index or self.neighbour_vehicles_connected_lanes:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane = self.network.get_lane(lane_index)
        others, xy = self._acting if self._acting is not None else (self.vehicles + self.objects, None)
        if xy is None:
            xy = _positions(others)
        near = _may_be_on_lane(lane, xy)
        if near is None:
            return super().neighbour_vehicles(vehicle, lane_index)

        # upstream's loop (highway-env 1.12, one lane), over the road users that can be on the lane
        s = lane.local_coordinates(vehicle.position)[0]
        s_front = s_rear = None
        v_front = v_rear = None
        for k in near.tolist():
            v = others[k]
            if v is vehicle or isinstance(v, Landmark):
                continue
            s_v, lat_v = lane.local_coordinates(v.position)
            if not lane.on_lane(v.position, s_v, lat_v, margin=1):
                continue
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front = s_v
                v_front = v
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear = s_v
                v_rear = v
        return v_front, v_rear


def _positions(road_users: list) -> np.ndarray:
    """(N, 2) their positions, copied."""
    return np.array([o.position for o in road_users], dtype=np.float64).reshape(-1, 2)


def _may_be_on_lane(lane: AbstractLane, xy: np.ndarray) -> np.ndarray | None:
    """Indices (ascending) of the positions (N, 2) that `lane.on_lane(..., margin=1)` may admit: a necessary
    condition in the lane's own coordinates, computed for all at once and widened by `PRUNE_SLACK_M`;
    None for a lane type it does not cover. A straight lane admits |lateral| <= width / 2 + margin and
    -L <= longitudinal < length + L (L a vehicle length); a sine lane's lateral is its straight base's
    less at most its amplitude; a circular lane's |lateral| is the distance from its circle."""
    half = float(lane.width) / 2.0 + ON_LANE_MARGIN_M + PRUNE_SLACK_M
    if isinstance(lane, StraightLane):  # a SineLane is one
        d = xy - lane.start
        along = d @ lane.direction
        lateral = np.abs(d @ lane.direction_lateral)
        if isinstance(lane, SineLane):
            half += abs(float(lane.amplitude))
        reach = float(lane.VEHICLE_LENGTH) + PRUNE_SLACK_M
        keep = ~(lateral > half) & ~(along < -reach) & ~(along >= float(lane.length) + reach)
    elif isinstance(lane, CircularLane):
        keep = ~(np.abs(np.hypot(xy[:, 0] - lane.center[0], xy[:, 1] - lane.center[1]) - abs(float(lane.radius))) > half)
    else:
        return None
    return np.flatnonzero(keep)


class PrunedRegulatedRoad(RoadRulesPredictingOnce, PrunedRoad):
    """The intersection's road: its rules (`RegulatedRoad.step` enforces them, then steps the road as
    `PrunedRoad` does) predicting each vehicle once per enforcement."""


_OURS = {Road: PrunedRoad, RegulatedRoad: PrunedRegulatedRoad}


def install(env) -> None:
    """Give a freshly reset highway-env env our road and network classes (the same objects, the same
    state: the subclasses add none but caches). A road or network of another class, or another highway-env
    release than the one mirrored, is left as it is."""
    if not highway_env.__version__.startswith(MIRRORED_RELEASE):
        return
    road = env.road
    ours = _OURS.get(type(road))
    if ours is not None:
        road.__class__ = ours
    if type(road.network) is RoadNetwork:
        road.network.__class__ = BoundedLaneSearch
