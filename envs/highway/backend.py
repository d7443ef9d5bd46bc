"""`SimulatorBackend` over highway-env 1.12: we build the scene with its env, then tick its road."""

from __future__ import annotations

import numpy as np
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from envs.backend import SimulatorBackend, SimulatorError
from envs.geometry import wrap_angle
from envs.highway.events import ONSET_FIELDS, stage_event
from envs.highway.pruned_road import install as install_pruned_road
from envs.highway.map import build_route, route_lanes, static_map_of, to_world
from scenarios.highway_params import HighwayParams
from envs.scene import AgentClass, AgentsSnapshot, EgoState, Route, StaticMap
from scenarios.spec import ScenarioSpec


class _ScoresOwnRewards:
    """Skips highway-env's reward and info code, which we never use.

    Works around the upstream bug where `reset` evaluates `action in [0, 2]` on the
    `ContinuousAction` array in merge and roundabout (`_rewards`), raising "truth value of an
    array is ambiguous". Our metrics are our own, so the env's info is not needed at all.
    """

    def _info(self, obs, action=None) -> dict:
        return {}

    def _reward(self, action) -> float:
        return 0.0


class _Highway(_ScoresOwnRewards, HighwayEnv):
    pass


class _Merge(_ScoresOwnRewards, MergeEnv):
    pass


class _Roundabout(_ScoresOwnRewards, RoundaboutEnv):
    pass


class _Intersection(_ScoresOwnRewards, IntersectionEnv):
    pass


ENV_CLASSES = {"highway": _Highway, "merge": _Merge, "roundabout": _Roundabout, "intersection": _Intersection}


# highway-env's intersection sets IDMVehicle.DISTANCE_WANTED and comfort accelerations on the class
# itself at every reset, changing every other scene built later in the same process. Each layout
# gets its own subclass, so those writes stay within the layout that makes them.
class _HighwayIDM(IDMVehicle):
    pass


class _MergeIDM(IDMVehicle):
    pass


class _RoundaboutIDM(IDMVehicle):
    pass


class _IntersectionIDM(IDMVehicle):
    pass


OTHER_VEHICLE_CLASSES = {"highway": _HighwayIDM, "merge": _MergeIDM, "roundabout": _RoundaboutIDM,
                         "intersection": _IntersectionIDM}
# Where the ego is asked to go, per layout (a road-network node; None = straight on).
DESTINATIONS = {"highway": None, "merge": None, "roundabout": "nxs", "intersection": "o1"}
MAX_STEERING_RAD = np.pi / 4  # highway-env's ContinuousAction steering range


def make_highway_env(params: HighwayParams, sim_hz: float, duration_s: float):
    """The upstream env for a layout, configured for continuous ego control at `sim_hz`."""
    config = {
        "action": {"type": "ContinuousAction"},
        "observation": {"type": "Kinematics"},
        "simulation_frequency": int(sim_hz),
        "policy_frequency": int(sim_hz),
        "duration": duration_s,
        "offroad_terminal": False,
        "other_vehicles_type": f"{__name__}.{OTHER_VEHICLE_CLASSES[params.layout].__name__}",
    }
    config.update(params.config)
    # Passed to the constructor: highway-env resets once inside __init__, with whatever config it has.
    return ENV_CLASSES[params.layout](config=config)


class HighwayBackend(SimulatorBackend):
    def __init__(self, spec: ScenarioSpec):
        self.params = HighwayParams.from_spec(spec)
        self.spec = spec
        self.sim_dt_s = 1.0 / spec.sim_hz
        self.ego_wheelbase_m = Vehicle.LENGTH  # yaw rate = v sin(beta) / (L/2), tan(beta) = tan(delta) / 2
        self._env = make_highway_env(self.params, spec.sim_hz, spec.duration_s)
        self._static_map: StaticMap | None = None
        self._route: Route | None = None
        self._time_s = 0.0
        self._next_spawn_s = 0.0
        self._next_id = 1
        self._traffic = True
        self._seed = 0
        self._event_car = None

    @property
    def highway_env(self):
        """The upstream env (its `road` is what we tick)."""
        return self._env

    def reset(self, seed: int) -> None:
        try:
            self._env.reset(seed=int(seed))
        except Exception as err:  # upstream failures become episode failures
            raise SimulatorError(f"highway-env reset failed: {err!r}") from err
        # The road and network as upstream built them, their all-pairs and all-lanes searches pre-filtered
        # (`envs.highway.pruned_road`: the same answers, for less work).
        install_pruned_road(self._env.unwrapped)
        self._ego = self._env.unwrapped.vehicle
        self._ego.action = {"acceleration": 0.0, "steering": 0.0}
        self._seed = int(seed)
        self._event_car = None
        if self._traffic and self.params.event is not None:
            # Replayed (non-reactive) episodes get the event from the log, as every other agent.
            self._event_car = stage_event(self._env.road, self._ego, self.params.event.draw(self._seed),
                                          lambda: self._time_s, self.sim_dt_s)
        if not self._traffic:
            # Built as usual (the same seed draws the same ego start), then emptied: an IDM car would
            # brake for the ego, and an obstacle would crash it (highway-env then stops the car).
            road = self._env.road
            road.vehicles = [self._ego]
            road.objects = [o for o in road.objects if isinstance(o, Landmark)]
        self._next_id = 1
        for obj in list(self._env.road.vehicles) + list(self._env.road.objects):
            self._assign_id(obj)
        network = self._env.road.network
        self._static_map = static_map_of(network, self.params.speed_limit_mps)
        destination = self.params.config.get("destination", DESTINATIONS[self.params.layout])
        lanes = route_lanes(network, self._ego.lane_index, destination)
        self._route = build_route(network, lanes, to_world(self._ego.position), self.params.route_ahead_m)
        self._time_s = 0.0
        self._next_spawn_s = self.params.spawn_period_s

    def set_traffic_enabled(self, enabled: bool) -> None:
        """Off: no other vehicle or obstacle after the next `reset`; the intersection spawns none."""
        self._traffic = bool(enabled)

    def _assign_id(self, obj) -> int:
        # An attribute on the object: python id() values are reused once vehicles are removed.
        if not hasattr(obj, "_sparsead_id"):
            obj._sparsead_id = self._next_id
            self._next_id += 1
        return obj._sparsead_id

    def set_ego_control(self, acceleration_mps2: float, steering_rad: float) -> None:
        # Our y axis is highway-env's -y: a left (positive) steer is a negative one there.
        steering = float(np.clip(steering_rad, -MAX_STEERING_RAD, MAX_STEERING_RAD))
        self._ego.action = {"acceleration": float(acceleration_mps2), "steering": -steering}

    def tick(self) -> None:
        road = self._env.road
        try:
            road.act()
            # Vehicle.act(None) keeps the last action, so the ego keeps our control through road.act().
            road.step(self.sim_dt_s)
            self._time_s += self.sim_dt_s
            # Only the intersection spawns during an episode (the other layouts populate at reset).
            if self._traffic and self.params.layout == "intersection" and self._time_s + 1e-9 >= self._next_spawn_s:
                self._env._clear_vehicles()
                self._env._spawn_vehicle(spawn_probability=self._env.config["spawn_probability"])
                self._next_spawn_s += self.params.spawn_period_s
        except Exception as err:
            raise SimulatorError(f"highway-env tick failed: {err!r}") from err

    def ego_state(self) -> EgoState:
        ego = self._ego
        x, y = to_world(ego.position)
        steering = ego.action.get("steering", 0.0)
        beta = np.arctan(0.5 * np.tan(steering))
        yaw_rate_raw = ego.speed * np.sin(beta) / (ego.LENGTH / 2.0)
        return EgoState(
            x_m=float(x), y_m=float(y), yaw_rad=float(wrap_angle(-ego.heading)), speed_mps=float(ego.speed),
            acceleration_mps2=float(ego.action.get("acceleration", 0.0)), yaw_rate_radps=float(-yaw_rate_raw),
            length_m=float(ego.LENGTH), width_m=float(ego.WIDTH),
        )

    def agents(self) -> AgentsSnapshot:
        road = self._env.road
        others = [v for v in road.vehicles if v is not self._ego]
        others += [o for o in road.objects if not isinstance(o, Landmark)]
        if not others:
            return AgentsSnapshot.empty()
        ids = np.array([self._assign_id(o) for o in others], dtype=np.int64)
        classes = np.array([AgentClass.VEHICLE if isinstance(o, Vehicle) else AgentClass.STATIC for o in others],
                           dtype=np.int64)
        raw_xy = np.array([o.position for o in others], dtype=np.float64)
        heading = np.array([o.heading for o in others], dtype=np.float64)
        speed = np.array([getattr(o, "speed", 0.0) for o in others], dtype=np.float64)
        boxes = np.empty((len(others), 5))
        boxes[:, :2] = to_world(raw_xy)
        boxes[:, 2] = wrap_angle(-heading)
        boxes[:, 3] = [o.LENGTH for o in others]
        boxes[:, 4] = [o.WIDTH for o in others]
        velocities = speed[:, None] * np.stack([np.cos(boxes[:, 2]), np.sin(boxes[:, 2])], axis=-1)
        return AgentsSnapshot(ids=ids, classes=classes, boxes=boxes, velocities_xy_mps=velocities)

    def static_map(self) -> StaticMap:
        return self._static_map

    def scenario_parameters(self) -> dict:
        """The scripted event's drawn parameters and, where it was staged, the gap and the ego's speed at
        its onset (None before the onset, and in replayed episodes, where the log plays it)."""
        if self.params.event is None:
            return {}
        if self._event_car is not None:
            return self._event_car.outcome()
        return {**self.params.event.draw(self._seed), **dict.fromkeys(ONSET_FIELDS)}

    def route(self) -> Route:
        return self._route

    def simulator_collision(self) -> bool:
        return bool(self._ego.crashed)

    def close(self) -> None:
        self._env.close()
