"""highway-env's road with its all-pairs loops pre-filtered: the same answers, for a fraction of the work.

highway-env steps every vehicle pair through `handle_collisions` (a distance pre-check, then polygons) and
looks for a vehicle's leader and follower (`neighbour_vehicles`, asked several times per vehicle per tick
by IDM and MOBIL) by projecting every other vehicle and object onto the lane. Both are O(N^2) calls into
Python per tick. Here one numpy pass per call finds the pairs that can pass upstream's own tests, and only
those go on to upstream's code, in upstream's order:
- collisions: a pair is skipped where the centres are farther apart than upstream's pre-check allows,
  (diagonal_a + diagonal_b) / 2 + speed_a dt, by more than `PRUNE_SLACK_M` (upstream skips it too);
- neighbours: a road user is skipped where its distance from a box around the lane exceeds how far
  from the lane's centreline `on_lane(..., margin=1)` admits anything: half the width plus the margin
  (laterally) plus a vehicle length (beyond either end), plus a sine lane's amplitude (the bound's
  argument is `envs.highway.lane_search`'s). Lanes of other types, and connected-lane searches, are
  upstream's.
`install(env)` gives a freshly reset env these roads and `envs.highway.lane_search`'s network.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.objects import Landmark

from envs.highway.lane_search import BoundedLaneSearch, lane_box_and_slack
from envs.highway.road_rules import RoadRulesPredictingOnce

PRUNE_SLACK_M = 1e-6  # pre-filters keep this much more than upstream's tests, so rounding cannot drop a pair
ON_LANE_MARGIN_M = 1.0  # `Road.neighbour_vehicles` asks `on_lane(..., margin=1)`


class PrunedRoad(Road):
    """`Road.step` and `Road.neighbour_vehicles` with their candidates pre-filtered (see the module)."""

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            vehicle.step(dt)
        vehicles, others = self.vehicles, self.vehicles + self.objects
        n = len(vehicles)
        if n == 0:
            return
        xy = np.array([o.position for o in others], dtype=np.float64).reshape(-1, 2)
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
        reach = _on_lane_reach_m(lane)
        if reach is None:
            return super().neighbour_vehicles(vehicle, lane_index)
        (xmin, ymin, xmax, ymax), slack = lane_box_and_slack(lane)
        others = self.vehicles + self.objects
        xy = np.array([o.position for o in others], dtype=np.float64).reshape(-1, 2)
        dx = np.maximum(np.maximum(xmin - xy[:, 0], xy[:, 0] - xmax), 0.0)
        dy = np.maximum(np.maximum(ymin - xy[:, 1], xy[:, 1] - ymax), 0.0)
        near = np.flatnonzero(~(np.hypot(dx, dy) > reach + slack + PRUNE_SLACK_M))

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


def _on_lane_reach_m(lane: AbstractLane) -> float | None:
    """How far from the lane's centreline (before a sine lane's amplitude) `on_lane(margin=1)` admits a
    position: half its width plus the margin across, one vehicle length beyond either end; None where the
    lane's width or geometry is not one the bound covers."""
    if not isinstance(lane, (StraightLane, SineLane, CircularLane)):
        return None
    return float(lane.width) / 2.0 + ON_LANE_MARGIN_M + float(lane.VEHICLE_LENGTH)


class PrunedRegulatedRoad(RoadRulesPredictingOnce, PrunedRoad):
    """The intersection's road: its rules (`RegulatedRoad.step` enforces them, then steps the road as
    `PrunedRoad` does) predicting each vehicle once per enforcement."""


_OURS = {Road: PrunedRoad, RegulatedRoad: PrunedRegulatedRoad}


def install(env) -> None:
    """Give a freshly reset highway-env env our road and network classes (the same objects, the same
    state: the subclasses add none but caches). A road or network of another class is left as it is."""
    road = env.road
    ours = _OURS.get(type(road))
    if ours is not None:
        road.__class__ = ours
    if type(road.network) is RoadNetwork:
        road.network.__class__ = BoundedLaneSearch
