"""The privileged expert: follows the route with an ACC car-following model, yields by gap acceptance.

It reads the ground-truth `SceneFrame` (all agents, the route), so it is the progress reference of
closed loop and the expert log of open loop. On backends with an autopilot (SUMO) it hands the ego
to the simulator's own driver model instead.

Path: the route centerline, smoothed (highway-env's lanes do not always meet: the raw route kinks
at the roundabout's entries and exits, and tracking a kink cuts over the road edge).

Longitudinal, in the spirit of PDM-Closed (nuPlan): a few speed proposals are rolled out with
Treiber & Kesting's ACC model (IDM blended with the constant-acceleration heuristic, which does not
over-brake for a vehicle that cuts in close but no slower than the ego), jerk-limited from the
ego's current acceleration so that consecutive plans join smoothly. Each proposal drives towards
- the target speed: a fraction of the speed limit / route-curvature profile (the proposals differ here),
- the nearest agent on the path corridor ahead, and agents in a neighbouring lane predicted to cut in,
- a virtual stopped obstacle before any conflict point where a crossing agent (predicted at constant
  turn rate and speed) would occupy the corridor within `gap_acceptance_s` of the ego.
The fastest proposal that keeps a constant-velocity time to collision of `min_ttc_s` against the
predicted agents (the closed-loop TTC test, applied along the plan) is taken; if none does, the one
that does best, an emergency stop included. Lateral: the smoothed route centerline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.ndimage import maximum_filter1d, minimum_filter1d, uniform_filter1d

from envs.backend import AutopilotBackend
from envs.geometry import box_corners, boxes_overlap, polyline_arclength, world_to_ego, wrap_angle
from envs.scene import HISTORY_DT_S, SceneFrame, StaticMap
from envs.trajectory import PLAN_DT_S, PLAN_STEPS, PlannedTrajectory


@dataclass(frozen=True)
class ExpertConfig:
    # Target speed.
    max_speed_mps: float = 30.0
    speed_limit_margin_mps: float = 0.5  # stay this far under the limit
    comfort_lateral_accel_mps2: float = 3.0  # sets the speed in curves
    curve_decel_mps2: float = 1.5  # slow down ahead of curves at this rate
    min_target_speed_mps: float = 0.5
    # Car following: IDM parameters, blended with the constant-acceleration heuristic (ACC model).
    idm_max_accel_mps2: float = 1.5
    idm_comfort_decel_mps2: float = 2.0
    idm_time_headway_s: float = 1.5
    idm_jam_distance_m: float = 4.0
    acc_coolness: float = 0.99  # 0: plain IDM; near 1: trust the constant-acceleration heuristic
    # Limits of the planned speed profile: within the comfort bounds (-4.05 m/s^2, 4.13 m/s^3), with
    # room for the tracker's overshoot.
    max_decel_mps2: float = 3.5
    max_jerk_mps3: float = 2.5
    firm_decel_mps2: float = 4.0  # a firm stop, quick but within the comfort bound on deceleration
    firm_jerk_mps3: float = 20.0
    emergency_decel_mps2: float = 6.0  # an emergency stop, when every other proposal comes within
    emergency_jerk_mps3: float = 20.0  # `emergency_ttc_s` of a collision
    emergency_ttc_s: float = 0.5
    # Path.
    corridor_margin_m: float = 0.4  # added to the half widths of ego and agent
    path_preview_m: float = 150.0  # >= 3 s at the top speed, and room to see curves and conflicts coming
    path_step_m: float = 1.0
    path_smoothing_m: float = 3.0  # half window of the moving average over the route centerline
    road_edge_margin_m: float = 0.4  # kept between the ego's box on the path and the drivable area's edge
    road_check_m: float = 40.0  # of the path checked against the drivable area
    max_road_shift_m: float = 1.0  # the most the path is shifted sideways to keep that margin
    road_shift_step_m: float = 0.1
    road_shift_ramp_m: float = 5.0  # shifts are blended in and out over this distance
    # Yielding.
    prediction_horizon_s: float = 5.0
    prediction_step_s: float = 0.25
    gap_acceptance_s: float = 1.5  # required time gap to a crossing agent, before and after
    stop_before_conflict_m: float = 7.0  # outside junctions, the ego's front stands this far before a conflict
    junction_stop_margin_m: float = 1.0  # the ego's front stands this far before a junction it yields at
    junction_commit_m: float = 1.5  # once the ego's front is this far into a junction, it clears it
    junction_lane_half_width_m: float = 1.4  # a lane within the ego's half width plus this crosses the path,
    junction_min_angle_rad: float = np.pi / 3  # at more than this angle (lanes branching off ours do not)
    junction_check_m: float = 60.0  # of the path checked for crossing lanes
    stop_decel_mps2: float = 1.5  # the target speed falls to 0 at the stop point at this rate
    min_crossing_speed_mps: float = 3.0  # speed assumed to clear a conflict when starting from rest
    same_direction_rad: float = np.pi / 6  # an agent heading along the path within this merges, not crosses
    lane_match_heading_rad: float = np.pi / 9  # an agent this well aligned with the lane it is on follows it
    # Speed proposals and their check.
    speed_fractions: tuple[float, ...] = (1.0, 0.75, 0.5, 0.25, 0.0)  # of the target speed profile
    rollout_step_s: float = 0.1
    min_ttc_s: float = 1.3  # kept along the plan (the metric's bound is 0.95 s)
    ttc_check_horizon_s: float = 2.0  # of the plan checked: predictions are good for this long
    ttc_projection_s: float = 3.0  # as the metric: constant velocity, 0.1 s steps
    ttc_projection_step_s: float = 0.1
    stopped_speed_mps: float = 0.05  # the metric does not test a stopped ego
    behind_angle_rad: float = np.deg2rad(150.0)  # agents this far behind the rear axle are not tested


class ExpertPolicy:
    name = "expert"
    privileged = True

    def __init__(self, config: ExpertConfig = ExpertConfig()):
        self.config = config
        self._env = None
        self._autopilot = False
        self._road: tuple[int, RoadMap] | None = None  # (id of the static map, what the expert reads of it)

    def attach(self, env) -> None:
        self._env = env.unwrapped
        self._autopilot = isinstance(self._env.backend, AutopilotBackend)
        if self._autopilot:
            self._env.enable_autopilot()

    def reset(self, seed: int | None) -> None:
        if self._autopilot and self._env is not None:
            self._env.enable_autopilot()

    def act(self, observation: dict[str, np.ndarray]) -> PlannedTrajectory:
        if self._env is None:
            raise RuntimeError("the expert is privileged: call attach(env) before act()")
        scene = self._env.scene
        if self._autopilot:  # the simulator drives; report where it is heading at constant speed
            speed = max(0.0, scene.ego.speed_mps)
            t = PLAN_DT_S * np.arange(1, PLAN_STEPS + 1)
            return PlannedTrajectory(np.stack([speed * t, np.zeros(PLAN_STEPS)], axis=1))
        return PlannedTrajectory(self.plan(scene, self._road_map()))

    def _road_map(self) -> "RoadMap":
        static_map = self._env.backend.static_map()
        if self._road is None or self._road[0] != id(static_map):
            self._road = (id(static_map), RoadMap(static_map))
        return self._road[1]

    # ----------------------------------------------------------------------------------------
    def plan(self, scene: SceneFrame, road: "RoadMap | None" = None) -> np.ndarray:
        """(6, 2) ego-frame waypoints. With the road map the path keeps the ego's box on the drivable area
        and agents on a lane are predicted to follow its curvature."""
        c = self.config
        path = self._path_ahead(scene)
        if road is not None:
            path = self._keep_on_road(path, scene.ego, road.drivable_area)
        path_s = polyline_arclength(path)
        yaw_rates = _history_turn_rates(scene)
        if road is not None:
            on_lane = road.turn_rates(scene.all_agents, c.lane_match_heading_rad)
            yaw_rates = np.where(np.isnan(on_lane), yaw_rates, on_lane)
        junction = None if road is None else road.crossed(path, scene.ego.width_m / 2 + c.junction_lane_half_width_m,
                                                          c.junction_min_angle_rad, round(c.junction_check_m / c.path_step_m))
        leaders, stop_s = self._obstacles(scene, path, path_s, yaw_rates, junction)
        # Yielding caps the target speed: braking at `stop_decel_mps2` to standstill at the stop point.
        v_target = np.minimum(self._target_speeds(scene, path, path_s),
                              np.sqrt(2 * c.stop_decel_mps2 * np.maximum(stop_s - path_s, 0.0)))
        times = c.rollout_step_s * np.arange(1, round(c.ttc_check_horizon_s / c.rollout_step_s) + 1)
        agents_future = _predict_ctrv(scene.all_agents, yaw_rates, times)
        # Comfortable proposals, fastest first; then a firm stop; an emergency stop only if all come too close.
        proposals = [(f * v_target, c.max_decel_mps2, c.max_jerk_mps3) for f in c.speed_fractions]
        proposals.append((0.0 * v_target, c.firm_decel_mps2, c.firm_jerk_mps3))
        proposals.append((0.0 * v_target, c.emergency_decel_mps2, c.emergency_jerk_mps3))
        best_ttc, best_s = -1.0, None
        for k, (desired, decel, jerk) in enumerate(proposals):
            if k == len(proposals) - 1 and best_ttc >= c.emergency_ttc_s:
                break
            s, v = self._rollout(scene, path_s, desired, leaders, decel, jerk)
            ttc = self._min_ttc(scene, path, path_s, s[: len(times)], v[: len(times)], agents_future)
            if ttc > best_ttc:  # ties keep the gentler proposal
                best_ttc, best_s = ttc, s
            if ttc >= c.min_ttc_s:
                break
        per_waypoint = round(PLAN_DT_S / c.rollout_step_s)
        samples = np.minimum(best_s[per_waypoint - 1 :: per_waypoint], path_s[-1])
        world = np.stack([np.interp(samples, path_s, path[:, 0]), np.interp(samples, path_s, path[:, 1])], axis=1)
        return world_to_ego(world, scene.ego.xy, scene.ego.yaw_rad)

    def _path_ahead(self, scene: SceneFrame) -> np.ndarray:
        """(K, 2) smoothed route centerline from the ego's projection on, `path_preview_m` long, every `path_step_m`."""
        c = self.config
        pts = scene.route.points_xy_m
        s_route = polyline_arclength(pts)
        half = round(c.path_smoothing_m / c.path_step_m)
        offsets = c.path_step_m * np.arange(-half, round(c.path_preview_m / c.path_step_m) + half + 1)
        raw = _along_polyline(pts, s_route, scene.route_progress_m + offsets)
        kernel = np.full(2 * half + 1, 1.0 / (2 * half + 1))
        smooth = np.stack([np.convolve(raw[:, k], kernel, mode="valid") for k in range(2)], axis=1)
        # Start the path at the ego: the route may be offset laterally from where it drives.
        return np.concatenate([scene.ego.xy[None], smooth[1:]])

    def _keep_on_road(self, path: np.ndarray, ego, area) -> np.ndarray:
        """Shift the path sideways where the ego's box on it would come closer than `road_edge_margin_m` to
        the drivable area's edge (the route's lanes need not join smoothly: highway-env's roundabout)."""
        c = self.config
        n = min(len(path), round(c.road_check_m / c.path_step_m) + 1)
        d = np.gradient(path[:n], axis=0)
        yaw = np.arctan2(d[:, 1], d[:, 0])
        normal = np.stack([-np.sin(yaw), np.cos(yaw)], axis=-1)  # (n, 2), to the left
        k = round(c.max_road_shift_m / c.road_shift_step_m)
        shifts = c.road_shift_step_m * np.array(sorted(range(-k, k + 1), key=abs))  # (C,), smallest first
        centres = path[:n, None] + shifts[None, :, None] * normal[:, None]  # (n, C, 2)
        grown = np.broadcast_to(np.array([ego.length_m, ego.width_m]) + 2 * c.road_edge_margin_m, (n, len(shifts), 2))
        boxes = np.concatenate([centres, np.broadcast_to(yaw[:, None, None], (n, len(shifts), 1)), grown], axis=-1)
        corners = box_corners(boxes)
        inside = shapely.contains_xy(area, corners[..., 0], corners[..., 1]).all(axis=-1)  # (n, C)
        shift = np.where(inside.any(axis=1), shifts[inside.argmax(axis=1)], 0.0)
        shift[0] = 0.0  # the path starts at the ego
        if not shift.any():
            return path
        # Hold each shift over the ramp, then blend: the shifted path stays smooth and keeps the margin.
        width = 2 * round(c.road_shift_ramp_m / c.path_step_m) + 1
        held = maximum_filter1d(np.maximum(shift, 0.0), width) + minimum_filter1d(np.minimum(shift, 0.0), width)
        shift = uniform_filter1d(held, width)
        shift[0] = 0.0
        shifted = path.copy()
        shifted[:n] += shift[:, None] * normal
        return shifted

    def _target_speeds(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray) -> np.ndarray:
        c = self.config
        limit = scene.speed_limit_mps if np.isfinite(scene.speed_limit_mps) else c.max_speed_mps
        v_max = min(c.max_speed_mps, limit - c.speed_limit_margin_mps)
        # Curvature of the route part only: the joint to the ego is no curve.
        heading = np.unwrap(np.arctan2(np.diff(path[1:, 1]), np.diff(path[1:, 0])))
        curvature = np.abs(np.gradient(heading) / c.path_step_m)
        curvature = np.concatenate([curvature[:1], curvature, curvature[-1:]])
        v_local = np.minimum(v_max, np.sqrt(c.comfort_lateral_accel_mps2 / np.maximum(curvature, 1e-6)))
        # Slow down ahead of curves: v(s)^2 <= v(s')^2 + 2 b (s' - s).
        allowed = np.sqrt(np.min(v_local[None, :] ** 2 + 2 * c.curve_decel_mps2
                                 * np.maximum(path_s[None, :] - path_s[:, None], 0.0)
                                 + np.where(path_s[None, :] < path_s[:, None], np.inf, 0.0), axis=1))
        return np.maximum(allowed, c.min_target_speed_mps)

    # ----------------------------------------------------------------------------------------
    def _rollout(self, scene: SceneFrame, path_s: np.ndarray, desired: np.ndarray, leaders: list,
                 max_decel: float, max_jerk: float) -> tuple[np.ndarray, np.ndarray]:
        """(T,), (T,): distance along the path and speed every `rollout_step_s` over the plan horizon,
        following `leaders` [(gap m, speed m/s)] that keep their speed."""
        c = self.config
        dt = c.rollout_step_s
        s, speed, accel = 0.0, max(0.0, scene.ego.speed_mps), scene.ego.acceleration_mps2
        gaps = np.array([g for g, _ in leaders])
        speeds = np.array([v for _, v in leaders])
        out_s, out_v = [], []
        for _ in range(round(PLAN_STEPS * PLAN_DT_S / dt)):
            wanted = self._acc(speed, float(np.interp(s, path_s, desired)), gaps - s, speeds)
            wanted = float(np.clip(wanted, -max_decel, c.idm_max_accel_mps2))
            accel = float(np.clip(wanted, accel - max_jerk * dt, accel + max_jerk * dt))
            new_speed = max(0.0, speed + accel * dt)
            if new_speed == 0.0:
                accel = 0.0  # standing still: braking does not push backwards
            s += 0.5 * (speed + new_speed) * dt
            speed = new_speed
            gaps = gaps + speeds * dt
            out_s.append(s)
            out_v.append(speed)
        return np.array(out_s), np.array(out_v)

    def _acc(self, v: float, v_desired: float, gaps_m: np.ndarray, obstacle_speeds: np.ndarray) -> float:
        """ACC model acceleration (Treiber & Kesting, Traffic Flow Dynamics 11.3), the least over obstacles."""
        c = self.config
        a, b = c.idm_max_accel_mps2, c.idm_comfort_decel_mps2
        free = a * (1.0 - (v / v_desired) ** 4) if v_desired > 0.0 else -np.inf
        if not len(gaps_m):
            return free
        gaps = np.maximum(gaps_m, 0.1)
        closing = v - obstacle_speeds
        s_star = c.idm_jam_distance_m + np.maximum(0.0, v * c.idm_time_headway_s + v * closing / (2 * np.sqrt(a * b)))
        idm = free - a * (s_star / gaps) ** 2
        # Constant-acceleration heuristic, obstacles keeping their speed: the braking that just avoids contact.
        cah = -np.maximum(closing, 0.0) ** 2 / (2 * gaps)
        blended = (1 - c.acc_coolness) * idm + c.acc_coolness * (cah + b * np.tanh((idm - cah) / b))
        # The blend tempers the reaction to obstacles only, not the braking to a lower desired speed.
        return float(min(free, np.min(np.where(idm >= cah, idm, blended))))

    def _obstacles(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray, yaw_rates: np.ndarray,
                   junction: np.ndarray | None) -> tuple[list[tuple[float, float]], float]:
        """Leaders [(gap from the ego's front to their back along the path m, their speed along it m/s)],
        and how far the ego may drive before it has to stand to yield (inf: no need).

        `junction` (K,) marks the path samples that other lanes cross: the ego yields to a conflict in a
        junction before the junction, and once its front is in one it clears it (waiting inside blocks
        the crossing traffic, which then runs into it)."""
        c = self.config
        agents = scene.all_agents
        if not len(agents):
            return [], np.inf
        ego = scene.ego
        leaders, stop_s = [], np.inf
        # Agents on the corridor now: leaders; the nearest suffices.
        s_now, lat_now, tangent_now = _project_points(agents.boxes[:, :2], path, path_s)
        half = ego.width_m / 2 + agents.boxes[:, 4] / 2 + c.corridor_margin_m
        ahead = (np.abs(lat_now) < half) & (s_now > 0.0) & (s_now < path_s[-1] - 1e-6)
        along = np.einsum("nd,nd->n", agents.velocities_xy_mps, tangent_now)
        gap_now = s_now - ego.length_m / 2 - agents.boxes[:, 3] / 2
        if ahead.any():
            j = np.flatnonzero(ahead)[np.argmin(gap_now[ahead])]
            leaders.append((float(gap_now[j]), max(0.0, float(along[j]))))
        # Agents predicted to enter the corridor.
        braking_distance = ego.speed_mps**2 / (2 * c.max_decel_mps2)
        times = np.arange(c.prediction_step_s, c.prediction_horizon_s + 1e-9, c.prediction_step_s)
        predicted = _predict_ctrv(agents, yaw_rates, times)[..., :2]  # (N, T, 2)
        path_heading = np.arctan2(tangent_now[:, 1], tangent_now[:, 0])
        same_direction = np.abs(wrap_angle(agents.boxes[:, 2] - path_heading)) < c.same_direction_rad
        for j in np.flatnonzero(~ahead):
            behind_in_lane = np.abs(lat_now[j]) < half[j] and s_now[j] <= 0.0
            if behind_in_lane:
                continue  # followers adapt to us
            s_p, lat_p, _ = _project_points(predicted[j], path, path_s)
            inside = (np.abs(lat_p) < half[j]) & (s_p > 0.0) & (s_p < path_s[-1] - 1e-6)
            if not inside.any():
                continue
            if same_direction[j] and np.isfinite(s_now[j]):
                # Cutting in from alongside: follow it from now if it is ahead, else it merges behind.
                if s_now[j] > 0.0:
                    leaders.append((float(gap_now[j]), max(0.0, float(along[j]))))
                continue
            t_in, t_out = times[inside][0], times[inside][-1]
            s_conflict = float(s_p[inside][0])
            d_front = s_conflict - ego.length_m / 2 - agents.boxes[j, 4] / 2
            if d_front < braking_distance:
                continue  # committed: cannot stop before it any more
            v_go = max(ego.speed_mps, c.min_crossing_speed_mps)
            ego_in = d_front / v_go
            ego_out = (d_front + ego.length_m + agents.boxes[j, 3] + agents.boxes[j, 4]) / v_go
            if ego_in < t_out + c.gap_acceptance_s and ego_out > t_in - c.gap_acceptance_s:
                stop_s = min(stop_s, self._yield_point(path_s, s_conflict, d_front, ego.length_m, junction))
        return leaders, stop_s

    def _yield_point(self, path_s: np.ndarray, s_conflict: float, d_front: float, ego_length_m: float,
                     junction: np.ndarray | None) -> float:
        """How far the ego may drive when it yields to a conflict `d_front` ahead of its front."""
        c = self.config
        i = int(np.searchsorted(path_s, s_conflict))
        if junction is None or i >= len(junction) or not junction[i]:
            return d_front - c.stop_before_conflict_m
        start = i
        while start > 0 and junction[start - 1]:
            start -= 1
        front_to_junction = path_s[start] - ego_length_m / 2
        return front_to_junction - c.junction_stop_margin_m if front_to_junction > -c.junction_commit_m else np.inf

    def _min_ttc(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray, s: np.ndarray, v: np.ndarray,
                 agents_future: np.ndarray) -> float:
        """Least constant-velocity time to collision (the closed-loop TTC test) over the ego's planned
        states `s`, `v` (T,) against the agents' predicted states (N, T, 3: x, y, yaw); 0 for a predicted
        contact, inf if none within the projection."""
        c = self.config
        agents = scene.all_agents
        moving = v > c.stopped_speed_mps
        if not len(agents) or not moving.any():
            return np.inf
        ego = scene.ego
        s, v, agents_future = s[moving], v[moving], agents_future[:, moving]
        xy = np.stack([np.interp(s, path_s, path[:, k]) for k in range(2)], axis=1)
        heading = np.unwrap(np.arctan2(np.diff(path[:, 1]), np.diff(path[:, 0])))
        yaw = np.interp(s, 0.5 * (path_s[:-1] + path_s[1:]), heading)
        direction = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)  # (T, 2)
        # Agents behind the ego's rear axle (by angle) are not tested, as in the metric.
        rear_axle = xy - 0.25 * ego.length_m * direction
        ray = agents_future[..., :2] - rear_axle[None]  # (N, T, 2)
        angle = np.arctan2(direction[None, :, 0] * ray[..., 1] - direction[None, :, 1] * ray[..., 0],
                           np.einsum("td,ntd->nt", direction, ray))
        tested = np.abs(angle) <= c.behind_angle_rad
        projection = c.ttc_projection_step_s * np.arange(round(c.ttc_projection_s / c.ttc_projection_step_s) + 1)
        speed = agents.speeds_mps[:, None, None]
        agent_xy = agents_future[:, :, None, :2] + speed[..., None] * projection[None, None, :, None] * np.stack(
            [np.cos(agents_future[..., 2]), np.sin(agents_future[..., 2])], axis=-1)[:, :, None, :]  # (N, T, P, 2)
        ego_xy = xy[:, None, :] + (v[:, None] * projection[None, :])[..., None] * direction[:, None, :]  # (T, P, 2)
        # Only agents that can come within reach over the projection need the box test.
        reach = 0.5 * (np.hypot(ego.length_m, ego.width_m) + np.hypot(agents.boxes[:, 3], agents.boxes[:, 4]))
        near = tested & (np.linalg.norm(agent_xy - ego_xy[None], axis=-1).min(axis=-1) <= reach[:, None])
        n, t = np.nonzero(near)
        if not len(n):
            return np.inf
        ego_boxes = np.concatenate([ego_xy[t], np.broadcast_to(np.stack(
            [yaw[t], np.full(len(t), ego.length_m), np.full(len(t), ego.width_m)], axis=-1)[:, None],
            (len(t), len(projection), 3))], axis=-1)
        agent_boxes = np.concatenate([agent_xy[n, t], np.broadcast_to(np.stack(
            [agents_future[n, t, 2], agents.boxes[n, 3], agents.boxes[n, 4]], axis=-1)[:, None],
            (len(t), len(projection), 3))], axis=-1)
        hit = boxes_overlap(ego_boxes, agent_boxes)  # (pairs, P)
        if not hit.any():
            return np.inf
        return float(projection[hit.argmax(axis=1)[hit.any(axis=1)]].min())


def _along_polyline(points: np.ndarray, s_points: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(Q, 2) points at arclengths `s` on the polyline, extended straight past either end."""
    inside = np.clip(s, s_points[0], s_points[-1])
    xy = np.stack([np.interp(inside, s_points, points[:, 0]), np.interp(inside, s_points, points[:, 1])], axis=1)
    if len(points) >= 2:
        first, last = points[1] - points[0], points[-1] - points[-2]
        xy += np.minimum(s - s_points[0], 0.0)[:, None] * first / max(np.linalg.norm(first), 1e-9)
        xy += np.maximum(s - s_points[-1], 0.0)[:, None] * last / max(np.linalg.norm(last), 1e-9)
    return xy


def _project_points(points: np.ndarray, path: np.ndarray, path_s: np.ndarray):
    """(Q, 2) points -> arclength (Q,), signed lateral (Q,), unit tangent (Q, 2) on the polyline."""
    a, b = path[:-1], path[1:]
    ab = b - a
    seg = np.maximum(np.linalg.norm(ab, axis=1), 1e-9)
    rel = points[:, None, :] - a[None]
    t = np.clip((rel * ab).sum(-1) / seg**2, 0.0, 1.0)  # (Q, S)
    foot = a[None] + t[..., None] * ab[None]
    d2 = ((points[:, None, :] - foot) ** 2).sum(-1)
    i = np.argmin(d2, axis=1)
    q = np.arange(len(points))
    s = path_s[i] + t[q, i] * seg[i]
    tangent = ab[i] / seg[i, None]
    r = rel[q, i]
    lateral = tangent[:, 0] * r[:, 1] - tangent[:, 1] * r[:, 0]
    # Points beyond either end of the path are not on it.
    before = (t[q, i] <= 0.0) & (i == 0)
    after = (t[q, i] >= 1.0) & (i == len(seg) - 1)
    s = np.where(before, -np.inf, np.where(after, np.inf, s))
    return s, lateral, tangent


def _history_turn_rates(scene: SceneFrame) -> np.ndarray:
    """(N,) yaw rate of every agent over its last history frame (0 without one), rad/s."""
    agents = scene.all_agents
    yaw_rate = np.zeros(len(agents))
    hist = scene.agents
    if len(hist.ids):
        index = {int(i): k for k, i in enumerate(hist.ids)}
        for j, agent_id in enumerate(agents.ids.tolist()):
            k = index.get(agent_id)
            if k is not None and hist.history_valid[k, -1]:
                yaw_rate[j] = wrap_angle(agents.boxes[j, 2] - hist.history_boxes[k, -1, 2]) / HISTORY_DT_S
    return yaw_rate


def _predict_ctrv(agents, yaw_rate: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """(N, T, 3) centre x, y and yaw of every agent at constant speed and turn rate."""
    yaw = agents.boxes[:, 2]
    heading = yaw[:, None] + yaw_rate[:, None] * times_s[None]  # (N, T)
    # Integrate in small steps: exact enough and free of the yaw_rate -> 0 singularity.
    dt = np.diff(np.concatenate([[0.0], times_s]))
    mid_heading = heading - yaw_rate[:, None] * dt[None] / 2
    step = agents.speeds_mps[:, None, None] * dt[None, :, None] * np.stack([np.cos(mid_heading), np.sin(mid_heading)], -1)
    return np.concatenate([agents.boxes[:, None, :2] + np.cumsum(step, axis=1), heading[..., None]], axis=-1)


class RoadMap:
    """What the expert reads of the static map: the drivable area, prepared for point tests (a copy: the
    map's own stays untouched), and the lane centerlines as segments with their curvature."""

    def __init__(self, static_map: StaticMap):
        self.drivable_area = shapely.from_wkb(shapely.to_wkb(static_map.drivable_area))
        shapely.prepare(self.drivable_area)
        starts, ends, curvatures, half_widths = [], [], [], []
        for line in static_map.centerlines():
            p = line.points_xy_m
            if len(p) < 2:
                continue
            d = np.diff(p, axis=0)
            length = np.maximum(np.linalg.norm(d, axis=1), 1e-6)
            heading = np.arctan2(d[:, 1], d[:, 0])
            # Turn per metre at the inner vertices; a segment takes the mean of its two ends.
            vertex = np.concatenate([[0.0], wrap_angle(np.diff(heading)) / (0.5 * (length[:-1] + length[1:])), [0.0]])
            curvatures.append(0.5 * (vertex[:-1] + vertex[1:]))
            starts.append(p[:-1])
            ends.append(p[1:])
            half_widths.append(np.full(len(d), 0.5 * line.lane_width_m))
        self._a = np.concatenate(starts) if starts else np.zeros((0, 2))
        self._b = np.concatenate(ends) if ends else np.zeros((0, 2))
        self._curvature = np.concatenate(curvatures) if curvatures else np.zeros(0)
        self._half_width = np.concatenate(half_widths) if half_widths else np.zeros(0)
        ab = self._b - self._a
        self._heading = np.arctan2(ab[:, 1], ab[:, 0])

    def crossed(self, path: np.ndarray, half_width_m: float, min_angle_rad: float, count: int) -> np.ndarray:
        """(K,) bool: the first `count` path points that a lane at more than `min_angle_rad` to the path
        passes within `half_width_m` of (a junction)."""
        marked = np.zeros(len(path), dtype=bool)
        n = min(count, len(path))
        if n < 2 or not len(self._a):
            return marked
        d = np.gradient(path[:n], axis=0)
        heading = np.arctan2(d[:, 1], d[:, 0])
        ab = self._b - self._a
        rel = path[:n, None, :] - self._a[None]  # (n, M, 2)
        t = np.clip((rel * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12), 0.0, 1.0)
        near = np.linalg.norm(rel - t[..., None] * ab, axis=-1) <= half_width_m
        across = np.abs(wrap_angle(heading[:, None] - self._heading[None])) > min_angle_rad
        across &= np.abs(wrap_angle(heading[:, None] - self._heading[None] - np.pi)) > min_angle_rad  # not oncoming
        marked[:n] = (near & across).any(axis=1)
        return marked

    def turn_rates(self, agents, max_heading_error_rad: float) -> np.ndarray:
        """(N,) yaw rate of an agent following the lane it is on (speed x curvature), rad/s; NaN where it
        is on no lane within `max_heading_error_rad` of its heading (changing lanes, crossing a junction)."""
        rates = np.full(len(agents), np.nan)
        if not len(agents) or not len(self._a):
            return rates
        xy, yaw = agents.boxes[:, :2], agents.boxes[:, 2]
        ab = self._b - self._a
        rel = xy[:, None, :] - self._a[None]  # (N, M, 2)
        t = np.clip((rel * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12), 0.0, 1.0)
        distance = np.linalg.norm(rel - t[..., None] * ab, axis=-1)
        aligned = np.abs(wrap_angle(yaw[:, None] - self._heading[None])) < max_heading_error_rad
        distance = np.where(aligned & (distance <= self._half_width[None]), distance, np.inf)
        nearest = np.argmin(distance, axis=1)
        found = np.isfinite(distance[np.arange(len(agents)), nearest])
        rates[found] = agents.speeds_mps[found] * self._curvature[nearest[found]]
        return rates
