"""The `[params]` table of a highway-env scenario, checked field by field.

Numeric fields lie in the ranges of `scenarios.spec.FIELD_RANGES["highway-env"]` (units there).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from scenarios.spec import ScenarioError, ScenarioSpec, checked_number, checked_string, toml_key

LAYOUTS = ("highway", "merge", "roundabout", "intersection")
SECTION = "highway-env"  # of FIELD_RANGES
INTERSECTION_DESTINATIONS = ("o0", "o1", "o2", "o3")  # highway-env's intersection exits
HIGHWAY_ENV_DEFAULT_LANES_COUNT = 4  # highway-v0's default_config()["lanes_count"]

# highway-env config keys a scenario may set, per layout: numeric ones take their range from
# FIELD_RANGES, the others are strings from a fixed set.
ALLOWED_CONFIG: dict[str, dict[str, tuple[str, ...] | None]] = {
    "highway": {"lanes_count": None, "vehicles_count": None, "vehicles_density": None, "initial_lane_id": None,
                "ego_spacing": None},
    "merge": {},
    "roundabout": {},
    "intersection": {"initial_vehicle_count": None, "spawn_probability": None,
                     "destination": INTERSECTION_DESTINATIONS},
}
_KNOWN = ("layout", "config", "spawn_period_s", "speed_limit_mps", "route_ahead_m")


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
        src, p = spec.source, dict(spec.params)
        for key in p:
            if key not in _KNOWN:
                raise ScenarioError(src, f"params.{toml_key(key)}", f"unknown field (known: {sorted(_KNOWN)})")
        if spec.sim_hz != int(spec.sim_hz):  # highway-env's simulation_frequency is an integer
            raise ScenarioError(src, "scenario.sim_hz", f"must be a whole number of Hz for highway-env, got {spec.sim_hz}")
        layout = checked_string(p.get("layout"), src, "params.layout", LAYOUTS)
        config = _config(p.get("config", {}), layout, src)
        def number(key):
            return None if p.get(key) is None else checked_number(p[key], src, SECTION, f"params.{key}")
        period = number("spawn_period_s")
        return HighwayParams(layout=layout, config=config, spawn_period_s=1.0 if period is None else period,
                             speed_limit_mps=number("speed_limit_mps"), route_ahead_m=number("route_ahead_m"))


def _config(config: Any, layout: str, src: str) -> dict[str, Any]:
    if not isinstance(config, dict):
        raise ScenarioError(src, "params.config", f"must be a table, got {config!r}")
    allowed = ALLOWED_CONFIG[layout]
    out: dict[str, Any] = {}
    for key, value in config.items():
        name = f"params.config.{toml_key(key)}"
        if key not in allowed:
            raise ScenarioError(src, name, f"not settable for layout {layout!r} (settable: {sorted(allowed)})")
        choices = allowed[key]
        out[key] = checked_string(value, src, name, choices) if choices else checked_number(value, src, SECTION, name)
    lanes = out.get("lanes_count", HIGHWAY_ENV_DEFAULT_LANES_COUNT)
    if out.get("initial_lane_id", 0) >= lanes:
        raise ScenarioError(src, "params.config.initial_lane_id",
                            f"must be below lanes_count ({lanes}), got {out['initial_lane_id']}")
    return out
