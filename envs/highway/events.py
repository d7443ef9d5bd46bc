"""Scripted safety-critical events on highway-env's highway: a lead car that brakes hard, one in
stop-and-go traffic, a car stopped in the lane, a cut-in.

`stage_event` places one scripted car relative to the ego right after highway-env built the scene, and
clears the ego's lane (and the cutter's) of other traffic around them, so that the event is the one
the scenario describes. Until its onset the car drives as highway-env's IDM cars do, without lane
changes; from then on it plays the event:

- lead_brake: it starts in the ego's lane `gap_m` ahead at the ego's speed and brakes at
  `deceleration_mps2` to a stop (never backwards), then stands.
- stop_and_go: as lead_brake, but it brakes only to `low_speed_mps`, then speeds up at
  `acceleration_mps2` to the speed it had at the onset, brakes again, and so on: a stop-and-go wave.
- stopped_car: a car stands in the ego's lane `gap_m` ahead from the start (a highway-env obstacle,
  STATIC in the scene), the ego starting at `ego_speed_mps`; there is no onset, the gap is the start's.
- cut_in: it starts in the next lane (`side`), `relative_speed_mps` slower than the ego (and holds
  that until the onset, a scripted speed within `SCRIPTED_ACCEL_MPS2`), placed so
  that it is `gap_m` ahead (bumper to bumper) at `onset_s` if the ego holds its speed. The onset is the
  first tick at which the ego is at most `gap_m` behind it (not before `CUT_IN_EARLIEST_S`, and
  `CUT_IN_MAX_WAIT_S` after `onset_s` at the latest): the gap is the drawn one whatever speed the ego
  chose, and the onset time is measured. It then changes into the ego's lane with highway-env's own
  lane-change steering, its IDM speed kept.

What happened is measured, not assumed: `EventVehicle.outcome()` gives the gap and the ego's speed at
the onset beside the drawn parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle

CLEAR_BEHIND_M = 20.0  # other traffic removed from the event's lanes this far behind the ego ...
CLEAR_AHEAD_M = 60.0  # ... and this far ahead of the event's car
CUT_IN_MAX_WAIT_S = 3.0  # a cut-in waits this long past `onset_s` for the ego to close to `gap_m`
CUT_IN_EARLIEST_S = 1.0  # and never starts before the planner has seen the car for this long
SCRIPTED_ACCEL_MPS2 = 6.0  # the most a scripted speed change takes per second


# Measured at the onset (None before it): its time, the gap, the ego's speed, how fast the ego closes in.
ONSET_FIELDS = ("onset_at_s", "gap_at_onset_m", "ego_speed_at_onset_mps", "closing_speed_at_onset_mps")


class EventVehicle(IDMVehicle):
    """An IDM car without lane changes that plays a drawn event from its onset (`stage_event`)."""

    def __init__(self, road, position, heading: float, speed: float, event: dict, ego: Vehicle,
                 clock_s: Callable[[], float], sim_dt_s: float, cut_in_lane=None):
        super().__init__(road, position, heading=heading, speed=speed, target_speed=speed)
        self.enable_lane_change = False
        self.event = dict(event)
        self._ego = ego
        self._clock_s = clock_s
        self._dt_s = sim_dt_s
        self._cut_in_lane = cut_in_lane
        self._at_onset: dict[str, float] | None = None
        self._cruise_mps, self._braking = float(speed), True

    def act(self, action=None) -> None:
        if self.crashed:
            return
        if self._at_onset is None and not self._onset_now():
            super().act()
            if self.event["kind"] == "cut_in":
                # Scripted, as an OpenSCENARIO speed action: it holds the drawn speed below the ego's,
                # whatever the ego does, so the closing speed at the onset is the drawn one.
                wanted = max(0.0, float(self._ego.speed) - self.event["relative_speed_mps"])
                self.action["acceleration"] = float(np.clip((wanted - self.speed) / self._dt_s,
                                                            -SCRIPTED_ACCEL_MPS2, SCRIPTED_ACCEL_MPS2))
            return
        if self._at_onset is None:
            self._cruise_mps, self._braking = float(self.speed), True  # stop_and_go's upper speed
            self._at_onset = {"onset_at_s": round(self._clock_s(), 3), "gap_at_onset_m": round(self.gap_to_ego_m(), 3),
                              "ego_speed_at_onset_mps": round(float(self._ego.speed), 3),
                              "closing_speed_at_onset_mps": round(float(self._ego.speed - self.speed), 3)}
        if self.event["kind"] == "cut_in":
            self.target_lane_index = self._cut_in_lane
            super().act()
            return
        # lead_brake and stop_and_go: keep the lane, follow the scripted speed
        self.follow_road()
        steering = float(np.clip(self.steering_control(self.target_lane_index), -self.MAX_STEERING_ANGLE,
                                 self.MAX_STEERING_ANGLE))
        Vehicle.act(self, {"steering": steering, "acceleration": self._scripted_acceleration()})

    def _scripted_acceleration(self) -> float:
        """m/s^2. lead_brake: brake at the drawn rate to a stop (within this tick at most, never backwards).
        stop_and_go: brake to `low_speed_mps`, speed up to the speed it had at the onset, and again."""
        speed = max(float(self.speed), 0.0)
        if self.event["kind"] == "lead_brake":
            return -min(self.event["deceleration_mps2"], speed / self._dt_s)
        low, high = self.event["low_speed_mps"], self._cruise_mps
        if self._braking and speed <= low + 1e-6:
            self._braking = False
        elif not self._braking and speed >= high - 1e-6:
            self._braking = True
        if self._braking:
            return -min(self.event["deceleration_mps2"], (speed - low) / self._dt_s)
        return min(self.event["acceleration_mps2"], (high - speed) / self._dt_s)

    def _onset_now(self) -> bool:
        """lead_brake, stop_and_go: at `onset_s`. cut_in: once the ego has closed to `gap_m` (at `onset_s`
        if it held its speed), from `CUT_IN_EARLIEST_S` on and at `onset_s + CUT_IN_MAX_WAIT_S` at the latest."""
        t = self._clock_s() + 1e-9
        if self.event["kind"] != "cut_in":
            return t >= self.event["onset_s"]
        if t < CUT_IN_EARLIEST_S:
            return False
        return self.gap_to_ego_m() <= self.event["gap_m"] or t >= self.event["onset_s"] + CUT_IN_MAX_WAIT_S

    def gap_to_ego_m(self) -> float:
        """Bumper-to-bumper distance from the ego's front to this car's rear, along the ego's lane (m)."""
        lane = self.road.network.get_lane(self._ego.lane_index)
        ahead = lane.local_coordinates(self.position)[0] - lane.local_coordinates(self._ego.position)[0]
        return float(ahead - (self.LENGTH + self._ego.LENGTH) / 2.0)

    def outcome(self) -> dict:
        """The drawn parameters, and what the scene was at the onset (None before it)."""
        return {**self.event, **(self._at_onset or dict.fromkeys(ONSET_FIELDS))}


@dataclass(frozen=True)
class StoppedCar:
    """stopped_car: a car standing in the ego's lane from the start, a highway-env `Obstacle` (so the scene
    has it as a STATIC agent), `gap_m` ahead of the ego, which starts at `ego_speed_mps`."""

    obstacle: Obstacle
    at_start: dict

    def outcome(self) -> dict:
        return dict(self.at_start)


def stage_event(road, ego: Vehicle, event: dict, clock_s: Callable[[], float],
                sim_dt_s: float) -> EventVehicle | StoppedCar:
    """Put the event's car on `road` relative to `ego`, clear its lanes around the two, and return it.
    A cut-in from a side the road does not have comes from the other side (`side` says which)."""
    if event["kind"] == "stopped_car":
        return _stage_stopped_car(road, ego, event)
    network = road.network
    ego_from, ego_to, ego_lane_id = ego.lane_index
    lanes_here = len(network.graph[ego_from][ego_to])
    event = dict(event)
    lane_id = ego_lane_id
    if event["kind"] == "cut_in":
        step = -1 if event["side"] == "left" else 1  # highway-env numbers lanes from the left
        if not 0 <= ego_lane_id + step < lanes_here:
            step = -step
            event["side"] = "left" if step < 0 else "right"
        lane_id = ego_lane_id + step
    lane_index = (ego_from, ego_to, lane_id)
    lane = network.get_lane(lane_index)
    ego_s = lane.local_coordinates(ego.position)[0]
    speed = float(ego.speed) - float(event.get("relative_speed_mps", 0.0))
    # Placed so that the gap is the drawn one at the onset, if the ego holds its speed.
    closing_m = (float(ego.speed) - speed) * event["onset_s"]
    s = ego_s + (Vehicle.LENGTH + ego.LENGTH) / 2.0 + event["gap_m"] + closing_m
    car = EventVehicle(road, lane.position(s, 0.0), lane.heading_at(s), speed, event, ego, clock_s, sim_dt_s,
                       cut_in_lane=ego.lane_index)
    _clear_traffic(road, ego, {ego.lane_index, lane_index}, lane, ego_s, s)
    road.vehicles.append(car)
    return car


def _clear_traffic(road, ego: Vehicle, lanes: set, lane, ego_s: float, event_s: float) -> None:
    """Remove the other vehicles on `lanes` from `CLEAR_BEHIND_M` behind the ego (at `ego_s` along
    `lane`) to `CLEAR_AHEAD_M` beyond the event's car (at `event_s`); the highway's lanes run parallel."""
    def in_the_way(vehicle) -> bool:
        if vehicle is ego or vehicle.lane_index not in lanes:
            return False
        return ego_s - CLEAR_BEHIND_M <= lane.local_coordinates(vehicle.position)[0] <= event_s + CLEAR_AHEAD_M

    road.vehicles = [v for v in road.vehicles if not in_the_way(v)]


def _stage_stopped_car(road, ego: Vehicle, event: dict) -> StoppedCar:
    ego.speed = float(event["ego_speed_mps"])
    lane = road.network.get_lane(ego.lane_index)
    ego_s = lane.local_coordinates(ego.position)[0]
    s = ego_s + (Vehicle.LENGTH + ego.LENGTH) / 2.0 + event["gap_m"]
    obstacle = Obstacle(road, lane.position(s, 0.0), lane.heading_at(s))
    obstacle.LENGTH, obstacle.WIDTH = Vehicle.LENGTH, Vehicle.WIDTH  # a parked car, not highway-env's 2 m cube
    _clear_traffic(road, ego, {ego.lane_index}, lane, ego_s, s)
    road.objects.append(obstacle)
    speed = float(ego.speed)
    return StoppedCar(obstacle, {**event, "onset_at_s": 0.0, "gap_at_onset_m": round(float(event["gap_m"]), 3),
                                 "ego_speed_at_onset_mps": round(speed, 3), "closing_speed_at_onset_mps": round(speed, 3)})
