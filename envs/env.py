"""`ClosedLoopEnv`: one Gymnasium environment over any backend.

Action: a planned trajectory (6 ego-frame waypoints at 0.5 s, see `envs.trajectory`) tracked by
our controller at the simulator rate, or with `action_mode="control"` a raw
(acceleration m/s^2, steering rad) pair held for one planning period. One `step` = one planning
period (`sim_hz / plan_hz` simulator ticks). Every tick is logged for the metrics
(`episode_log()`), and our own oriented-box test finds collisions on every tick.

Agents are reactive by default (the simulator drives them and they react to the ego). With
`reset(options={"replay_log": log})` the episode is non-reactive: the backend's traffic is switched
off and the agents of a logged episode (`envs.replay`) are replayed tick by tick instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from envs.backend import AutopilotBackend, SimulatorBackend
from envs.controller import ControllerConfig, TrajectoryController
from envs.episode_log import EpisodeLog, EpisodeRecorder, route_goal_m
from envs.factory import make_backend
from envs.geometry import boxes_overlap_near, ego_to_world, world_to_ego
from envs.lanes import LaneLocator, RouteTracker
from envs.observation import ObservationConfig, encode_observation, observation_space
from envs.render import BevRenderer
from envs.replay import LoggedAgents
from envs.scene import AgentsSnapshot, SceneFrame
from envs.scene_builder import HistoryBuffer, SceneBuilder
from envs.trajectory import MAX_WAYPOINT_DISTANCE_M, PLAN_DT_S, PLAN_STEPS, InvalidActionError, real_array, validate_waypoints
from scenarios.spec import ScenarioSpec

ACTION_MODES = ("trajectory", "control")


@dataclass(frozen=True)
class EnvConfig:
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    action_mode: str = "trajectory"
    terminate_on_collision: bool = True
    collision_reward: float = -1.0  # reward term on the step of a collision
    progress_reward_per_m: float = 0.05  # reward term per metre along the route


class ClosedLoopEnv(gym.Env):
    # One frame per planning step. "rgb_array": an ego-centred bird's-eye view (`envs.render`).
    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1.0 / PLAN_DT_S))}

    def __init__(self, scenario: str | ScenarioSpec, config: EnvConfig | None = None, render_mode: str | None = None,
                 **config_overrides):
        from scenarios.catalog import get_scenario

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode

        self.spec_scenario = scenario if isinstance(scenario, ScenarioSpec) else get_scenario(scenario)
        config = config or EnvConfig()
        if config_overrides:
            config = EnvConfig(**{**config.__dict__, **config_overrides})
        if config.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {config.action_mode!r}")
        self.config = config
        self.backend: SimulatorBackend = make_backend(self.spec_scenario)
        self.observation_space = observation_space(config.observation)
        c = config.controller
        if config.action_mode == "trajectory":
            self.action_space = gym.spaces.Box(-MAX_WAYPOINT_DISTANCE_M / np.sqrt(2), MAX_WAYPOINT_DISTANCE_M / np.sqrt(2),
                                               shape=(PLAN_STEPS, 2), dtype=np.float32)
        else:
            self.action_space = gym.spaces.Box(np.array([-c.max_deceleration_mps2, -c.max_steering_rad], np.float32),
                                               np.array([c.max_acceleration_mps2, c.max_steering_rad], np.float32))
        self.controller = TrajectoryController(self.backend.ego_wheelbase_m, c, self.backend.ego_centre_slips)
        self._scene: SceneFrame | None = None
        self._autopilot = False
        self._replay: LoggedAgents | None = None
        self._renderer: BevRenderer | None = None
        self._locator: LaneLocator | None = None
        self._plan_world_m: np.ndarray | None = None  # the last plan, world frame (for render)

    # ----------------------------------------------------------------------------------------
    @property
    def scene(self) -> SceneFrame:
        """The ground-truth scene at the current planning step (for privileged policies)."""
        return self._scene

    @property
    def _time_s(self) -> float:
        return self._tick * self.backend.sim_dt_s  # a tick count, so time does not drift by rounding

    def enable_autopilot(self) -> None:
        """Let the simulator's own driver model drive the ego (SUMO's expert); actions are then ignored."""
        if not isinstance(self.backend, AutopilotBackend):
            raise TypeError(f"{type(self.backend).__name__} has no autopilot")
        self.backend.set_ego_autopilot(True)
        self._autopilot = True

    def episode_log(self) -> EpisodeLog:
        return self._recorder.finish()

    @property
    def agents_mode(self) -> str:
        """The agents of this episode: "non-reactive" (a replayed log) or "reactive" (the simulator's)."""
        return "non-reactive" if self._replay is not None else "reactive"

    # ----------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """`options={"replay_log": EpisodeLog | LoggedAgents}` makes this episode non-reactive (the log
        must come from the same scenario and seed: `ValueError` otherwise); without it, reactive."""
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        self.seed_value = int(seed)
        self._autopilot = False
        self._scene = None  # no step() on a half-reset episode if the replay log is rejected below
        self._replay = _replay_from(options)
        self.backend.set_traffic_enabled(self._replay is None)
        self.backend.reset(self.seed_value)
        self._tick = 0
        self._plan_world_m = None
        static_map, route = self.backend.static_map(), self.backend.route()
        if self._locator is None or self._locator.static_map is not static_map:
            # built once per map: backends hand out the same map object while the road stays the same
            self._renderer, self._locator = None, LaneLocator(static_map)
        obs_cfg = self.config.observation
        self._builder = SceneBuilder(static_map, route, obs_cfg.perception_range_m, obs_cfg.points_per_element)
        ego = self.backend.ego_state()
        if self._replay is not None:
            self._replay.check_matches(self.spec_scenario.name, self.backend.sim_dt_s, static_map, route, ego)
        self._tracker = RouteTracker(route.points_xy_m, ego.xy)
        self._route_goal_m = route_goal_m(route.length_m, ego.length_m)
        self._history = HistoryBuffer()
        if self.config.observation.ego_history_at_start == "steady":
            self._history.seed_steady_ego_past(ego)
        self._recorder = EpisodeRecorder(self.backend.sim_dt_s, route.length_m, static_map.drivable_area)
        self.controller.reset()
        self._collided = False
        self._speed_limit = np.inf  # until the ego is on a lane that has one
        self._observe_tick(self._agents_now())
        return self._make_observation(), self._info()

    def step(self, action):
        if self._scene is None:
            raise RuntimeError("call reset() before step()")
        if self._autopilot and self._replay is not None:
            raise RuntimeError("the simulator's autopilot cannot see replayed agents (it would drive through "
                               "them): a non-reactive episode needs a policy that drives through actions")
        action = self._check_action(action)
        if self.config.action_mode == "trajectory":
            self.controller.set_plan(action, self._scene.ego, self._time_s)
            if self.render_mode is not None:  # kept only for render(): nothing added to the step otherwise
                self._plan_world_m = ego_to_world(action, self._scene.ego.xy, self._scene.ego.yaw_rad)
        progress_before = self._tracker.progress_m
        collided_now = route_done = False
        for _ in range(self.spec_scenario.ticks_per_plan):
            if not self._autopilot:
                if self.config.action_mode == "trajectory":
                    accel, steer = self.controller.control(self._ego, self._time_s, self.backend.sim_dt_s)
                else:
                    accel, steer = float(action[0]), float(action[1])
                self.backend.set_ego_control(accel, steer)
            self.backend.tick()
            self._tick += 1
            collided_now |= self._observe_tick(self._agents_now())
            route_done = self._tracker.progress_m >= self._route_goal_m
            if route_done or (collided_now and self.config.terminate_on_collision):
                break  # the episode ends at the tick it completes its route (or collides)
        self._collided |= collided_now
        obs = self._make_observation()
        rewards = {
            "progress": self.config.progress_reward_per_m * (self._tracker.progress_m - progress_before),
            "collision": self.config.collision_reward * float(collided_now),
        }
        terminated = bool(route_done or (collided_now and self.config.terminate_on_collision))
        truncated = bool(not terminated and self._time_s >= self.spec_scenario.duration_s - 1e-9)
        info = self._info()
        info["rewards"] = rewards
        info["route_completed"] = bool(route_done)
        return obs, float(sum(rewards.values())), terminated, truncated, info

    # ----------------------------------------------------------------------------------------
    def _check_action(self, action) -> np.ndarray:
        if self.config.action_mode == "trajectory":
            return validate_waypoints(action)
        a = real_array(action, "control action")
        if a.shape != (2,) or not np.isfinite(a).all():
            shown = a.tolist() if a.size <= 2 else f"an array of shape {a.shape}"
            raise InvalidActionError(f"control action must be 2 finite numbers (acceleration, steering), got {shown}")
        # Compared in float64: a cast to the space's float32 would overflow huge values to inf.
        low, high = self.action_space.low.astype(np.float64), self.action_space.high.astype(np.float64)
        if not np.all((low <= a) & (a <= high)):
            raise InvalidActionError(f"control action {a.tolist()} outside [{low.tolist()}, {high.tolist()}] "
                                     "(acceleration m/s^2, steering rad)")
        return a

    def _agents_now(self) -> AgentsSnapshot:
        """The agents at the current tick: the logged ones when replaying, else the simulator's."""
        return self._replay.snapshot(self._tick) if self._replay is not None else self.backend.agents()

    def _observe_tick(self, agents: AgentsSnapshot) -> bool:
        """Log the current tick; returns whether the ego overlaps any agent."""
        ego = self.backend.ego_state()
        self._ego = ego
        progress = self._tracker.update(ego.xy)
        lane = self._locator.query(ego.box)
        if np.isfinite(lane.speed_limit_mps):
            self._speed_limit = lane.speed_limit_mps
        self._recorder.record(self._time_s, ego, agents, lane.heading_rad, lane.in_multiple_lanes, self._speed_limit,
                              progress, self.backend.simulator_collision(), self.backend.ego_ran_red_light())
        self._history.maybe_record(self._time_s, ego, agents)
        self._agents = agents
        return bool(len(agents) and boxes_overlap_near(ego.box[None], agents.boxes).any())

    def _make_observation(self) -> dict[str, np.ndarray]:
        self._scene = self._builder.build(self._time_s, self._ego, self._agents, self._history, self._tracker.progress_m,
                                          self._speed_limit, self.backend.traffic_lights())
        obs = encode_observation(self._scene, self.config.observation)
        if self.config.observation.bev_raster:
            obs["bev_raster"] = self._bev_renderer().raster(self._scene)
        return obs

    def _bev_renderer(self) -> BevRenderer:
        if self._renderer is None:  # one per map (a reset onto another map forgets it)
            self._renderer = BevRenderer(self.backend.static_map(), self.config.observation.raster)
        return self._renderer

    def _info(self) -> dict:
        return {"time_s": self._time_s, "route_progress_m": self._tracker.progress_m, "collided": self._collided,
                "command": int(self._scene.command) if self._scene else None, "seed": self.seed_value,
                "agents": self.agents_mode}

    def render(self) -> np.ndarray | None:
        """The current scene as an (H, W, 3) uint8 bird's-eye view with the ego's last plan (`envs.render`);
        None (with Gymnasium's warning) when the env was made without `render_mode="rgb_array"`."""
        if self.render_mode is None:
            gym.logger.warn('render() called without a render mode: make the env with render_mode="rgb_array"')
            return None
        if self._scene is None:
            raise RuntimeError("call reset() before render()")
        ego = self._scene.ego
        plan = None if self._plan_world_m is None else world_to_ego(self._plan_world_m, ego.xy, ego.yaw_rad)
        return self._bev_renderer().rgb(self._scene, plan)

    def close(self) -> None:
        self.backend.close()


def _replay_from(options: dict | None) -> LoggedAgents | None:
    log = (options or {}).get("replay_log")
    if log is None:
        return None
    return log if isinstance(log, LoggedAgents) else LoggedAgents(log)
