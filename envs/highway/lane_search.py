"""highway-env's closest-lane search, skipping the lanes that cannot be the closest.

Every vehicle's every step (`Vehicle.on_state_update`) asks `RoadNetwork.get_closest_lane_index`, which
computes `lane.distance_with_heading` for every lane of the network and takes the first smallest. Here the
lanes are visited nearest first by a lower bound of that distance (the distance from the position to a box
around the lane), and the search stops at the first lane whose bound exceeds the best distance found: the
lanes left out are farther than it, so the answer is upstream's, computed by the same lane methods.

Why the bound holds: a lane's distance is |lateral| + the longitudinal overshoot beyond its ends + a
heading term >= 0, in its local coordinates. For a straight lane |lateral| and the overshoot are the legs
of a right triangle whose hypotenuse is the Euclidean distance to the segment; for a circular lane
|lateral| is the distance to the circle and the overshoot, an arc length, is at least the chord to the
arc's end; so either distance is at least the Euclidean distance to the lane's centreline, and that to any
box around it (the segment's, or the whole circle's). A sine lane's lateral is its straight base's minus at
most its amplitude, so its bound is the base's less the amplitude. Other lane types get 0 (always visited).
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.road import LaneIndex, RoadNetwork

BOUND_SLACK_M = 1e-6  # the bound is lowered by this, so rounding in the lane's own arithmetic cannot cross it


def lane_box_and_slack(lane: AbstractLane) -> tuple[np.ndarray, float]:
    """(xmin, ymin, xmax, ymax) around the lane's centreline, and what the bound must subtract, m."""
    if isinstance(lane, SineLane):  # before StraightLane: a sine lane is one
        lo, hi = np.minimum(lane.start, lane.end), np.maximum(lane.start, lane.end)
        return np.r_[lo, hi], abs(float(lane.amplitude)) + BOUND_SLACK_M
    if isinstance(lane, StraightLane):
        lo, hi = np.minimum(lane.start, lane.end), np.maximum(lane.start, lane.end)
        return np.r_[lo, hi], BOUND_SLACK_M
    if isinstance(lane, CircularLane):
        r = abs(float(lane.radius))
        return np.r_[lane.center - r, lane.center + r], BOUND_SLACK_M
    return np.array([-np.inf, -np.inf, np.inf, np.inf]), BOUND_SLACK_M


class BoundedLaneSearch(RoadNetwork):
    """`RoadNetwork` whose `get_closest_lane_index` visits only the lanes that can be the closest. Adds no
    state but its lane boxes (rebuilt when a lane is added), so a network upstream built can take this
    class (`network.__class__ = ...`) as it is."""

    _lane_table: tuple[list, list, np.ndarray, np.ndarray] | None = None  # indexes, lanes, boxes (L, 4), slack (L,)

    def add_lane(self, _from: str, _to: str, lane: AbstractLane) -> None:
        super().add_lane(_from, _to, lane)
        self._lane_table = None

    def _table(self) -> tuple[list, list, np.ndarray, np.ndarray]:
        if self._lane_table is None:
            indexes, lanes = [], []
            for _from, to_dict in self.graph.items():  # upstream's order: its first smallest is ours
                for _to, lane_list in to_dict.items():
                    for _id, lane in enumerate(lane_list):
                        indexes.append((_from, _to, _id))
                        lanes.append(lane)
            boxes, slack = zip(*(lane_box_and_slack(lane) for lane in lanes)) if lanes else ((), ())
            self._lane_table = (indexes, lanes, np.array(boxes, dtype=np.float64).reshape(-1, 4),
                                np.array(slack, dtype=np.float64))
        return self._lane_table

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None) -> LaneIndex:
        indexes, lanes, boxes, slack = self._table()
        x, y = float(position[0]), float(position[1])
        if not lanes or not (np.isfinite(x) and np.isfinite(y)):
            return super().get_closest_lane_index(position, heading)
        dx = np.maximum(np.maximum(boxes[:, 0] - x, x - boxes[:, 2]), 0.0)
        dy = np.maximum(np.maximum(boxes[:, 1] - y, y - boxes[:, 3]), 0.0)
        bound = np.hypot(dx, dy) - slack  # (L,) at most each lane's distance
        best_distance, best = np.inf, -1
        for i in np.argsort(bound, kind="stable").tolist():
            if bound[i] > best_distance:
                break  # this lane and every one after it are farther than the best
            distance = lanes[i].distance_with_heading(position, heading)
            if distance != distance:  # NaN: upstream's argmin would pick it; leave the case to upstream
                return super().get_closest_lane_index(position, heading)
            if distance < best_distance or (distance == best_distance and i < best):
                best_distance, best = distance, i
        if best < 0:  # no finite distance (upstream's argmin then takes the first lane)
            return super().get_closest_lane_index(position, heading)
        return indexes[best]
