"""Agents trained elsewhere on our Gymnasium env (stable-baselines3, CleanRL, ...) as harness policies.

`GymAgentPolicy(agent)` wraps any callable `observation -> action` of `envs.env.ClosedLoopEnv`:
- `action_mode="trajectory"`: the action is the env's plan action, 6 ego-frame waypoints (12 numbers
  or (6, 2)), executed as it is;
- `action_mode="control"`: the action is (acceleration m/s^2, steering rad) as `action_mode="control"`
  takes it. The harness drives plans, so the control is held over the 3 s horizon and integrated
  with the ego's own model (the backend's kinematic bicycle, `envs.sumo.kinematics`, at the
  controller's 0.1 s) into the 6 waypoints the trajectory controller then tracks. Over the first
  planning period that is the path the control-mode env would drive, up to the controller's
  tracking error and actuator lag.

With an import-path factory the agent runs under `sparsead run` like any policy, e.g. for an SB3 model:

    def make(path: str = "ppo_highway.zip"):
        model = PPO.load(path)
        return GymAgentPolicy(lambda obs: model.predict(obs, deterministic=True)[0], name="ppo")

    sparsead run --suite smoke --policy my_agent:make
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from envs.controller import ControllerConfig
from envs.sumo.kinematics import BicycleState, bicycle_step
from envs.trajectory import PLAN_DT_S, PLAN_STEPS, InvalidActionError, PlannedTrajectory, real_array

ACTION_MODES = ("trajectory", "control")
INTEGRATION_DT_S = 0.1  # the simulators' tick
MAX_SPEED_MPS = 50.0  # no cap in practice: the plan check refuses more than 150 m in 3 s anyway
_C = ControllerConfig()
# the control-mode env's action bounds (its action space): refused beyond, as the env refuses them
CONTROL_LOW = (-_C.max_deceleration_mps2, -_C.max_steering_rad)  # acceleration m/s^2, steering rad
CONTROL_HIGH = (_C.max_acceleration_mps2, _C.max_steering_rad)


def control_to_waypoints(speed_mps: float, acceleration_mps2: float, steering_rad: float,
                         wheelbase_m: float, centre_slips: bool = True) -> np.ndarray:
    """(6, 2) ego-frame waypoints at 0.5 s of the ego holding (acceleration, steering) from its speed."""
    state = BicycleState(0.0, 0.0, 0.0, max(speed_mps, 0.0), 0.0, 0.0)
    per_waypoint = round(PLAN_DT_S / INTEGRATION_DT_S)
    out = np.zeros((PLAN_STEPS, 2))
    for k in range(PLAN_STEPS):
        for _ in range(per_waypoint):
            state = bicycle_step(state, acceleration_mps2, steering_rad, INTEGRATION_DT_S, wheelbase_m, MAX_SPEED_MPS,
                                 centre_slips)
        out[k] = (state.x_m, state.y_m)
    return out


class GymAgentPolicy:
    """A callable `observation -> action` of our Gymnasium env as a harness policy (see the module)."""

    privileged = False

    def __init__(self, agent: Callable[[dict[str, np.ndarray]], Any], action_mode: str = "trajectory",
                 name: str = "gym-agent", wheelbase_m: float = 5.0, reset_fn: Callable[[int | None], None] | None = None,
                 centre_slips: bool = True):
        """`wheelbase_m`, `centre_slips` (control actions only): the ego's bicycle, highway-env's 5.0 m (its
        length) with a slipping centre, SUMO's 2.8 m without (`envs.factory.ego_vehicle_model` gives both).
        `reset_fn(seed)` is called at each episode's start (e.g. to clear a recurrent state)."""
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        if not callable(agent):
            raise TypeError(f"agent must be callable observation -> action, got {type(agent).__name__}")
        self.agent, self.action_mode, self.name = agent, action_mode, name
        self.wheelbase_m, self.reset_fn, self.centre_slips = wheelbase_m, reset_fn, centre_slips

    def reset(self, seed: int | None) -> None:
        if self.reset_fn is not None:
            self.reset_fn(seed)

    def act(self, observation: dict[str, np.ndarray]) -> PlannedTrajectory:
        action = real_array(self.agent(observation), f"{self.name}'s action")
        if self.action_mode == "trajectory":
            if action.size != PLAN_STEPS * 2:
                raise InvalidActionError(f"{self.name}: a trajectory action has {PLAN_STEPS * 2} numbers "
                                         f"(6 waypoints x, y), got shape {action.shape}")
            try:
                return PlannedTrajectory(action.reshape(PLAN_STEPS, 2))
            except InvalidActionError as err:  # NaN, too far: say whose action it was
                raise InvalidActionError(f"{self.name}'s action: {err}") from None
        if action.shape != (2,) or not np.isfinite(action).all():
            raise InvalidActionError(f"{self.name}: a control action is 2 finite numbers (acceleration m/s^2, "
                                     f"steering rad), got {action.tolist() if action.size <= 4 else action.shape}")
        low, high = CONTROL_LOW, CONTROL_HIGH
        if not (low[0] <= action[0] <= high[0] and low[1] <= action[1] <= high[1]):
            raise InvalidActionError(f"{self.name}: control action {action.tolist()} outside [{list(low)}, {list(high)}] "
                                     "(acceleration m/s^2, steering rad)")
        speed = float(observation["ego_status"][0])
        return PlannedTrajectory(control_to_waypoints(speed, float(action[0]), float(action[1]), self.wheelbase_m,
                                                      self.centre_slips))
