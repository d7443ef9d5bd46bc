"""Scenario spec -> simulator backend, one explicit branch per simulator, and what each simulator can do.

The runner and the data collection ask for a capability (`capabilities(simulator)`), never for a
simulator's name.
"""

from __future__ import annotations

from dataclasses import dataclass

from envs.backend import SimulatorBackend
from scenarios.spec import SIMULATORS, ScenarioSpec


@dataclass(frozen=True)
class SimulatorCapabilities:
    expert_is_autopilot: bool  # the expert is the simulator's own driver: it plans nothing we can read and
    # cannot see replayed agents (no non-reactive expert run; DART / DAgger labels need our planner)
    replayable_traffic: bool  # traffic switches off so logged agents can be replayed (non-reactive mode)
    traffic_lights: bool  # the maps can have signals


CAPABILITIES: dict[str, SimulatorCapabilities] = {
    "highway-env": SimulatorCapabilities(expert_is_autopilot=False, replayable_traffic=True, traffic_lights=False),
    "sumo": SimulatorCapabilities(expert_is_autopilot=True, replayable_traffic=True, traffic_lights=True),
}
assert set(CAPABILITIES) == set(SIMULATORS), "every simulator declares its capabilities"


def capabilities(simulator: str) -> SimulatorCapabilities:
    if simulator not in CAPABILITIES:
        raise ValueError(f"unknown simulator {simulator!r}; known: {', '.join(CAPABILITIES)}")
    return CAPABILITIES[simulator]


@dataclass(frozen=True)
class EgoVehicleModel:
    """The kinematic bicycle a backend simulates the ego with (`envs.sumo.kinematics.bicycle_step`;
    highway-env's `Vehicle.step` is its slipping form with the car's length as the wheelbase)."""

    wheelbase_m: float
    max_speed_mps: float
    centre_slips: bool = True


def ego_vehicle_model(spec: ScenarioSpec) -> EgoVehicleModel:
    """The ego's vehicle model of a scenario, without starting its simulator."""
    if spec.simulator == "highway-env":
        from highway_env.vehicle.kinematics import Vehicle

        return EgoVehicleModel(float(Vehicle.LENGTH), float(Vehicle.MAX_SPEED))
    if spec.simulator == "sumo":
        from envs.sumo.backend import SumoBackend
        from scenarios.sumo_params import SumoParams

        params = SumoParams.from_spec(spec)
        return EgoVehicleModel(params.ego_wheelbase_m, params.ego_max_speed_mps, SumoBackend.ego_centre_slips)
    raise ValueError(f"unknown simulator {spec.simulator!r}")


def make_backend(spec: ScenarioSpec) -> SimulatorBackend:
    if spec.simulator == "highway-env":
        from envs.highway.backend import HighwayBackend

        return HighwayBackend(spec)
    if spec.simulator == "sumo":
        from envs.sumo.backend import SumoBackend

        return SumoBackend(spec)
    raise ValueError(f"unknown simulator {spec.simulator!r}")
