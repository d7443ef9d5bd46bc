"""Scenario spec -> simulator backend. One explicit branch per simulator."""

from __future__ import annotations

from envs.backend import SimulatorBackend
from scenarios.spec import ScenarioSpec


def validate_params(spec: ScenarioSpec) -> None:
    """Check the simulator-specific `params` table; raises `ScenarioError` naming the field."""
    if spec.simulator == "highway-env":
        from envs.highway.params import HighwayParams

        HighwayParams.from_spec(spec)
    elif spec.simulator == "sumo":
        from envs.sumo.params import SumoParams

        SumoParams.from_spec(spec)


def make_backend(spec: ScenarioSpec) -> SimulatorBackend:
    if spec.simulator == "highway-env":
        from envs.highway.backend import HighwayBackend

        return HighwayBackend(spec)
    if spec.simulator == "sumo":
        from envs.sumo.backend import SumoBackend

        return SumoBackend(spec)
    raise ValueError(f"unknown simulator {spec.simulator!r}")
