"""The `[params]` table of a SUMO scenario, validated into frozen dataclasses.

Example (see scenarios/sumo/*.toml):

    [params]
    network = "highway_merge"              # folder under scenarios/sumo/networks/
    ego_route = ["ramp", "merge", "main_out"]
    ego_depart_lane = 0
    ego_depart_pos_m = 150.0
    ego_depart_speed_mps = 18.0
    warmup_s = 30.0
    max_vehicles = 150

    [[params.flows]]
    route = ["main_in", "merge", "main_out"]
    vehicles_per_hour = 2400.0

    [[params.flows]]                       # or: from_edge / to_edge, routed by SUMO
    from_edge = "ramp"
    to_edge = "main_out"
    vehicles_per_hour = 400.0

or, instead of (or beside) flows, seeded random trips between fringe edges:

    [params.random_trips]
    period_s = 1.0
    fringe_factor = 5.0

Flows depart as a Poisson process (`period="exp(rate)"`) drawn from SUMO's `--seed`, random trips
come from `randomTrips.py --seed`; the episode seed drives both, so the same seed gives the same
traffic.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scenarios.spec import ScenarioError, ScenarioSpec

NETWORKS_DIR = Path(__file__).resolve().parents[2] / "scenarios" / "sumo" / "networks"

VEHICLE_CLASSES = ("passenger", "truck", "bus", "delivery", "motorcycle", "bicycle")
DEPART_LANE_WORDS = ("best", "random", "free", "allowed", "first")
DEPART_SPEED_WORDS = ("max", "desired", "random", "speedLimit", "avg", "last")


def available_networks() -> list[str]:
    if not NETWORKS_DIR.is_dir():
        return []
    return sorted(p.name for p in NETWORKS_DIR.iterdir() if p.is_dir() and not p.name.startswith("."))


@dataclass(frozen=True)
class FlowParams:
    """One stream of vehicles: Poisson departures at `vehicles_per_hour` on a route."""

    vehicles_per_hour: float
    route: tuple[str, ...] = ()  # explicit edge list, or ...
    from_edge: str = ""  # ... origin and destination, routed by SUMO at departure
    to_edge: str = ""
    vehicle_class: str = "passenger"  # one of VEHICLE_CLASSES (SUMO's default size per class)
    depart_lane: str | int = "best"  # lane index or one of DEPART_LANE_WORDS
    depart_speed: str | float = "max"  # m/s or one of DEPART_SPEED_WORDS
    begin_s: float = 0.0
    end_s: float = 36000.0


@dataclass(frozen=True)
class RandomTripsParams:
    """`randomTrips.py` demand between (mostly fringe) edges, routed by duarouter."""

    period_s: float  # mean seconds between two departures in the whole network
    fringe_factor: float = 5.0  # how much more likely trips start/end at the fringe
    min_distance_m: float = 100.0  # straight-line distance between origin and destination
    end_s: float = 0.0  # last departure; 0 = warmup_s + the scenario's duration_s


@dataclass(frozen=True)
class SumoParams:
    network: str  # name of a folder under scenarios/sumo/networks/
    ego_route: tuple[str, ...]  # edge ids, connected, first edge is where the ego departs
    ego_depart_lane: int = 0  # lane index on the first edge (0 = rightmost)
    ego_depart_pos_m: float = 0.0  # of the ego's front bumper along the first edge
    ego_depart_speed_mps: float = 0.0
    ego_length_m: float = 5.0
    ego_width_m: float = 1.8
    ego_wheelbase_m: float = 2.8
    ego_max_speed_mps: float = 40.0  # the kinematic ego's speed is clipped to [0, this]
    warmup_s: float = 30.0  # traffic simulated before the ego is inserted (the episode starts after)
    ego_insert_timeout_s: float = 30.0  # give up (SimulatorError) if the ego cannot be inserted in this time
    max_vehicles: int = 400  # cap on vehicles in the network (SUMO --max-num-vehicles, ego included)
    time_to_teleport_s: float = -1.0  # SUMO --time-to-teleport; negative: jammed vehicles never teleport
    speed_dev: float = 0.1  # spread of the traffic's desired speed around the limit (SUMO speedDev)
    randomize_signal_offsets: bool = True  # start each traffic light at a seeded random point of its cycle
    flows: tuple[FlowParams, ...] = ()
    random_trips: RandomTripsParams | None = None

    @staticmethod
    def from_spec(spec: ScenarioSpec) -> "SumoParams":
        return _parse(spec.params, spec.source)

    @property
    def network_dir(self) -> Path:
        return NETWORKS_DIR / self.network


# ----------------------------------------------------------------------------------------- parsing


class _Checker:
    def __init__(self, source: str):
        self.source = source

    def fail(self, field_name: str, problem: str) -> None:
        raise ScenarioError(self.source, field_name, problem)

    def number(self, value: Any, name: str, *, minimum: float | None = None, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(name, f"must be a number, got {value!r}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            self.fail(name, f"must be finite, got {value!r}")
        if positive and value <= 0:
            self.fail(name, f"must be > 0, got {value!r}")
        if minimum is not None and value < minimum:
            self.fail(name, f"must be >= {minimum}, got {value!r}")
        return value

    def integer(self, value: Any, name: str, *, minimum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(name, f"must be an integer, got {value!r}")
        if minimum is not None and value < minimum:
            self.fail(name, f"must be >= {minimum}, got {value!r}")
        return int(value)

    def boolean(self, value: Any, name: str) -> bool:
        if not isinstance(value, bool):
            self.fail(name, f"must be true or false, got {value!r}")
        return value

    def string(self, value: Any, name: str, *, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(value, str) or not value:
            self.fail(name, f"must be a non-empty string, got {value!r}")
        if choices is not None and value not in choices:
            self.fail(name, f"must be one of {list(choices)}, got {value!r}")
        return value

    def edges(self, value: Any, name: str) -> tuple[str, ...]:
        if not isinstance(value, list) or not value:
            self.fail(name, f"must be a non-empty list of edge ids, got {value!r}")
        for i, edge in enumerate(value):
            if not isinstance(edge, str) or not edge or edge.startswith(":"):
                self.fail(f"{name}[{i}]", f"must be a normal edge id (a non-empty string not starting with ':'), got {edge!r}")
        return tuple(value)

    def table(self, value: Any, name: str, cls: type, required: tuple[str, ...], convert: dict) -> dict:
        if not isinstance(value, dict):
            self.fail(name, f"must be a table, got {value!r}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(value) - known)
        if unknown:
            self.fail(f"{name}.{unknown[0]}" if name else unknown[0], f"unknown field (known: {sorted(known)})")
        for field_name in required:
            if field_name not in value:
                self.fail(f"{name}.{field_name}", "is required")
        return {k: convert[k](v, f"{name}.{k}") for k, v in value.items()}


def _parse(params: dict[str, Any], source: str) -> SumoParams:
    c = _Checker(source)
    p = "params"

    def depart_lane(v: Any, name: str) -> str | int:
        if isinstance(v, str):
            return c.string(v, name, choices=DEPART_LANE_WORDS)
        return c.integer(v, name, minimum=0)

    def depart_speed(v: Any, name: str) -> str | float:
        if isinstance(v, str):
            return c.string(v, name, choices=DEPART_SPEED_WORDS)
        return c.number(v, name, minimum=0.0)

    flow_convert = {
        "vehicles_per_hour": lambda v, n: c.number(v, n, positive=True),
        "route": c.edges,
        "from_edge": lambda v, n: c.edges([v], n)[0] if isinstance(v, str) else c.fail(n, f"must be an edge id, got {v!r}"),
        "to_edge": lambda v, n: c.edges([v], n)[0] if isinstance(v, str) else c.fail(n, f"must be an edge id, got {v!r}"),
        "vehicle_class": lambda v, n: c.string(v, n, choices=VEHICLE_CLASSES),
        "depart_lane": depart_lane,
        "depart_speed": depart_speed,
        "begin_s": lambda v, n: c.number(v, n, minimum=0.0),
        "end_s": lambda v, n: c.number(v, n, positive=True),
    }
    trips_convert = {
        "period_s": lambda v, n: c.number(v, n, positive=True),
        "fringe_factor": lambda v, n: c.number(v, n, minimum=1.0),
        "min_distance_m": lambda v, n: c.number(v, n, minimum=0.0),
        "end_s": lambda v, n: c.number(v, n, minimum=0.0),
    }

    def flows(v: Any, name: str) -> tuple[FlowParams, ...]:
        if not isinstance(v, list):
            c.fail(name, f"must be an array of tables ([[params.flows]]), got {v!r}")
        out = []
        for i, table in enumerate(v):
            fname = f"{name}[{i}]"
            kw = c.table(table, fname, FlowParams, ("vehicles_per_hour",), flow_convert)
            has_route = "route" in kw
            has_od = "from_edge" in kw or "to_edge" in kw
            if has_route == has_od:
                c.fail(f"{fname}.route", "give either 'route' or both 'from_edge' and 'to_edge'")
            if has_od and not ("from_edge" in kw and "to_edge" in kw):
                c.fail(f"{fname}.{'to_edge' if 'from_edge' in kw else 'from_edge'}", "is required with the other end")
            flow = FlowParams(**kw)
            if flow.end_s <= flow.begin_s:
                c.fail(f"{fname}.end_s", f"must be > begin_s ({flow.begin_s}), got {flow.end_s}")
            out.append(flow)
        return tuple(out)

    def random_trips(v: Any, name: str) -> RandomTripsParams:
        return RandomTripsParams(**c.table(v, name, RandomTripsParams, ("period_s",), trips_convert))

    networks = available_networks()
    top_convert = {
        "network": lambda v, n: c.string(v, n, choices=tuple(networks)),
        "ego_route": c.edges,
        "ego_depart_lane": lambda v, n: c.integer(v, n, minimum=0),
        "ego_depart_pos_m": lambda v, n: c.number(v, n, minimum=0.0),
        "ego_depart_speed_mps": lambda v, n: c.number(v, n, minimum=0.0),
        "ego_length_m": lambda v, n: c.number(v, n, positive=True),
        "ego_width_m": lambda v, n: c.number(v, n, positive=True),
        "ego_wheelbase_m": lambda v, n: c.number(v, n, positive=True),
        "ego_max_speed_mps": lambda v, n: c.number(v, n, positive=True),
        "warmup_s": lambda v, n: c.number(v, n, minimum=0.0),
        "ego_insert_timeout_s": lambda v, n: c.number(v, n, positive=True),
        "max_vehicles": lambda v, n: c.integer(v, n, minimum=1),
        "time_to_teleport_s": lambda v, n: c.number(v, n),
        "speed_dev": lambda v, n: c.number(v, n, minimum=0.0),
        "randomize_signal_offsets": c.boolean,
        "flows": flows,
        "random_trips": random_trips,
    }
    if not isinstance(params, dict):
        c.fail(p, "must be a table")
    kw = c.table(params, p, SumoParams, ("network", "ego_route"), top_convert)
    out = SumoParams(**kw)
    if out.ego_wheelbase_m > out.ego_length_m:
        c.fail(f"{p}.ego_wheelbase_m", f"must not exceed ego_length_m ({out.ego_length_m}), got {out.ego_wheelbase_m}")
    return out
