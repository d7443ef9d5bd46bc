"""The `[params]` table of a highway-env scenario, checked field by field.

Numeric fields lie in the ranges of `scenarios.spec.FIELD_RANGES["highway-env"]` (units there).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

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
_KNOWN = ("layout", "config", "spawn_period_s", "speed_limit_mps", "route_ahead_m", "event")

# A scripted safety-critical event (`envs.highway.events`): its kind and, per kind, the [low, high]
# ranges each seed draws its parameters from (units in FIELD_RANGES["highway-env"]).
EVENT_RANGES = {
    "lead_brake": ("onset_s", "gap_m", "deceleration_mps2"),  # the car ahead brakes to a stop
    "cut_in": ("onset_s", "gap_m", "relative_speed_mps"),  # a slower car from the next lane cuts in
    # the car ahead brakes to a crawl and speeds up again, over and over: a stop-and-go wave
    "stop_and_go": ("onset_s", "gap_m", "deceleration_mps2", "low_speed_mps", "acceleration_mps2"),
    "stopped_car": ("gap_m", "ego_speed_mps"),  # a car stands in the ego's lane ahead from the start
}
EVENT_SEED_STREAM = 0x5CE7E  # the event's draws come from rng([seed, this]): highway-env's stay untouched


@dataclass(frozen=True)
class CriticalEvent:
    """What a seed may draw: {parameter: (low, high)}, e.g. {"gap_m": (5.0, 15.0)}."""

    kind: str  # one of EVENT_RANGES
    ranges: tuple[tuple[str, tuple[float, float]], ...]

    def draw(self, seed: int) -> dict[str, float | str]:
        """This seed's parameters: each uniform in its range; a cut-in also draws its side."""
        rng = np.random.default_rng([int(seed), EVENT_SEED_STREAM])
        out: dict[str, float | str] = {"kind": self.kind}
        for name, (low, high) in self.ranges:
            out[name] = float(rng.uniform(low, high))
        if self.kind == "cut_in":
            out["side"] = "left" if rng.random() < 0.5 else "right"
        return out


@dataclass(frozen=True)
class HighwayParams:
    layout: str  # which highway-env scene: one of LAYOUTS
    config: dict[str, Any] = field(default_factory=dict)  # overrides of the highway-env config
    spawn_period_s: float = 1.0  # intersection: how often new traffic may spawn (upstream: each env step)
    speed_limit_mps: float | None = None  # replaces every lane's limit (upstream merge lanes keep the
    # default 20 m/s while its traffic is set to drive 30 m/s)
    route_ahead_m: float | None = None  # cut the route this far ahead of the ego's start (highway-v0's road is 10 km)
    event: CriticalEvent | None = None  # a scripted safety-critical event (layout "highway" only)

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
        event = None if p.get("event") is None else _event(p["event"], layout, config, src)
        return HighwayParams(layout=layout, config=config, spawn_period_s=1.0 if period is None else period,
                             speed_limit_mps=number("speed_limit_mps"), route_ahead_m=number("route_ahead_m"),
                             event=event)


def _event(table: Any, layout: str, config: dict[str, Any], src: str) -> CriticalEvent:
    if not isinstance(table, dict):
        raise ScenarioError(src, "params.event", f"must be a table, got {table!r}")
    if layout != "highway":
        raise ScenarioError(src, "params.event", f"is only for layout 'highway', got layout {layout!r}")
    if config.get("lanes_count", HIGHWAY_ENV_DEFAULT_LANES_COUNT) < 2:
        raise ScenarioError(src, "params.event", "needs lanes_count >= 2 (a cut-in needs a next lane, and the "
                                                 "traffic a lane to pass in)")
    kind = checked_string(table.get("kind"), src, "params.event.kind", tuple(EVENT_RANGES))
    names = EVENT_RANGES[kind]
    for key in table:
        if key != "kind" and key not in names:
            raise ScenarioError(src, f"params.event.{toml_key(key)}", f"unknown field for kind {kind!r} "
                                f"(known: {['kind', *names]})")
    ranges = []
    for name in names:
        field_name = f"params.event.{name}"
        value = table.get(name)
        if not isinstance(value, list) or len(value) != 2:
            raise ScenarioError(src, field_name, f"must be a [low, high] pair, got {value!r}")
        low, high = (checked_number(v, src, SECTION, f"{field_name}[{i}]") for i, v in enumerate(value))
        if low > high:
            raise ScenarioError(src, field_name, f"low must not exceed high, got [{low:g}, {high:g}]")
        ranges.append((name, (low, high)))
    return CriticalEvent(kind, tuple(ranges))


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
