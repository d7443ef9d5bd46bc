"""The privileged expert: follows the route with IDM, yields at conflicts by gap acceptance.

It reads the ground-truth `SceneFrame` (all agents, the route), so it is the progress reference of
closed loop and the expert log of open loop. On backends with an autopilot (SUMO) it hands the ego
to the simulator's own driver model instead.

Longitudinal: IDM towards the nearest agent on the route corridor ahead, and towards a virtual
stopped obstacle before any conflict point where a predicted agent (constant turn rate and speed)
would occupy the corridor within `gap_acceptance_s` of the ego. Speed also respects the speed
limit and the route's curvature (lateral acceleration bound). Lateral: the route centerline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.backend import AutopilotBackend
from envs.geometry import polyline_arclength, world_to_ego, wrap_angle
from envs.scene import HISTORY_DT_S, SceneFrame
from envs.trajectory import PLAN_DT_S, PLAN_STEPS, PlannedTrajectory


@dataclass(frozen=True)
class ExpertConfig:
    max_speed_mps: float = 30.0
    speed_limit_margin_mps: float = 0.5  # stay this far under the limit
    comfort_lateral_accel_mps2: float = 3.0  # sets the speed in curves
    idm_max_accel_mps2: float = 1.5
    idm_comfort_decel_mps2: float = 2.0
    idm_time_headway_s: float = 1.5
    idm_jam_distance_m: float = 4.0
    max_decel_mps2: float = 4.0  # within the comfort bound (4.05)
    corridor_margin_m: float = 0.4  # added to the half widths of ego and agent
    path_preview_m: float = 80.0
    path_step_m: float = 1.0
    prediction_horizon_s: float = 5.0
    prediction_step_s: float = 0.25
    gap_acceptance_s: float = 1.5  # required time gap to a crossing agent, before and after
    stop_before_conflict_m: float = 2.0
    min_crossing_speed_mps: float = 3.0  # speed assumed to clear a conflict when starting from rest
    rollout_step_s: float = 0.1


class ExpertPolicy:
    name = "expert"
    privileged = True

    def __init__(self, config: ExpertConfig = ExpertConfig()):
        self.config = config
        self._env = None
        self._autopilot = False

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
        return PlannedTrajectory(self.plan(scene))

    # ----------------------------------------------------------------------------------------
    def plan(self, scene: SceneFrame) -> np.ndarray:
        """(6, 2) ego-frame waypoints."""
        c = self.config
        path, path_s = self._path_ahead(scene)
        v = max(0.0, scene.ego.speed_mps)
        v_target = self._target_speeds(scene, path, path_s)  # (K,) along the path
        obstacle_s, obstacle_v = self._nearest_obstacle(scene, path, path_s)
        # Roll IDM forward, the obstacle moving at its current speed along the path.
        s, speed = 0.0, v
        samples = []
        steps = int(round(PLAN_STEPS * PLAN_DT_S / c.rollout_step_s))
        per_waypoint = int(round(PLAN_DT_S / c.rollout_step_s))
        gap_s, gap_v = obstacle_s, obstacle_v
        for k in range(1, steps + 1):
            desired = float(np.interp(s, path_s, v_target))
            accel = self._idm(speed, desired, gap_s - s, speed - gap_v)
            new_speed = max(0.0, speed + accel * c.rollout_step_s)
            s += 0.5 * (speed + new_speed) * c.rollout_step_s
            speed = new_speed
            gap_s += gap_v * c.rollout_step_s
            if k % per_waypoint == 0:
                samples.append(s)
        samples = np.minimum(np.array(samples), path_s[-1])
        world = np.stack([np.interp(samples, path_s, path[:, 0]), np.interp(samples, path_s, path[:, 1])], axis=1)
        return world_to_ego(world, scene.ego.xy, scene.ego.yaw_rad)

    def _path_ahead(self, scene: SceneFrame) -> tuple[np.ndarray, np.ndarray]:
        """Route centerline from the ego's projection on, `path_preview_m` long, extended straight past its end."""
        c = self.config
        pts = scene.route.points_xy_m
        s_route = polyline_arclength(pts)
        targets = scene.route_progress_m + np.arange(0.0, c.path_preview_m + c.path_step_m, c.path_step_m)
        inside = np.minimum(targets, s_route[-1])
        path = np.stack([np.interp(inside, s_route, pts[:, 0]), np.interp(inside, s_route, pts[:, 1])], axis=1)
        beyond = targets - inside
        if beyond.any() and len(pts) >= 2:
            d = pts[-1] - pts[-2]
            path += beyond[:, None] * d / max(np.linalg.norm(d), 1e-9)
        # Start the path at the ego: the route may be offset laterally from where it drives.
        path = np.concatenate([scene.ego.xy[None], path[1:]])
        return path, polyline_arclength(path)

    def _target_speeds(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray) -> np.ndarray:
        c = self.config
        limit = scene.speed_limit_mps if np.isfinite(scene.speed_limit_mps) else c.max_speed_mps
        v_max = min(c.max_speed_mps, limit - c.speed_limit_margin_mps)
        heading = np.unwrap(np.arctan2(np.diff(path[:, 1]), np.diff(path[:, 0])))
        ds = np.maximum(np.diff(path_s), 1e-6)
        curvature = np.abs(np.gradient(heading) / ds)
        curvature = np.concatenate([curvature, curvature[-1:]])
        v_curve = np.sqrt(c.comfort_lateral_accel_mps2 / np.maximum(curvature, 1e-6))
        v_local = np.minimum(v_max, v_curve)
        # Slow down ahead of curves at the comfortable deceleration: v(s)^2 <= v(s')^2 + 2 b (s' - s).
        allowed = np.sqrt(np.min(v_local[None, :] ** 2 + 2 * c.idm_comfort_decel_mps2
                                 * np.maximum(path_s[None, :] - path_s[:, None], 0.0)
                                 + np.where(path_s[None, :] < path_s[:, None], np.inf, 0.0), axis=1))
        return np.maximum(allowed, 0.5)

    def _idm(self, v: float, v_desired: float, gap_m: float, closing_mps: float) -> float:
        c = self.config
        free = 1.0 - (v / max(v_desired, 0.1)) ** 4
        if np.isfinite(gap_m):
            s_star = c.idm_jam_distance_m + max(0.0, v * c.idm_time_headway_s + v * closing_mps
                                                / (2 * np.sqrt(c.idm_max_accel_mps2 * c.idm_comfort_decel_mps2)))
            interaction = (s_star / max(gap_m, 0.1)) ** 2
        else:
            interaction = 0.0
        return float(np.clip(c.idm_max_accel_mps2 * (free - interaction), -c.max_decel_mps2, c.idm_max_accel_mps2))

    def _nearest_obstacle(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray) -> tuple[float, float]:
        """(gap from the ego's front to the obstacle's back along the path m, its speed along the path m/s)."""
        c = self.config
        agents = scene.all_agents
        if not len(agents):
            return np.inf, 0.0
        ego = scene.ego
        best_gap, best_speed = np.inf, 0.0
        # Agents on the corridor now: leaders.
        s_now, lat_now, tangent_now = _project_points(agents.boxes[:, :2], path, path_s)
        half = ego.width_m / 2 + agents.boxes[:, 4] / 2 + c.corridor_margin_m
        ahead = (np.abs(lat_now) < half) & (s_now > 0.0) & (s_now < path_s[-1] - 1e-6)
        for j in np.flatnonzero(ahead):
            gap = s_now[j] - ego.length_m / 2 - agents.boxes[j, 3] / 2
            speed = float(agents.velocities_xy_mps[j] @ tangent_now[j])
            if gap < best_gap:
                best_gap, best_speed = gap, max(0.0, speed)
        # Agents predicted to cross the corridor: yield unless the time gap is large enough.
        braking_distance = ego.speed_mps**2 / (2 * c.max_decel_mps2)
        times = np.arange(c.prediction_step_s, c.prediction_horizon_s + 1e-9, c.prediction_step_s)
        predicted = _predict_ctrv(scene, times)  # (N, T, 2)
        for j in np.flatnonzero(~ahead):
            behind_in_lane = np.abs(lat_now[j]) < half[j] and s_now[j] <= 0.0
            if behind_in_lane:
                continue  # followers adapt to us
            s_p, lat_p, _ = _project_points(predicted[j], path, path_s)
            inside = (np.abs(lat_p) < half[j]) & (s_p > 0.0) & (s_p < path_s[-1] - 1e-6)
            if not inside.any():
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
                gap = d_front - c.stop_before_conflict_m
                if gap < best_gap:
                    best_gap, best_speed = gap, 0.0
        return best_gap, best_speed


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


def _predict_ctrv(scene: SceneFrame, times_s: np.ndarray) -> np.ndarray:
    """(N, T, 2) centres of every agent at constant speed and turn rate (from its last history frame)."""
    agents = scene.all_agents
    n = len(agents)
    yaw = agents.boxes[:, 2]
    speed = agents.speeds_mps
    yaw_rate = np.zeros(n)
    hist = scene.agents
    if len(hist.ids):
        index = {int(i): k for k, i in enumerate(hist.ids)}
        for j, agent_id in enumerate(agents.ids.tolist()):
            k = index.get(agent_id)
            if k is not None and hist.history_valid[k, -1]:
                yaw_rate[j] = wrap_angle(yaw[j] - hist.history_boxes[k, -1, 2]) / HISTORY_DT_S
    heading = yaw[:, None] + yaw_rate[:, None] * times_s[None]  # (N, T)
    # Integrate in small steps: exact enough and free of the yaw_rate -> 0 singularity.
    dt = np.diff(np.concatenate([[0.0], times_s]))
    mid_heading = heading - yaw_rate[:, None] * dt[None] / 2
    step = speed[:, None, None] * dt[None, :, None] * np.stack([np.cos(mid_heading), np.sin(mid_heading)], -1)
    return agents.boxes[:, None, :2] + np.cumsum(step, axis=1)
