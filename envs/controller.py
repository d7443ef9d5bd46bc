"""Trajectory tracking: planned waypoints -> (acceleration, steering) at the simulator rate.

The plan is fixed in the world frame when it is received and tracked until the next plan arrives.
Steering: pure pursuit of the planned path by the box centre, for a kinematic bicycle referenced at
its centre (`envs.sumo.kinematics`): with the axles `wheelbase / 2` either side, whose centre moves at
a slip angle off its heading (highway-env's ego), or with the rear axle at the centre, which moves
along the heading (SUMO's ego, as SUMO moves its vehicles). Speed: a PI loop on the speed profile the
waypoints imply, with the planned acceleration fed forward one actuator lag ahead; a plan that ends
at rest is stopped by its end even if the ego lags its speed profile.

Backwards: the ego never reverses; planned motion backwards is not executed. A waypoint that lies
behind the previous one along the direction of travel (the ego's heading for the first waypoint, then
the direction of the last segment driven) is held at the previous one, so the ego stands still for
it (`forward_part`). A plan wholly behind the ego brakes it to a stop, where it stays, never turning
round to chase the points; a plan that turns back halfway ends at rest where it turns. Displacements
shorter than `min_direction_segment_m` have no direction and are kept as they are (plans at rest
jitter by centimetres about the origin). Speeds are clamped at 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.geometry import ego_to_world, polyline_arclength
from envs.scene import EgoState
from envs.trajectory import PLAN_DT_S, PLAN_STEPS

_SPEED_KNOTS_S = (np.arange(PLAN_STEPS) + 0.5) * PLAN_DT_S  # mid-times of the plan's segments
_ACCELERATION_KNOTS_S = np.arange(1, PLAN_STEPS) * PLAN_DT_S  # where one segment's speed meets the next's


@dataclass(frozen=True)
class ControllerConfig:
    lookahead_time_s: float = 0.5  # pure-pursuit lookahead = max(min_lookahead_m, speed * this)
    min_lookahead_m: float = 3.0
    min_direction_segment_m: float = 0.05  # shorter plan segments (a plan coming to rest, centimetre
    # jitter at rest) give no direction: neither a steering target nor a backwards motion
    max_steering_rad: float = 0.6
    speed_gain_per_s: float = 1.5  # P gain: m/s^2 per m/s of speed error
    speed_integral_gain_per_s2: float = 0.2  # I gain; the integral is held while the command saturates
    max_acceleration_mps2: float = 3.0
    max_deceleration_mps2: float = 6.0
    acceleration_lag_s: float = 0.2  # first-order actuator lag on the commanded acceleration (as nuPlan's tracker)
    stop_distance_m: float = 0.5  # a plan that moves less than this over 3 s means "stop"
    stop_brake_floor_mps2: float = 1.0  # least braking while stopping, so speed reaches 0 in finite time
    rest_speed_mps: float = 0.1  # a plan whose last segment is slower than this ends at rest
    min_stop_room_m: float = 0.05  # braking to rest at the plan's end assumes at least this much room


class TrajectoryController:
    def __init__(self, wheelbase_m: float, config: ControllerConfig = ControllerConfig(), centre_slips: bool = True):
        self.wheelbase_m = wheelbase_m
        self.centre_slips = centre_slips  # the bicycle's form (`envs.sumo.kinematics.bicycle_step`)
        self.config = config
        self.reset()

    def reset(self, acceleration_mps2: float = 0.0) -> None:
        """Forget the plan; the actuator lag starts at `acceleration_mps2` (a car already accelerating)."""
        self._path_xy: np.ndarray | None = None  # (7, 2) world: plan origin + 6 waypoints
        self._path_s: np.ndarray | None = None
        self._plan_time_s = 0.0
        self._speed_error_integral = 0.0
        self._acceleration_mps2 = float(acceleration_mps2)  # output of the actuator lag

    def set_plan(self, waypoints_ego_m: np.ndarray, ego: EgoState, time_s: float) -> None:
        """Fix a new plan (ego frame at `ego`) in the world frame."""
        forward = forward_part(np.asarray(waypoints_ego_m, dtype=np.float64), self.config.min_direction_segment_m)
        local = np.concatenate([np.zeros((1, 2)), forward])
        self._path_xy = ego_to_world(local, ego.xy, ego.yaw_rad)
        self._path_s = polyline_arclength(self._path_xy)
        self._plan_time_s = time_s
        # what every tick of this plan reads, computed once
        self._path_ab = self._path_xy[1:] - self._path_xy[:-1]
        self._seg_speeds = np.diff(self._path_s) / PLAN_DT_S  # (6,) mean speed of each 0.5 s segment
        self._seg_accelerations = np.diff(self._seg_speeds) / PLAN_DT_S  # (5,)

    def _planned_speed(self, t_s: float) -> float:
        """Speed of the plan at `t_s` after it was made, m/s: linear through the mean speeds of its 0.5 s
        segments (at their mid-times), extended with the first segment's slope back to the plan's start."""
        seg_speeds, knots_t = self._seg_speeds, _SPEED_KNOTS_S
        if t_s < knots_t[0] and PLAN_STEPS > 1:
            return float(seg_speeds[0] + (t_s - knots_t[0]) * (seg_speeds[1] - seg_speeds[0]) / PLAN_DT_S)
        return float(np.interp(t_s, knots_t, seg_speeds))

    def _planned_acceleration(self, t_s: float) -> float:
        """Acceleration of the plan at `t_s`, m/s^2: linear through the segment-to-segment changes of speed."""
        if PLAN_STEPS < 2:
            return 0.0
        return float(np.interp(t_s, _ACCELERATION_KNOTS_S, self._seg_accelerations))

    def control(self, ego: EgoState, time_s: float, dt_s: float) -> tuple[float, float]:
        """(acceleration m/s^2, steering rad, positive left) for the next tick."""
        accel, steer = self._command(ego, time_s, dt_s)
        blend = min(1.0, dt_s / max(self.config.acceleration_lag_s, 1e-9))
        self._acceleration_mps2 += blend * (accel - self._acceleration_mps2)
        # Braking stops the ego, it does not push it backwards (the lag would carry it through standstill).
        self._acceleration_mps2 = max(self._acceleration_mps2, -ego.speed_mps / dt_s)
        return self._acceleration_mps2, steer

    def _command(self, ego: EgoState, time_s: float, dt_s: float) -> tuple[float, float]:
        c = self.config
        if self._path_xy is None or self._path_s[-1] < c.stop_distance_m:
            return self._stop(ego, dt_s), 0.0
        t = time_s - self._plan_time_s
        target_speed = max(0.0, self._planned_speed(t))
        # Feed the acceleration planned one actuator lag ahead forward: it then acts on time.
        feed_forward = self._planned_acceleration(t + c.acceleration_lag_s)
        error = target_speed - ego.speed_mps
        accel = feed_forward + c.speed_gain_per_s * error + c.speed_integral_gain_per_s2 * self._speed_error_integral
        if -c.max_deceleration_mps2 < accel < c.max_acceleration_mps2:  # no integral windup while saturated
            self._speed_error_integral = float(np.clip(self._speed_error_integral + error * dt_s, -5.0, 5.0))
        if target_speed <= 0.0:
            return self._stop(ego, dt_s), self._steer(ego)
        if self._path_s[-1] - self._path_s[-2] < c.rest_speed_mps * PLAN_DT_S:
            # The plan ends at rest: stop by its end even when behind its speed profile (0.5 s waypoints
            # blur a sharp stop).
            room = self._path_s[-1] - self._progress(ego)
            accel = min(accel, -ego.speed_mps**2 / (2 * max(room, c.min_stop_room_m)))
        accel = float(np.clip(accel, -c.max_deceleration_mps2, c.max_acceleration_mps2))
        return accel, self._steer(ego)

    def _stop(self, ego: EgoState, dt_s: float) -> float:
        """Braking that settles at standstill within one tick, never driving backwards."""
        c = self.config
        self._speed_error_integral = 0.0
        if ego.speed_mps <= 0.0:
            return 0.0
        brake = c.speed_gain_per_s * ego.speed_mps + c.stop_brake_floor_mps2
        return float(-min(c.max_deceleration_mps2, brake, ego.speed_mps / dt_s))

    def _progress(self, ego: EgoState) -> float:
        """Arclength of the ego's closest point on the plan's path, m."""
        a, ab = self._path_xy[:-1], self._path_ab
        t = np.clip(((ego.xy - a) * ab).sum(1) / np.maximum((ab**2).sum(1), 1e-12), 0.0, 1.0)
        foot = a + t[:, None] * ab
        i = int(np.argmin(((foot - ego.xy) ** 2).sum(1)))
        return float(self._path_s[i] + t[i] * np.linalg.norm(ab[i]))

    def _steer(self, ego: EgoState) -> float:
        c = self.config
        ab = self._path_ab
        s_ego = self._progress(ego)
        lookahead = max(c.min_lookahead_m, abs(ego.speed_mps) * c.lookahead_time_s)
        s_target = s_ego + lookahead
        if s_target <= self._path_s[-1]:
            target = np.array([np.interp(s_target, self._path_s, self._path_xy[:, k]) for k in range(2)])
        else:  # beyond the plan's end: extend along its last segment that is long enough to have a direction
            long_enough = np.flatnonzero(np.linalg.norm(ab, axis=1) >= c.min_direction_segment_m)
            if not len(long_enough):
                return 0.0
            last = ab[long_enough[-1]]
            target = self._path_xy[-1] + last / np.linalg.norm(last) * (s_target - self._path_s[-1])
        dx, dy = target - ego.xy
        alpha = np.arctan2(dy, dx) - ego.yaw_rad
        distance = max(np.hypot(dx, dy), 1e-3)
        if not self.centre_slips:  # the arc to the target leaves along the heading: curvature 2 sin(alpha) / d
            steer = np.arctan(2.0 * np.sin(alpha) * self.wheelbase_m / distance)
            return float(np.clip(steer, -c.max_steering_rad, c.max_steering_rad))
        # Pure pursuit of the box centre: the arc to the target leaves along the centre's velocity, which
        # slips by beta off the heading, and has the curvature 2 sin(beta) / wheelbase the steering gives
        # it: tan(beta) = L sin(alpha) / (d + L cos(alpha)), tan(steer) = 2 tan(beta).
        length = self.wheelbase_m
        tan_beta = length * np.sin(alpha) / max(distance + length * np.cos(alpha), 1e-3)
        steer = np.arctan(2.0 * tan_beta)
        return float(np.clip(steer, -c.max_steering_rad, c.max_steering_rad))


def forward_part(waypoints_ego_m: np.ndarray, min_segment_m: float) -> np.ndarray:
    """The plan with its backwards motion taken out: (PLAN_STEPS, 2) ego-frame waypoints, metres.

    Walking from the reference (first the ego: the origin, heading +x; then the last waypoint that set
    a direction of travel), a waypoint whose displacement from the reference points backwards (at more
    than 90 degrees from the direction of travel) is replaced by the reference: the ego holds still
    instead of reversing. Displacements under `min_segment_m` have no direction: such a waypoint is
    kept as it is and does not move the reference. A plan without backwards motion comes back
    unchanged, value for value."""
    out = np.array(waypoints_ego_m, dtype=np.float64)
    reference, direction = np.zeros(2), np.array([1.0, 0.0])
    for i, waypoint in enumerate(out):
        step = waypoint - reference
        length = float(np.hypot(step[0], step[1]))
        if length < min_segment_m:
            continue
        if float(step @ direction) < 0.0:
            out[i] = reference
            continue
        reference, direction = waypoint.copy(), step / length
    return out
