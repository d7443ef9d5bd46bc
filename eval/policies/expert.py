"""The privileged expert: follows the route with an ACC car-following model, yields by gap acceptance.

It reads the ground truth (the `SceneFrame` with all agents and the route; the static map's lanes and
drivable area), so it is the progress reference of closed loop and the expert log of open loop. On
backends with an autopilot (SUMO) it hands the ego to the simulator's own driver model instead.

Path: the route centerline, smoothed, blended in from where the ego is, and shifted sideways where
the ego's box would come close to the drivable area's edge (highway-env's lanes do not always meet:
the raw route kinks at the roundabout's entries and exits, and a box tracking it cuts over the edge).

Prediction: agents on a lane follow each way the lane graph continues (they may turn at the next
junction), others keep their turn rate; those speeding up keep doing so for a while.

Longitudinal, in the spirit of PDM-Closed (nuPlan): a few speed proposals are rolled out with
Treiber & Kesting's ACC model (IDM blended with the constant-acceleration heuristic, which does not
over-brake for a vehicle that cuts in close but no slower than the ego), jerk-limited from the ego's
current acceleration and through the tracker's actuator lag, so that consecutive plans join smoothly
and can be tracked. Each proposal drives towards
- the target speed: a fraction of the speed limit / route-curvature profile (the proposals differ
  here), capped to stop where the ego yields and to approach junctions slowly;
- the nearest agent on the path corridor ahead, and agents alongside predicted to cut in.
The ego yields to an agent predicted to cross its corridor within `gap_acceptance_s` of it: before
the junction the conflict lies in (where lanes cross the path), else some metres before the conflict;
once in a junction it clears it. It stands before the stop line of a red (or a stoppable yellow) signal on its
path and does not yield to traffic a red light holds (`obey_signals`). With `merge_headway_s` set, an agent that goes on along the path after
entering the corridor (ring traffic at a roundabout entry, the main road at an on-ramp) is merged with
instead: the ego goes in ahead of it or behind it with that headway (`_merge_conflict`), rather than
wait for it to leave a corridor it never leaves. The first proposal that keeps a constant-velocity time to collision
of `min_ttc_s` against the predictions all along (the closed-loop TTC test, applied to the plan) is
taken; if none does, the one that comes least close, a firm stop and, if every other one runs into an
agent, an emergency stop included.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.ndimage import maximum_filter1d, minimum_filter1d, uniform_filter1d

from envs.backend import AutopilotBackend
from envs.geometry import box_corners, boxes_overlap, polyline_arclength, world_to_ego, wrap_angle
from envs.scene import HISTORY_DT_S, AgentsSnapshot, EgoState, MapElementType, SceneFrame, StaticMap, TrafficLight
from envs.trajectory import PLAN_DT_S, PLAN_STEPS, PlannedTrajectory
from eval.policies.agent_prediction import RoadMap, along_polyline, predict_ctrv, travel


STOPPING_LIGHTS = (int(TrafficLight.RED), int(TrafficLight.YELLOW))  # signals that may oblige a stop


@dataclass(frozen=True)
class ExpertConfig:
    # Target speed.
    max_speed_mps: float = 30.0
    speed_limit_margin_mps: float = 0.5  # stay this far under the limit
    comfort_lateral_accel_mps2: float = 3.0  # sets the speed in curves
    curve_decel_mps2: float = 1.5  # slow down ahead of curves (and junctions) at this rate
    min_target_speed_mps: float = 0.5
    # Car following: IDM parameters, blended with the constant-acceleration heuristic (ACC model).
    idm_max_accel_mps2: float = 1.5
    idm_comfort_decel_mps2: float = 2.0
    idm_time_headway_s: float = 1.5
    idm_jam_distance_m: float = 4.0
    acc_coolness: float = 0.99  # 0: plain IDM; near 1: trust the constant-acceleration heuristic
    # Limits of the planned speed profile: within the comfort bounds (-4.05 m/s^2, 4.13 m/s^3 after
    # the metric's smoothing), with room for the tracker's overshoot.
    max_decel_mps2: float = 3.5
    max_jerk_mps3: float = 2.5
    firm_decel_mps2: float = 3.8  # a firm stop: quick, still within the comfort bound on deceleration
    firm_jerk_mps3: float = 6.0
    hard_decel_mps2: float = 5.0  # between the firm and the emergency stop: no harder than needed
    hard_jerk_mps3: float = 12.0
    emergency_decel_mps2: float = 6.0  # an emergency stop, when every other proposal comes within
    emergency_jerk_mps3: float = 20.0  # `emergency_ttc_s` of a collision (a TTC of 0 is a contact)
    emergency_ttc_s: float = 0.1
    actuator_lag_s: float = 0.2  # the tracker's first-order lag on acceleration (envs.controller)
    # Path.
    path_preview_m: float = 150.0  # >= 3 s at the top speed, and room to see curves and conflicts coming
    path_step_m: float = 1.0
    path_smoothing_m: float = 3.0  # half window of the moving average over the route centerline
    rejoin_m: float = 6.0  # the path leaves the ego where it is and joins the route over this distance
    road_edge_margin_m: float = 0.55  # kept between the ego's box on the path and the drivable area's edge
    road_check_m: float = 40.0  # of the path checked against the drivable area
    max_road_shift_m: float = 1.0  # the most the path is shifted sideways to keep that margin
    road_shift_step_m: float = 0.1
    road_shift_ramp_m: float = 5.0  # shifts are blended in and out over this distance
    # Prediction.
    prediction_horizon_s: float = 5.0  # for yielding
    prediction_step_s: float = 0.25
    lane_match_heading_rad: float = np.pi / 9  # an agent this well aligned with a lane it is on
    on_lane_m: float = 1.0  # (its centerline this close) follows the lane graph
    max_hypotheses: int = 4  # ways through the lane graph per agent
    # An agent on a lane heading off it by more than this (a lane change under way) is also predicted straight
    # along its heading (`RoadMap.lane_futures`). None (the default): lane-following only while it is within
    # `lane_match_heading_rad` and `on_lane_m` of a lane, which misses a cut-in's first 0.5 s (README).
    lane_change_heading_rad: float | None = None
    lane_successor_gap_m: float = 8.0  # a lane starting this close ahead of another's end (within the angle
    lane_successor_angle_rad: float = np.pi / 4  # of its direction, heading within twice it) continues it
    lane_merge_gap_m: float = 6.0  # a lane ending with nothing ahead merges into a parallel one starting this close
    max_predicted_accel_mps2: float = 6.0  # agents speeding up are predicted to keep doing so, within this,
    accel_horizon_s: float = 1.5  # for this long
    erratic_speed_mps: float = 2.0  # an agent whose motion differs this much from its heading and speed slides,
    max_plausible_accel_mps2: float = 9.81  # unless it brakes along its heading, within what tyres allow (1 g)
    # Leaders are rolled out braking for `leader_brake_horizon_s` as hard as they were seen braking, or as
    # IDM says they must for their own leader (the car two ahead: highway-env spawns cars close behind
    # others, and they brake hard at once), within `leader_max_brake_mps2`.
    leader_brake_horizon_s: float = 1.0
    leader_idm_accel_mps2: float = 3.0  # a typical IDM maximum acceleration, which scales its braking term
    leader_max_brake_mps2: float = 6.0
    contact_margin_m: float = 0.3  # a rollout coming this close to a leader's back counts as a contact
    # Beyond the plan's horizon (off by default): a leader seen braking hard (at least
    # `terminal_stop_min_brake_mps2`) brakes on to a stop as hard, and a proposal must leave the ego able to
    # stop behind it at the proposal's own deceleration. Without it a gentle proposal passes whenever the
    # contact lies past the horizon (lead-brake: 2 at-fault collisions in 10 tuning seeds against 0); with
    # it the expert brakes sooner behind highway-env's merging cars too (merge: comfort 32 -> 24 of 40).
    terminal_stop_check: bool = False
    terminal_stop_min_brake_mps2: float = 4.0
    # Following and yielding.
    corridor_margin_m: float = 0.4  # added to the half widths of ego and agent
    same_direction_rad: float = np.pi / 6  # an agent heading along the path within this merges, not crosses
    gap_acceptance_s: float = 1.5  # required time gap to a crossing agent, before and after
    # An agent that enters the corridor and goes on along the path (a ring's traffic past the ego's entry,
    # the main road past an on-ramp) is merged with (`_merge_conflict`), with this headway (s), instead of
    # being yielded to as crossing traffic, whose gap acceptance waits until it has left the corridor: the
    # whole prediction horizon when it stays on the path. None: the crossing rule for it too, as the expert
    # drove when its at-fault collisions on unseen seeds were checked (README).
    merge_headway_s: float | None = None
    min_crossing_speed_mps: float = 3.0  # speed assumed to clear a conflict when starting from rest
    stop_before_conflict_m: float = 7.0  # outside junctions, the ego's front stands this far before a conflict,
    min_stop_gap_m: float = 2.0  # or, where it cannot stop comfortably so early, at least this far
    stop_decel_mps2: float = 1.5  # the target speed falls to 0 at the stop point at this rate
    yield_standstill_mps: float = 0.3  # slower than this while yielding, the ego waits where it is
    # Junctions: where a lane crosses the path at more than `junction_min_angle_rad` within the ego's
    # half width plus `junction_lane_half_width_m` (lanes branching off the ego's do not).
    junction_min_angle_rad: float = np.pi / 3
    junction_lane_half_width_m: float = 2.0
    junction_check_m: float = 60.0  # of the path checked for crossing lanes
    junction_stop_margin_m: float = 1.5  # the ego's front stands this far before a junction it yields at
    junction_commit_m: float = 1.5  # once the ego's front is this far into a junction, it clears it
    junction_approach_speed_mps: float = 4.0
    junction_accel_mps2: float = 2.2  # for an extra proposal in a junction: clearing it briskly
    # Speed proposals and their check.
    speed_fractions: tuple[float, ...] = (1.0, 0.75, 0.5, 0.25, 0.0)  # of the target speed profile
    rollout_step_s: float = 0.1
    min_ttc_s: float = 1.3  # kept along the plan (the metric's bound is 0.95 s)
    ttc_check_horizon_s: float = 2.0  # of the plan checked: predictions are good for this long
    ttc_projection_s: float = 3.0  # as the metric: constant velocity, 0.1 s steps
    ttc_projection_step_s: float = 0.1
    stopped_speed_mps: float = 0.05  # the metric does not test a stopped ego
    behind_angle_rad: float = np.deg2rad(150.0)  # agents this far behind the rear axle are not tested
    # Traffic lights: the ego stands before the stop line of a red signal on its path, and of a yellow one
    # where it can stop at `idm_comfort_decel_mps2` (else it clears the junction on yellow). The stop line
    # is a standing leader to the car-following model. False: signals are not read (the expert of every
    # dataset before this option, which drove through red lights where SUMO's driver did not drive).
    obey_signals: bool = True
    signal_on_path_m: float = 1.0  # a signalised lane within this of the path, all along, is the path's
    signal_stop_decel_mps2: float = 4.5  # others stop for a yellow signal if they can at this (SUMO's default decel)

    def __post_init__(self) -> None:
        if self.merge_headway_s is not None and not self.merge_headway_s >= 0.0:
            raise ValueError(f"merge_headway_s must be >= 0 s, got {self.merge_headway_s}")
        if self.lane_change_heading_rad is not None and not 0.0 < self.lane_change_heading_rad < self.lane_match_heading_rad:
            raise ValueError(f"lane_change_heading_rad must lie in (0, lane_match_heading_rad = "
                             f"{self.lane_match_heading_rad:.3f}) rad, got {self.lane_change_heading_rad}")


class ExpertPolicy:
    name = "expert"
    privileged = True

    def __init__(self, config: ExpertConfig = ExpertConfig(), use_autopilot: bool = True,
                 merge_headway_s: float | None = None, terminal_stop_check: bool | None = None,
                 lane_change_heading_rad: float | None = None, obey_signals: bool | None = None):
        """`merge_headway_s`: given, it replaces the config's (`ExpertConfig.merge_headway_s`: merge with
        traffic that joins the path instead of yielding to it as to crossing traffic); so does
        `terminal_stop_check` (`ExpertConfig.terminal_stop_check`: stop behind hard-braking leaders
        beyond the plan's horizon) and `lane_change_heading_rad` (`ExpertConfig.lane_change_heading_rad`:
        agents changing lanes also predicted straight on) and `obey_signals` (`ExpertConfig.obey_signals`: stand
        at red lights, and do not yield to traffic that red lights hold)."""
        if merge_headway_s is not None:
            config = dataclasses.replace(config, merge_headway_s=float(merge_headway_s))
        if terminal_stop_check is not None:
            config = dataclasses.replace(config, terminal_stop_check=bool(terminal_stop_check))
        if lane_change_heading_rad is not None:
            config = dataclasses.replace(config, lane_change_heading_rad=float(lane_change_heading_rad))
        if obey_signals is not None:
            config = dataclasses.replace(config, obey_signals=bool(obey_signals))
        self.config = config
        self.use_autopilot = use_autopilot  # False: our planner drives on SUMO too (e.g. to label DAgger states)
        self._env = None
        self._autopilot = False
        self._road: tuple[StaticMap, RoadMap] | None = None  # the static map and what the expert reads of it

    def attach(self, env) -> None:
        self._env = env.unwrapped
        self._autopilot = self.use_autopilot and isinstance(self._env.backend, AutopilotBackend)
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
        backend = self._env.backend
        return PlannedTrajectory(self.plan(scene, self._road_map(), backend.ego_wheelbase_m, backend.ego_centre_slips,
                                           self._stopping_lanes(backend.traffic_lights())))

    def _stopping_lanes(self, lights: dict[str, TrafficLight]) -> list[tuple[np.ndarray, int]]:
        """[(points (K, 2) world frame, TrafficLight)] of the map's signalised incoming lanes (not internal: ids
        without ':') that show red or yellow now, anywhere on the map: traffic far beyond the perception range
        that will stop at them is no conflict (`_held_by_signals`)."""
        stopping = {i for i, light in lights.items() if light in STOPPING_LIGHTS and not _is_internal_lane(i)}
        if not stopping:
            return []
        return [(line.points_xy_m, int(lights[line.element_id])) for line in self._env.backend.static_map().centerlines()
                if line.element_id in stopping and len(line.points_xy_m) >= 2]

    def _road_map(self) -> RoadMap:
        static_map = self._env.backend.static_map()
        if self._road is None or self._road[0] is not static_map:  # a new episode's map
            c = self.config
            self._road = (static_map, RoadMap(static_map, c.lane_successor_gap_m, c.lane_successor_angle_rad,
                                                  c.lane_merge_gap_m))
        return self._road[1]

    # ----------------------------------------------------------------------------------------
    def plan(self, scene: SceneFrame, road: RoadMap | None = None, wheelbase_m: float = 0.0,
             centre_slips: bool = True, stopping_lanes: list[tuple[np.ndarray, int]] | None = None) -> np.ndarray:
        """(6, 2) ego-frame waypoints. With the road map the path keeps the ego's box (a centre-referenced
        bicycle of `wheelbase_m`, `envs.sumo.kinematics`) on the drivable area, junctions are found and agents on a lane are
        predicted along the lane graph. `stopping_lanes` [(points (K, 2) world frame, TrafficLight)]: the signalised
        incoming lanes showing red or yellow (`_stopping_lanes`); None: those of the scene's map elements in range."""
        c = self.config
        path = self._path_ahead(scene)
        if road is not None:
            path = self._keep_on_road(path, scene.ego, road.drivable_area, wheelbase_m if centre_slips else 0.0)
        path_s = polyline_arclength(path)
        # Predictions, long and coarse for yielding, short and at the rollout's steps for the TTC check.
        prediction_times = np.arange(c.prediction_step_s, c.prediction_horizon_s + 1e-9, c.prediction_step_s)
        times = c.rollout_step_s * np.arange(1, round(c.ttc_check_horizon_s / c.rollout_step_s) + 1)
        grid = np.union1d(prediction_times, times)
        owner, futures, observed_accel = self._predict(scene, road, grid)
        predicted = futures[:, np.searchsorted(grid, prediction_times)]
        near_future = futures[:, np.searchsorted(grid, times)]
        junction = None if road is None else road.junctions(
            path, scene.ego.width_m / 2 + c.junction_lane_half_width_m, c.junction_min_angle_rad, c.on_lane_m,
            round(c.junction_check_m / c.path_step_m))
        committed = _in_junction(junction, path_s, scene.ego.length_m / 2, c.junction_commit_m)
        if not c.obey_signals:
            stopping_lanes = []
        elif stopping_lanes is None:
            stopping_lanes = _stopping_lanes_in_range(scene)
        leaders, stop_s = self._obstacles(scene, path, path_s, owner, predicted, prediction_times, junction, committed,
                                          observed_accel, stopping_lanes)
        if c.obey_signals:
            leaders += self._signal_stops(scene, path, path_s)
        if stop_s < np.inf and scene.ego.speed_mps < c.yield_standstill_mps:
            stop_s = min(stop_s, 0.0)  # standing to yield: wait until clear, no inching to the next stop point
        v_target = self._capped_target_speeds(scene, path, path_s, stop_s, junction)
        s = self._choose_profile(scene, path, path_s, v_target, leaders, committed, owner, near_future)
        per_waypoint = round(PLAN_DT_S / c.rollout_step_s)
        samples = np.minimum(s[per_waypoint - 1 :: per_waypoint], path_s[-1])
        world = np.stack([np.interp(samples, path_s, path[:, 0]), np.interp(samples, path_s, path[:, 1])], axis=1)
        return world_to_ego(world, scene.ego.xy, scene.ego.yaw_rad)

    def _capped_target_speeds(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray, stop_s: float,
                              junction: np.ndarray | None) -> np.ndarray:
        """(K,) target speed along the path: limit and curves, braking to stand at `stop_s` (to yield) at
        `stop_decel_mps2`, and slow enough before junctions to stop there when a conflict shows up late."""
        c = self.config
        v_target = np.minimum(self._target_speeds(scene, path, path_s),
                              np.sqrt(2 * c.stop_decel_mps2 * np.maximum(stop_s - path_s, 0.0)))
        for front_at_start in _junction_starts(junction, path_s) - scene.ego.length_m / 2:
            before = path_s < front_at_start
            v_target[before] = np.minimum(v_target[before], np.sqrt(
                c.junction_approach_speed_mps**2 + 2 * c.curve_decel_mps2 * (front_at_start - path_s[before])))
        return v_target

    def _choose_profile(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray, v_target: np.ndarray,
                        leaders: list, committed: bool, owner: np.ndarray, near_future: np.ndarray) -> np.ndarray:
        """(T,) distance along the path every `rollout_step_s` of the chosen speed proposal.

        Comfortable proposals, fastest first (in a junction one clearing it briskly before them), then a
        firm stop, and a hard and an emergency stop only if all of them run into an agent. Each is scored by (comes
        within `emergency_ttc_s` of a collision or its rollout within `contact_margin_m` of a leader, how far
        into the leader it runs, summed shortfall of its TTC under `min_ttc_s` along the checked part of the
        plan); the first without shortfall is taken, else the best scored."""
        c = self.config
        accel, decel, jerk = c.idm_max_accel_mps2, c.max_decel_mps2, c.max_jerk_mps3
        proposals = [(f * v_target, accel, decel, jerk) for f in c.speed_fractions]
        if committed:
            proposals.insert(0, (v_target, c.junction_accel_mps2, decel, jerk))
        proposals.append((0.0 * v_target, accel, c.firm_decel_mps2, c.firm_jerk_mps3))
        last_resorts = [(0.0 * v_target, accel, c.hard_decel_mps2, c.hard_jerk_mps3),
                        (0.0 * v_target, accel, c.emergency_decel_mps2, c.emergency_jerk_mps3)]
        checked = near_future.shape[1]
        best_score, best_s = None, None
        for k, (desired, max_accel, max_decel, max_jerk) in enumerate(proposals + last_resorts):
            if k >= len(proposals) and not best_score[0]:
                break  # harder stops only when every gentler proposal runs into an agent
            s, v, overrun = self._rollout(scene, path_s, desired, leaders, max_accel, max_decel, max_jerk)
            ttc = self._ttc_along(scene, path, path_s, s[:checked], v[:checked], owner, near_future)
            score = (overrun > 0.0 or bool((ttc < c.emergency_ttc_s).any()), overrun,
                     float(np.maximum(c.min_ttc_s - ttc, 0.0).sum()))
            if best_score is None or score < best_score:  # ties keep the earlier, gentler proposal
                best_score, best_s = score, s
            if score[2] == 0.0 and not score[0]:
                break
        return best_s

    def _path_ahead(self, scene: SceneFrame) -> np.ndarray:
        """(K, 2) smoothed route centerline from the ego's projection on, `path_preview_m` long, every `path_step_m`."""
        c = self.config
        pts = scene.route.points_xy_m
        s_route = polyline_arclength(pts)
        half = round(c.path_smoothing_m / c.path_step_m)
        offsets = c.path_step_m * np.arange(-half, round(c.path_preview_m / c.path_step_m) + half + 1)
        raw = along_polyline(pts, s_route, scene.route_progress_m + offsets)
        kernel = np.full(2 * half + 1, 1.0 / (2 * half + 1))
        smooth = np.stack([np.convolve(raw[:, k], kernel, mode="valid") for k in range(2)], axis=1)
        # Start the path at the ego, off the route as it may be, and blend back onto the route.
        along = c.path_step_m * np.arange(len(smooth))
        return smooth + (scene.ego.xy - smooth[0]) * np.maximum(0.0, 1.0 - along / c.rejoin_m)[:, None]

    def _keep_on_road(self, path: np.ndarray, ego: EgoState, area, wheelbase_m: float) -> np.ndarray:
        """Shift the path sideways where the ego's box on it would come closer than `road_edge_margin_m` to
        the drivable area's edge (the route's lanes need not join smoothly: highway-env's roundabout).

        In a curve the box of a centre-referenced bicycle whose centre slips points out of the curve by
        its slip angle asin(curvature x wheelbase / 2): its rear swings inside, its front outside
        (`wheelbase_m` 0: a box along the path, as on SUMO)."""
        c = self.config
        n = min(len(path), round(c.road_check_m / c.path_step_m) + 1)
        d = np.gradient(path[:n], axis=0)
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        normal = np.stack([-np.sin(heading), np.cos(heading)], axis=-1)  # (n, 2), to the left
        curvature = np.gradient(heading) / np.maximum(np.linalg.norm(d, axis=1), 1e-6)
        yaw = heading - np.arcsin(np.clip(curvature * wheelbase_m / 2, -1.0, 1.0))
        k = round(c.max_road_shift_m / c.road_shift_step_m)
        shifts = c.road_shift_step_m * np.array(sorted(range(-k, k + 1), key=abs))  # (C,), smallest first
        centres = path[:n, None] + shifts[None, :, None] * normal[:, None]  # (n, C, 2)
        grown = np.broadcast_to(np.array([ego.length_m, ego.width_m]) + 2 * c.road_edge_margin_m, (n, len(shifts), 2))
        boxes = np.concatenate([centres, np.broadcast_to(yaw[:, None, None], (n, len(shifts), 1)), grown], axis=-1)
        corners = box_corners(boxes)
        inside = shapely.contains_xy(area, corners[..., 0], corners[..., 1]).all(axis=-1)  # (n, C)
        shift = np.where(inside.any(axis=1), shifts[inside.argmax(axis=1)], 0.0)
        if not shift.any():
            return path
        # Hold each shift over the ramp, then blend: the shifted path stays smooth and keeps the margin.
        width = 2 * round(c.road_shift_ramp_m / c.path_step_m) + 1
        held = maximum_filter1d(np.maximum(shift, 0.0), width) + minimum_filter1d(np.minimum(shift, 0.0), width)
        shift = uniform_filter1d(held, width)
        shift *= np.minimum(1.0, c.path_step_m * np.arange(n) / c.rejoin_m)  # the path starts at the ego
        shifted = path.copy()
        shifted[:n] += shift[:, None] * normal
        return shifted

    def _target_speeds(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray) -> np.ndarray:
        c = self.config
        limit = scene.speed_limit_mps if np.isfinite(scene.speed_limit_mps) else c.max_speed_mps
        v_max = min(c.max_speed_mps, limit - c.speed_limit_margin_mps)
        heading = np.unwrap(np.arctan2(np.diff(path[:, 1]), np.diff(path[:, 0])))
        curvature = np.abs(np.gradient(heading) / np.maximum(np.diff(path_s), 1e-6))
        curvature = np.concatenate([curvature, curvature[-1:]])
        v_local = np.minimum(v_max, np.sqrt(c.comfort_lateral_accel_mps2 / np.maximum(curvature, 1e-6)))
        # Slow down ahead of curves: v(s)^2 <= v(s')^2 + 2 b (s' - s).
        allowed = np.sqrt(np.min(v_local[None, :] ** 2 + 2 * c.curve_decel_mps2
                                 * np.maximum(path_s[None, :] - path_s[:, None], 0.0)
                                 + np.where(path_s[None, :] < path_s[:, None], np.inf, 0.0), axis=1))
        return np.maximum(allowed, c.min_target_speed_mps)

    # ----------------------------------------------------------------------------------------
    def _rollout(self, scene: SceneFrame, path_s: np.ndarray, desired: np.ndarray, leaders: list,
                 max_accel: float, max_decel: float, max_jerk: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(T,), (T,): distance along the path and speed every `rollout_step_s` over the plan horizon,
        following `leaders` [(gap m, speed m/s, acceleration m/s^2 <= 0 held for `leader_brake_horizon_s`,
        then their speed)]; and how far (m) the ego comes within `contact_margin_m` of a leader's back
        (0: never; leaders already that close do not count, braking cannot undo that)."""
        c = self.config
        dt = c.rollout_step_s
        s, speed = 0.0, max(0.0, scene.ego.speed_mps)
        command = accel = scene.ego.acceleration_mps2
        gaps = np.array([g for g, _, _ in leaders])
        speeds = np.array([v for _, v, _ in leaders])
        braking = np.array([a for _, _, a in leaders])
        blend = min(1.0, dt / c.actuator_lag_s)
        out_s, out_v = [], []
        ahead = gaps > c.contact_margin_m
        overrun = 0.0
        for step in range(round(PLAN_STEPS * PLAN_DT_S / dt)):
            wanted = self._acc(speed, float(np.interp(s, path_s, desired)), gaps - s, speeds, max_accel)
            wanted = float(np.clip(wanted, -max_decel, max_accel))
            command = float(np.clip(wanted, command - max_jerk * dt, command + max_jerk * dt))
            accel += blend * (command - accel)  # what the tracker's actuator makes of it
            new_speed = max(0.0, speed + accel * dt)
            if new_speed == 0.0:
                command = accel = 0.0  # standing still: braking does not push backwards
            s += 0.5 * (speed + new_speed) * dt
            speed = new_speed
            leader_accel = braking if (step + 1) * dt <= c.leader_brake_horizon_s else 0.0
            new_speeds = np.maximum(0.0, speeds + leader_accel * dt)
            gaps = gaps + 0.5 * (speeds + new_speeds) * dt
            speeds = new_speeds
            if ahead.any():
                overrun = max(overrun, float(np.max(c.contact_margin_m - (gaps - s)[ahead])))
            out_s.append(s)
            out_v.append(speed)
        if c.terminal_stop_check and ahead.any():
            overrun = max(overrun, self._terminal_overrun(s, speed, gaps[ahead], speeds[ahead], braking[ahead],
                                                          max_decel))
        return np.array(out_s), np.array(out_v), overrun

    def _terminal_overrun(self, s: float, speed: float, gaps: np.ndarray, speeds: np.ndarray,
                          braking: np.ndarray, max_decel: float) -> float:
        """How far (m) the ego, stopping at `max_decel` from the rollout's end (at `s` m, `speed` m/s), runs
        within `contact_margin_m` of where leaders seen braking hard (`braking` m/s^2) stop; 0 if nowhere."""
        c = self.config
        stopping = braking <= -c.terminal_stop_min_brake_mps2
        if not stopping.any():
            return 0.0
        leader_stop = gaps[stopping] + speeds[stopping] ** 2 / (2.0 * -braking[stopping])
        ego_stop = s + speed**2 / (2.0 * max_decel)
        return float(max(0.0, np.max(ego_stop + c.contact_margin_m - leader_stop)))

    def _acc(self, v: float, v_desired: float, gaps_m: np.ndarray, obstacle_speeds: np.ndarray, a: float) -> float:
        """ACC model acceleration (Treiber & Kesting, Traffic Flow Dynamics 11.3) with maximum acceleration
        `a`, the least over obstacles."""
        c = self.config
        b = c.idm_comfort_decel_mps2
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

    def _predict(self, scene: SceneFrame, road: RoadMap | None,
                 times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hypotheses of the agents' future: (R,) the agent of each and (R, T, 4) its centre x, y, yaw and speed;
        and (N,) each agent's acceleration over its last history frame, m/s^2 (NaN where unknown).

        An agent driving along a lane follows each way the lane graph continues (it may turn at the next
        junction); one off the lanes keeps its last turn rate. Either keeps speeding up as over its last
        history frame for `accel_horizon_s` (pulling out), but one braking keeps its speed (it may as well
        pull away again; at a crossing that is the worse case). One that moved unlike its heading and speed
        say (a wreck sliding after a crash) keeps the motion seen over its last history frame."""
        c = self.config
        agents = scene.all_agents
        velocity = agents.velocities_xy_mps.copy()
        yaw_rate = np.zeros(len(agents))
        observed_accel = np.full(len(agents), np.nan)
        erratic = np.zeros(len(agents), dtype=bool)
        hist = scene.agents
        index = {int(i): k for k, i in enumerate(hist.ids)}
        for j, agent_id in enumerate(agents.ids.tolist()):
            k = index.get(agent_id)
            if k is None or not hist.history_valid[k, -1]:
                continue
            past = hist.history_boxes[k, -1]
            turn = wrap_angle(agents.boxes[j, 2] - past[2])
            moved = (agents.boxes[j, :2] - past[:2]) / HISTORY_DT_S
            mean_heading = past[2] + turn / 2  # the chord of a turn at constant rate
            direction = np.array([np.cos(mean_heading), np.sin(mean_heading)])
            expected = agents.speeds_mps[j] * direction
            if np.linalg.norm(moved - expected) > c.erratic_speed_mps and not self._braking_hard(moved, direction,
                                                                                              agents.speeds_mps[j]):
                velocity[j], erratic[j] = moved, True
                observed_accel[j] = 0.0
            else:
                yaw_rate[j] = turn / HISTORY_DT_S
                # The mean speed over the frame is the speed at its middle.
                observed_accel[j] = (agents.speeds_mps[j] - np.linalg.norm(moved)) / (HISTORY_DT_S / 2)
        accel = np.clip(np.nan_to_num(observed_accel), 0.0, c.max_predicted_accel_mps2)
        distance, speed = travel(np.linalg.norm(velocity, axis=1), accel, times, c.accel_horizon_s)
        ctrv = predict_ctrv(agents, velocity, yaw_rate, times, distance, speed)
        on_lanes = [None] * len(agents) if road is None else road.lane_futures(
            agents, ~erratic, times, distance, speed, c.lane_match_heading_rad, c.on_lane_m, c.max_hypotheses,
            c.lane_change_heading_rad)
        owner, futures = [], []
        for j, lanes in enumerate(on_lanes):
            hypotheses = ctrv[j][None] if lanes is None else lanes
            owner += [j] * len(hypotheses)
            futures.append(hypotheses)
        if not futures:
            return np.zeros(0, dtype=int), np.zeros((0, len(times), 4)), observed_accel
        return np.array(owner), np.concatenate(futures), observed_accel

    def _braking_hard(self, moved: np.ndarray, direction: np.ndarray, speed_mps: float) -> bool:
        """Whether motion unlike an agent's heading and speed (`moved`: its mean velocity over the last
        history frame, m/s) is a hard brake along its heading rather than a slide: the mean speed over
        the frame is the speed at its middle, so braking at 8 m/s^2 puts it 2 m/s above the speed now."""
        c = self.config
        along = float(moved @ direction)
        sideways = float(np.linalg.norm(moved - along * direction))
        accel = (speed_mps - along) / (HISTORY_DT_S / 2)
        return sideways <= c.erratic_speed_mps and -c.max_plausible_accel_mps2 <= accel < 0.0

    def _obstacles(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray, owner: np.ndarray,
                   predicted: np.ndarray, times: np.ndarray, junction: np.ndarray | None,
                   committed: bool, observed_accel: np.ndarray,
                   stopping_lanes: list[tuple[np.ndarray, int]]) -> tuple[list[tuple[float, float, float]], float]:
        """Leaders [(gap from the ego's front to their back along the path m, their speed along it m/s, the
        braking they are rolled out with m/s^2)], and how far the ego may drive before it has to stand to yield (inf: no need), given the agents'
        predicted hypotheses (`owner`, `predicted` (R, T, 4) at `times`).

        `junction` (K,) marks the path samples that other lanes cross: the ego yields to a conflict in a
        junction before the junction, and once `committed` to one it yields to nothing (waiting inside
        blocks the crossing traffic, which then runs into it; the TTC check still brakes for danger)."""
        c = self.config
        agents = scene.all_agents
        if not len(agents):
            return [], np.inf
        ego = scene.ego
        stop_s = np.inf
        # Agents on the corridor now: leaders; the nearest suffices.
        s_now, lat_now, tangent_now = _project_points(agents.boxes[:, :2], path, path_s)
        half = ego.width_m / 2 + agents.boxes[:, 4] / 2 + c.corridor_margin_m
        ahead = (np.abs(lat_now) < half) & (s_now > 0.0) & (s_now < path_s[-1] - 1e-6)
        along = np.einsum("nd,nd->n", agents.velocities_xy_mps, tangent_now)
        gap_now = s_now - ego.length_m / 2 - agents.boxes[:, 3] / 2
        followed = set()
        if ahead.any():
            followed.add(int(np.flatnonzero(ahead)[np.argmin(gap_now[ahead])]))
        held = self._held_by_signals(agents, stopping_lanes)
        # Agents predicted to enter the corridor.
        braking_distance = ego.speed_mps**2 / (2 * c.max_decel_mps2)
        path_heading = np.arctan2(tangent_now[:, 1], tangent_now[:, 0])
        same_direction = np.abs(wrap_angle(agents.boxes[:, 2] - path_heading)) < c.same_direction_rad
        for r, j in enumerate(owner):
            behind_in_lane = np.abs(lat_now[j]) < half[j] and s_now[j] <= 0.0
            if ahead[j] or behind_in_lane or held[j]:
                continue  # a leader, or a follower (followers adapt to us), or one a signal holds
            s_p, lat_p, tangent_p = _project_points(predicted[r, :, :2], path, path_s)
            inside = (np.abs(lat_p) < half[j]) & (s_p > 0.0) & (s_p < path_s[-1] - 1e-6)
            if not inside.any():
                continue
            if same_direction[j] and np.isfinite(s_now[j]):
                # Cutting in from alongside: follow it from now if it is ahead, else it merges behind.
                if s_now[j] > 0.0:
                    followed.add(int(j))
                continue
            first = int(np.flatnonzero(inside)[0])
            t_in, t_out = times[first], times[inside][-1]
            s_conflict = float(s_p[first])
            d_front = s_conflict - ego.length_m / 2 - agents.boxes[j, 4] / 2
            if d_front < braking_distance:
                continue  # too late to stop before it
            if c.merge_headway_s is not None and _runs_along(predicted[r, inside, 2], tangent_p[inside],
                                                             c.same_direction_rad):
                # It goes on along the path (a ring's traffic past its entry, the main road past an on-ramp).
                conflict = self._merge_conflict(float(predicted[r, first, 3]), t_in, d_front, ego, agents.boxes[j, 3:5])
            else:
                v_go = max(ego.speed_mps, c.min_crossing_speed_mps)
                ego_in = d_front / v_go
                ego_out = (d_front + ego.length_m + agents.boxes[j, 3] + agents.boxes[j, 4]) / v_go
                conflict = ego_in < t_out + c.gap_acceptance_s and ego_out > t_in - c.gap_acceptance_s
            if not committed and conflict:
                stop_s = min(stop_s, self._yield_point(path_s, s_conflict, d_front, ego, junction,
                                                       braking_distance))
        leaders = [(float(gap_now[j]), max(0.0, float(along[j])),
                    self._leader_braking(j, s_now, agents.boxes[:, 3], along, ahead, float(observed_accel[j])))
                   for j in sorted(followed)]
        return leaders, stop_s

    def _signal_stops(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray) -> list[tuple[float, float, float]]:
        """Standing leaders [(gap from the ego's front to the stop line m, 0, 0)] at the stop lines of the red
        signals on the path ahead, and of the yellow ones the ego can stop for at `idm_comfort_decel_mps2`.

        A signal's stop line is the start of the signalised lane that carries its link: SUMO's internal
        lanes (ids beginning with ':') hold the state of their own link (`envs.sumo.backend.traffic_lights`);
        an incoming lane holds a copy of the state of its link onto the route, which ends at that same line,
        so it is not read. A link through a junction may run over several internal lanes, all holding its
        state: only the first, the one no other signalised lane of the path runs into, has the stop line (the
        ego never stands in the junction for a signal). A lane is the path's where every point of it in range
        lies within `signal_on_path_m` of the path: a turn leaving the same stop line strays from a straight path."""
        c = self.config
        elements = scene.map_elements
        signalised = [i for i in np.flatnonzero((elements.traffic_lights != int(TrafficLight.NONE))
                                                & (elements.types == int(MapElementType.CENTERLINE)))
                      if _is_internal_lane(elements.element_ids[i])]
        spans = {}  # element -> (start, end) arclength along the path, for the path's own signalised lanes
        for i in signalised:
            s, lateral, _ = _project_points(elements.points_xy_m[i], path, path_s)
            # points behind the path's start (the ego) project to -inf: a lane the ego is in runs on from there
            if (np.abs(lateral) < c.signal_on_path_m).all() and s[-1] > s[0] and s[-1] < np.inf:
                spans[i] = (float(s[0]), float(s[-1]))
        ego = scene.ego
        comfortable_stop_m = max(ego.speed_mps, 0.0) ** 2 / (2 * c.idm_comfort_decel_mps2)
        stops = []
        for i, (start, _) in spans.items():
            light = elements.traffic_lights[i]
            if light not in STOPPING_LIGHTS:
                continue
            if any(abs(end - start) < c.signal_on_path_m for j, (_, end) in spans.items() if j != i):
                continue  # a link's later internal lane, inside the junction
            gap = start - ego.length_m / 2
            if gap < 0.0:
                continue  # past the stop line: clear the junction
            if light == int(TrafficLight.YELLOW) and gap < comfortable_stop_m:
                continue  # too close to stop comfortably: go on through on yellow
            stops.append((gap, 0.0, 0.0))
        return stops

    def _held_by_signals(self, agents: AgentsSnapshot, stopping_lanes: list[tuple[np.ndarray, int]]) -> np.ndarray:
        """(N,) bool over `agents`: those that a red signal, or a yellow one they can stop
        for at `signal_stop_decel_mps2`, holds before their stop line, so that the ego does not yield to them.
        An agent is held on a signalised incoming lane of `stopping_lanes` (internal lanes are not among them,
        `_stopping_lanes`), whose state is that of its most permissive link (`envs.sumo.backend.traffic_lights`,
        for lanes off the ego's route): red there, every way on from it is red. It must lie within
        `signal_on_path_m` of the lane, head along it within `same_direction_rad`, and its front not be over the line."""
        c = self.config
        held = np.zeros(len(agents.ids), bool)
        if not len(held):
            return held
        speed = np.linalg.norm(agents.velocities_xy_mps, axis=1)
        for lane, light in stopping_lanes:
            lane_s = polyline_arclength(lane)
            s, lateral, tangent = _project_points(agents.boxes[:, :2], lane, lane_s)
            heading = np.arctan2(tangent[:, 1], tangent[:, 0])
            on = (np.isfinite(s) & (np.abs(lateral) < c.signal_on_path_m)
                  & (np.abs(wrap_angle(agents.boxes[:, 2] - heading)) < c.same_direction_rad))
            to_line = lane_s[-1] - s - agents.boxes[:, 3] / 2  # from its front to the stop line
            if light == int(TrafficLight.YELLOW):
                on &= to_line >= speed**2 / (2 * c.signal_stop_decel_mps2)
            held |= on & (to_line > 0.0)  # one whose front is over the line is going through
        return held

    def _merge_conflict(self, agent_speed_mps: float, t_in: float, d_front: float, ego: EgoState,
                        agent_size_m: np.ndarray) -> bool:
        """Whether the ego must yield to an agent that enters its corridor `d_front` m ahead of its front at
        `t_in` s, at `agent_speed_mps`, and then goes on along the path: merging with it, the ego (speeding up
        from its speed at `idm_max_accel_mps2`, at least `min_crossing_speed_mps`) goes in ahead of it with
        `merge_headway_s` to spare, plus the gap the agent closes braking to the ego's speed then (at IDM's
        comfortable deceleration) in the agent's time, or behind it, its front reaching the corridor
        `merge_headway_s` after the agent's rear has passed. `agent_size_m`: length, width."""
        c = self.config
        length, width = float(agent_size_m[0]), float(agent_size_m[1])
        ego_in, _ = self._time_to_cover(d_front, ego.speed_mps)
        ego_in_lane, v_in = self._time_to_cover(d_front + ego.length_m + width, ego.speed_mps)  # its rear past the near side
        closing = max(0.0, agent_speed_mps - v_in)
        braking_s = closing**2 / (2 * c.idm_comfort_decel_mps2 * max(agent_speed_mps, 1e-6))
        ahead = t_in >= ego_in_lane + c.merge_headway_s + braking_s
        agent_past = t_in + (length + width) / max(agent_speed_mps, c.min_crossing_speed_mps)
        behind = ego_in >= agent_past + c.merge_headway_s
        return not (ahead or behind)

    def _time_to_cover(self, distance_m: float, speed_mps: float) -> tuple[float, float]:
        """(s, m/s): the time the ego takes to drive `distance_m` speeding up at `idm_max_accel_mps2` from
        `speed_mps` (at least `min_crossing_speed_mps`, as a crossing from rest assumes), and its speed then;
        no speed limit caps it (the conflicts that matter lie a few seconds ahead)."""
        c = self.config
        v0, a = max(speed_mps, c.min_crossing_speed_mps), c.idm_max_accel_mps2
        d = max(distance_m, 0.0)
        t = (np.sqrt(v0**2 + 2 * a * d) - v0) / a
        return float(t), float(v0 + a * t)

    def _leader_braking(self, j: int, s_now: np.ndarray, lengths: np.ndarray, along: np.ndarray,
                        on_path: np.ndarray, observed_accel_mps2: float) -> float:
        """The deceleration (<= 0, m/s^2) leader `j` is rolled out with: the harder of how it was seen
        braking (NaN: not seen yet) and IDM's braking term against the next agent ahead of it on the path
        (agents `on_path` at arclengths `s_now` with `lengths` and speeds `along` the path)."""
        c = self.config
        seen = min(0.0, observed_accel_mps2) if np.isfinite(observed_accel_mps2) else 0.0
        beyond = on_path & (s_now > s_now[j])
        if not beyond.any():
            return seen
        k = int(np.flatnonzero(beyond)[np.argmin(s_now[beyond])])
        gap = max(float(s_now[k] - s_now[j] - (lengths[j] + lengths[k]) / 2), 0.1)
        v, closing = max(0.0, float(along[j])), float(along[j] - along[k])
        a, b = c.leader_idm_accel_mps2, c.idm_comfort_decel_mps2
        desired_gap = c.idm_jam_distance_m + max(0.0, v * c.idm_time_headway_s + v * closing / (2 * np.sqrt(a * b)))
        idm_braking = -a * (desired_gap / gap) ** 2
        return max(-c.leader_max_brake_mps2, min(seen, idm_braking))

    def _yield_point(self, path_s: np.ndarray, s_conflict: float, d_front: float, ego: EgoState,
                     junction: np.ndarray | None, braking_distance_m: float) -> float:
        """How far the ego may drive when it yields to a conflict `d_front` ahead of its front."""
        c = self.config
        comfortable_stop_m = ego.speed_mps**2 / (2 * c.idm_comfort_decel_mps2)
        i = int(np.searchsorted(path_s, s_conflict))
        if junction is None or i >= len(junction) or not junction[i]:
            # As far back as it can stop without braking hard, short of the conflict.
            return max(d_front - c.stop_before_conflict_m, min(comfortable_stop_m, d_front - c.min_stop_gap_m))
        start = i
        while start > 0 and junction[start - 1]:
            start -= 1
        front_to_junction = path_s[start] - ego.length_m / 2
        if front_to_junction - c.junction_stop_margin_m >= braking_distance_m:
            return front_to_junction - c.junction_stop_margin_m
        # Too close to stop before the junction. An ego no faster than the junction approach speed (one that
        # crept in) stops short of the conflict if it still can, rather than creep on into crossing
        # traffic; a faster one clears the junction.
        short_of_conflict = min(comfortable_stop_m, d_front - c.min_stop_gap_m)
        if ego.speed_mps <= c.junction_approach_speed_mps and short_of_conflict >= braking_distance_m:
            return short_of_conflict
        return np.inf

    def _ttc_along(self, scene: SceneFrame, path: np.ndarray, path_s: np.ndarray, s: np.ndarray, v: np.ndarray,
                   owner: np.ndarray, agents_future: np.ndarray) -> np.ndarray:
        """(T,) constant-velocity time to collision (the closed-loop TTC test) at each of the ego's planned
        states `s`, `v` (T,) against the agents' predicted hypotheses (`owner` (R,), (R, T, 4): x, y, yaw,
        speed); 0 for a predicted contact, inf if none within the projection or where the ego stands."""
        c = self.config
        agents = scene.all_agents
        ttc = np.full(len(s), np.inf)
        moving = v > c.stopped_speed_mps
        if not len(owner) or not moving.any():
            return ttc
        ego = scene.ego
        steps = np.flatnonzero(moving)
        s, v, agents_future = s[moving], v[moving], agents_future[:, moving]
        length, width = agents.boxes[owner, 3], agents.boxes[owner, 4]
        xy = np.stack([np.interp(s, path_s, path[:, k]) for k in range(2)], axis=1)
        heading = np.unwrap(np.arctan2(np.diff(path[:, 1]), np.diff(path[:, 0])))
        yaw = np.interp(s, 0.5 * (path_s[:-1] + path_s[1:]), heading)
        direction = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)  # (T, 2)
        # Agents behind the ego's rear axle (by angle) are not tested, as in the metric.
        rear_axle = xy - 0.25 * ego.length_m * direction
        ray = agents_future[..., :2] - rear_axle[None]  # (R, T, 2)
        angle = np.arctan2(direction[None, :, 0] * ray[..., 1] - direction[None, :, 1] * ray[..., 0],
                           np.einsum("td,ntd->nt", direction, ray))
        tested = np.abs(angle) <= c.behind_angle_rad
        projection = c.ttc_projection_step_s * np.arange(round(c.ttc_projection_s / c.ttc_projection_step_s) + 1)
        yaw_a = agents_future[..., 2]
        agent_velocity = agents_future[..., 3:] * np.stack([np.cos(yaw_a), np.sin(yaw_a)], axis=-1)  # (R, T, 2)
        agent_xy = agents_future[:, :, None, :2] + agent_velocity[:, :, None] * projection[None, None, :, None]
        ego_xy = xy[:, None, :] + (v[:, None] * projection[None, :])[..., None] * direction[:, None, :]  # (T, P, 2)
        # Only agents that can come within reach over the projection need the box test.
        reach = 0.5 * (np.hypot(ego.length_m, ego.width_m) + np.hypot(length, width))
        near = tested & (np.linalg.norm(agent_xy - ego_xy[None], axis=-1).min(axis=-1) <= reach[:, None])
        n, t = np.nonzero(near)
        if not len(n):
            return ttc
        ego_boxes = np.concatenate([ego_xy[t], np.broadcast_to(np.stack(
            [yaw[t], np.full(len(t), ego.length_m), np.full(len(t), ego.width_m)], axis=-1)[:, None],
            (len(t), len(projection), 3))], axis=-1)
        agent_boxes = np.concatenate([agent_xy[n, t], np.broadcast_to(np.stack(
            [agents_future[n, t, 2], length[n], width[n]], axis=-1)[:, None],
            (len(t), len(projection), 3))], axis=-1)
        hit = boxes_overlap(ego_boxes, agent_boxes)  # (pairs, P)
        first = np.where(hit.any(axis=1), projection[hit.argmax(axis=1)], np.inf)
        np.minimum.at(ttc, steps[t], first)
        return ttc


def _stopping_lanes_in_range(scene: SceneFrame) -> list[tuple[np.ndarray, int]]:
    """`ExpertPolicy._stopping_lanes` from the scene's map elements in range."""
    e = scene.map_elements
    stopping = np.isin(e.traffic_lights, list(STOPPING_LIGHTS)) & (e.types == int(MapElementType.CENTERLINE))
    return [(e.points_xy_m[i], int(e.traffic_lights[i])) for i in np.flatnonzero(stopping)
            if not _is_internal_lane(e.element_ids[i])]


def _is_internal_lane(element_id: str) -> bool:
    """SUMO's internal lanes (a junction's connections) have ids beginning with ':' (SUMO's own convention)."""
    return element_id.startswith(":")


def _in_junction(junction: np.ndarray | None, path_s: np.ndarray, front_m: float, commit_m: float) -> bool:
    """Whether the ego (its centre at the path's start, front `front_m` on) is in a junction: its body
    on a marked sample of a run that began at least `commit_m` behind its front."""
    if junction is None or not junction[path_s <= front_m].any():
        return False
    return bool(junction[0] or path_s[np.argmax(junction)] < front_m - commit_m)


def _junction_starts(junction: np.ndarray | None, path_s: np.ndarray) -> np.ndarray:
    """Arclengths at which the path enters a junction (a run of marked samples)."""
    if junction is None:
        return np.zeros(0)
    return path_s[np.flatnonzero(junction & ~np.concatenate([[False], junction[:-1]]))]


def _runs_along(yaw_rad: np.ndarray, tangents: np.ndarray, max_angle_rad: float) -> bool:
    """Whether an agent heads along the path, within `max_angle_rad`, at any of its predicted states in the
    corridor (yaw (K,), the path's unit tangent at each (K, 2))."""
    path_yaw = np.arctan2(tangents[:, 1], tangents[:, 0])
    return bool((np.abs(wrap_angle(yaw_rad - path_yaw)) < max_angle_rad).any())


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
