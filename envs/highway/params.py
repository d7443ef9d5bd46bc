"""The `[params]` table of a highway-env scenario, checked field by field."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from scenarios.spec import ScenarioError, ScenarioSpec

LAYOUTS = ("highway", "merge", "roundabout", "intersection")

# highway-env config keys a scenario may set, per layout, with their expected types.
_NUMBER = (int, float)
ALLOWED_CONFIG: dict[str, dict[str, tuple[type, ...]]] = {
    "highway": {"lanes_count": (int,), "vehicles_count": (int,), "vehicles_density": _NUMBER,
                "initial_lane_id": (int,), "ego_spacing": _NUMBER},
    "merge": {},
    "roundabout": {},
    "intersection": {"initial_vehicle_count": (int,), "spawn_probability": _NUMBER, "destination": (str,)},
}


@dataclass(frozen=True)
class HighwayParams:
    layout: str  # which highway-env scene: one of LAYOUTS
    config: dict[str, Any] = field(default_factory=dict)  # overrides of the highway-env config
    spawn_period_s: float = 1.0  # intersection: how often new traffic may spawn (upstream: each env step)
    speed_limit_mps: float | None = None  # replaces every lane's limit (upstream merge lanes keep the
    # default 20 m/s while its traffic is set to drive 30 m/s)
    route_ahead_m: float | None = None  # cut the route this far ahead of the ego's start (highway-v0's road is 10 km)

    @staticmethod
    def from_spec(spec: ScenarioSpec) -> "HighwayParams":
        p = dict(spec.params)
        known = {"layout", "config", "spawn_period_s", "speed_limit_mps", "route_ahead_m"}
        for key in p:
            if key not in known:
                raise ScenarioError(spec.source, f"params.{key}", f"unknown field (known: {sorted(known)})")
        layout = p.get("layout")
        if layout not in LAYOUTS:
            raise ScenarioError(spec.source, "params.layout", f"must be one of {LAYOUTS}, got {layout!r}")
        config = p.get("config", {})
        if not isinstance(config, dict):
            raise ScenarioError(spec.source, "params.config", "must be a table")
        allowed = ALLOWED_CONFIG[layout]
        for key, value in config.items():
            if key not in allowed:
                raise ScenarioError(spec.source, f"params.config.{key}",
                                    f"not settable for layout {layout!r} (settable: {sorted(allowed)})")
            types = allowed[key]
            if isinstance(value, bool) or not isinstance(value, types):
                raise ScenarioError(spec.source, f"params.config.{key}",
                                    f"must be {' or '.join(t.__name__ for t in types)}, got {value!r}")
            if isinstance(value, (int, float)) and value < 0:
                raise ScenarioError(spec.source, f"params.config.{key}", f"must be >= 0, got {value!r}")
        period = p.get("spawn_period_s", 1.0)
        if isinstance(period, bool) or not isinstance(period, _NUMBER) or period <= 0:
            raise ScenarioError(spec.source, "params.spawn_period_s", f"must be a positive number, got {period!r}")
        limit = p.get("speed_limit_mps")
        if limit is not None and (isinstance(limit, bool) or not isinstance(limit, _NUMBER) or limit <= 0):
            raise ScenarioError(spec.source, "params.speed_limit_mps", f"must be a positive number, got {limit!r}")
        ahead = p.get("route_ahead_m")
        if ahead is not None and (isinstance(ahead, bool) or not isinstance(ahead, _NUMBER) or ahead <= 0):
            raise ScenarioError(spec.source, "params.route_ahead_m", f"must be a positive number, got {ahead!r}")
        return HighwayParams(layout=layout, config=dict(config), spawn_period_s=float(period),
                             speed_limit_mps=None if limit is None else float(limit),
                             route_ahead_m=None if ahead is None else float(ahead))
