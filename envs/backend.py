"""The interface a simulator backend implements; the env, controller and metrics sit on top.

A backend owns one simulation. It advances in fixed ticks of `sim_dt_s`, takes the ego's
low-level control (acceleration, front-wheel steering) and reports ground truth in the world
frame of `envs.scene`. Everything else (perception range, history, observation arrays,
trajectory tracking, collision checks, metrics) is backend-independent.
"""

from __future__ import annotations

import abc

from envs.scene import AgentsSnapshot, EgoState, Route, StaticMap, TrafficLight


class SimulatorError(RuntimeError):
    """The simulator itself failed (crashed, lost its connection, produced nonsense)."""


class SimulatorBackend(abc.ABC):
    """One simulation of one scenario; `reset(seed)` builds a new episode."""

    sim_dt_s: float  # seconds per tick
    ego_wheelbase_m: float  # of the kinematic bicycle the ego is simulated with
    ego_centre_slips: bool = True  # its form: does the box centre slip off the heading (`envs.sumo.kinematics`)

    @abc.abstractmethod
    def reset(self, seed: int) -> None:
        """Build the scene for `seed`: the same seed gives the same initial state and traffic."""

    @abc.abstractmethod
    def set_ego_control(self, acceleration_mps2: float, steering_rad: float) -> None:
        """Low-level control applied from the next tick on."""

    @abc.abstractmethod
    def tick(self) -> None:
        """Advance the simulation by `sim_dt_s`."""

    @abc.abstractmethod
    def ego_state(self) -> EgoState: ...

    @abc.abstractmethod
    def agents(self) -> AgentsSnapshot:
        """All other road users, unfiltered, with ids stable over the episode."""

    @abc.abstractmethod
    def static_map(self) -> StaticMap:
        """The episode's map (built once per reset)."""

    @abc.abstractmethod
    def route(self) -> Route:
        """The ego's route for this episode (fixed at reset)."""

    def set_traffic_enabled(self, enabled: bool) -> None:
        """Whether the simulator has road users besides the ego; applies from the next `reset` on.

        Disabled (non-reactive mode, `envs.replay`): `reset` builds the same episode (map, route,
        ego start, signals) with no other road user, and none is ever added later. Backends without
        the switch keep their traffic and only accept `True`.
        """
        if not enabled:
            raise NotImplementedError(f"{type(self).__name__} cannot switch its traffic off")

    def traffic_lights(self) -> dict[str, TrafficLight]:
        """Signal state per centerline `element_id`; empty where the map has no lights."""
        return {}

    def simulator_collision(self) -> bool:
        """The simulator's own collision flag for the ego (recorded beside ours)."""
        return False

    def ego_ran_red_light(self) -> bool:
        """True on the tick the ego crosses a stop line whose signal is red."""
        return False

    def scenario_parameters(self) -> dict:
        """What this episode's seed drew for the scenario (a scripted event's gap, deceleration, ...) and
        what was measured of it, JSON-serialisable; empty for scenarios without such parameters."""
        return {}

    def close(self) -> None:  # noqa: B027 (a default: a backend holding nothing has nothing to release)
        """Release the simulation."""


class AutopilotBackend(SimulatorBackend):
    """A backend whose own driver model can drive the ego (used by the expert on SUMO)."""

    @abc.abstractmethod
    def set_ego_autopilot(self, enabled: bool) -> None:
        """While enabled, the simulator drives the ego along its route; `set_ego_control` is ignored."""
