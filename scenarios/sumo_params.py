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

pedestrians walk between the sidewalks of two edges, through the network's crossings (routed by SUMO):

    [[params.pedestrian_flows]]
    from_edge = "Z_J"
    to_edge = "J_Z"
    persons_per_hour = 300.0

or, instead of (or beside) flows, seeded random trips between fringe edges:

    [params.random_trips]
    period_s = 1.0
    fringe_factor = 5.0

Numeric fields lie in the ranges of `scenarios.spec.FIELD_RANGES["sumo"]` (units there). Edge ids
(`ego_route`, flow routes and ends) are checked at load against the network's source files
(`source_network`: they exist, each edge of a route follows the one before, lane indices exist);
what only the built network tells (lane lengths, lane-level connections) is checked by the backend.

Flows depart as a Poisson process (`period="exp(rate)"`) drawn from SUMO's `--seed`, random trips
come from `randomTrips.py --seed`; the episode seed drives both, so the same seed gives the same
traffic.
"""

from __future__ import annotations

import dataclasses
import functools
import shlex
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.spec import ScenarioError, ScenarioSpec, checked_number, checked_string, toml_key

NETWORKS_DIR = Path(__file__).resolve().parent / "sumo" / "networks"
# Every network is built with these netconvert options (envs.sumo.netbuild): part of what a source
# means, e.g. whether turnarounds exist.
NETCONVERT_OPTIONS = [
    "--offset.disable-normalization", "true",  # keep the source coordinates
    "--no-turnarounds", "true",
    "--junctions.corner-detail", "5",
    "--tls.default-type", "static",
]


def read_args(path: Path) -> list[str]:
    """A network source's `netgenerate.args` / `netconvert.args`: options, one or more per line, '#' comments."""
    args: list[str] = []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            args.extend(shlex.split(line))
    return args

VEHICLE_CLASSES = ("passenger", "truck", "bus", "delivery", "motorcycle", "bicycle")
DEPART_LANE_WORDS = ("best", "random", "free", "allowed", "first")
DEPART_SPEED_WORDS = ("max", "desired", "random", "speedLimit", "avg", "last")
SECTION = "sumo"  # of FIELD_RANGES


def available_networks() -> list[str]:
    if not NETWORKS_DIR.is_dir():
        return []
    return sorted(p.name for p in NETWORKS_DIR.iterdir() if p.is_dir() and not p.name.startswith("."))


@dataclass(frozen=True)
class FlowParams:
    """One stream of vehicles: Poisson departures at `vehicles_per_hour` on a route."""

    # Poisson rate; or [low, high]: each seed draws its rate uniformly from its own stream (FLOW_RATE_STREAM)
    vehicles_per_hour: float | tuple[float, float]
    route: tuple[str, ...] = ()  # explicit edge list, or ...
    from_edge: str = ""  # ... origin and destination, routed by SUMO at departure
    to_edge: str = ""
    vehicle_class: str = "passenger"  # one of VEHICLE_CLASSES (SUMO's default size per class)
    depart_lane: str | int = "best"  # lane index or one of DEPART_LANE_WORDS
    depart_speed: str | float = "max"  # m/s or one of DEPART_SPEED_WORDS
    begin_s: float = 0.0
    end_s: float = 36000.0


@dataclass(frozen=True)
class EgoStartParams:
    """One place the ego may start: its route (connected edge ids) and where on the route's first edge."""

    route: tuple[str, ...]
    depart_lane: int = 0  # SUMO's lane index on the first edge (0 = rightmost; a sidewalk is one)
    depart_pos_m: float = 0.0  # of the ego's front bumper along the first edge
    depart_speed_mps: float = 0.0


FLOW_RATE_STREAM = 0xF10E5  # the flows' drawn rates come from rng([seed, this]), apart from SUMO's own


def flow_rates_per_hour(flows: tuple[FlowParams, ...], seed: int) -> tuple[float, ...]:
    """Each flow's rate in the episode of `seed`: its own, or drawn from its [low, high] (in the flows' order)."""
    rng = np.random.default_rng([int(seed), FLOW_RATE_STREAM])
    return tuple(float(rng.uniform(*f.vehicles_per_hour)) if isinstance(f.vehicles_per_hour, tuple)
                 else float(f.vehicles_per_hour) for f in flows)


STEP_OUT_STREAM = 0x57E90  # the step-out's draws come from rng([seed, this]), apart from SUMO's own
STEP_OUT_RANGES = ("time_to_ego_s", "walking_speed_mps")


@dataclass(frozen=True)
class StepOutParams:
    """A scripted pedestrian (the occluded pedestrian): waits on `from_edge`'s sidewalk at `depart_pos_m`
    and, once the ego's time to reach that point (straight-line distance from its front bumper over its
    speed) falls to the drawn `time_to_ego_s`, walks towards `to_edge` at the drawn `walking_speed_mps`,
    ignoring traffic. Each range is [low, high]; each seed draws uniformly from its own stream."""

    from_edge: str
    depart_pos_m: float
    to_edge: str
    arrival_pos_m: float
    time_to_ego_s: tuple[float, float]
    walking_speed_mps: tuple[float, float]

    def draw(self, seed: int) -> dict[str, float]:
        rng = np.random.default_rng([int(seed), STEP_OUT_STREAM])
        return {name: float(rng.uniform(*getattr(self, name))) for name in STEP_OUT_RANGES}


PARKED_CLASSES = ("passenger", "delivery")  # a car or a van (SUMO's default size of that class)


@dataclass(frozen=True)
class ParkedVehicleParams:
    """A vehicle standing at the kerb for the whole simulation (an agent of class STATIC): on `lane` of
    `edge`, a lane only parked vehicles use (SUMO vClass `custom1`, no lane of the ego's map), its front
    bumper `pos_m` along the edge."""

    edge: str
    pos_m: float
    lane: int = 1  # SUMO's lane index (0 = rightmost; a sidewalk is one)
    vehicle_class: str = "passenger"  # one of PARKED_CLASSES


@dataclass(frozen=True)
class RedLightQueueParams:
    """Vehicles standing bumper to bumper before the stop line of a signalised lane for the whole
    simulation (agents of class STATIC): `vehicles` of them on `lane` of `edge`, the first one's front
    bumper 1 m before the lane's end. They are held by a SUMO stop, not by the light: a queue at a light
    that stays red through the episode (a turn arrow that does not come, a blocked turn lane), so they
    never move, and traffic routed onto that lane queues behind them."""

    edge: str
    lane: int  # SUMO's lane index (0 = rightmost); its lane must end at a traffic light
    vehicles: int
    vehicle_class: str = "passenger"  # one of PARKED_CLASSES


@dataclass(frozen=True)
class PedestrianFlowParams:
    """One stream of pedestrians: Poisson departures at `persons_per_hour`, each walking from a point of
    `from_edge`'s sidewalk to a point of `to_edge`'s (SUMO's pedestrian router picks the crossings)."""

    persons_per_hour: float
    from_edge: str
    to_edge: str
    depart_pos_m: float = 0.0  # along from_edge, from its start
    arrival_pos_m: float = 0.0  # along to_edge, from its start
    begin_s: float = 0.0
    end_s: float = 36000.0


@dataclass(frozen=True)
class RandomTripsParams:
    """`randomTrips.py` demand between (mostly fringe) edges, routed by duarouter."""

    period_s: float  # mean seconds between two departures in the whole network
    fringe_factor: float = 5.0  # how much more likely trips start/end at the fringe
    min_distance_m: float = 100.0  # straight-line distance between origin and destination
    end_s: float = 0.0  # last departure; 0 = warmup_s + the scenario's duration_s
    pedestrian_period_s: float = 0.0  # mean seconds between two pedestrians' departures (walks); 0: none
    pedestrian_max_distance_m: float = 800.0  # straight-line distance of a walk at most


@dataclass(frozen=True)
class SumoParams:
    network: str  # name of a folder under scenarios/sumo/networks/
    ego_route: tuple[str, ...] = ()  # edge ids, connected, first edge is where the ego departs (or ego_starts)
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
    # False: the traffic changes lanes only where its route needs it (SUMO lcSpeedGain = lcKeepRight = 0),
    # never to overtake or keep right. Lane changes last 2 s (`--lanechange.duration`), and SUMO's pose of a
    # car that changes lanes in a crawling queue stands across both lanes at up to 40 degrees.
    traffic_tactical_lane_changes: bool = True
    randomize_signal_offsets: bool = True  # start each traffic light at a seeded random point of its cycle
    # Instead of ego_route and ego_depart_*: starts to draw from, one per episode by its seed (a real map's
    # routes through the junctions that matter).
    ego_starts: tuple[EgoStartParams, ...] = ()
    flows: tuple[FlowParams, ...] = ()
    pedestrian_flows: tuple[PedestrianFlowParams, ...] = ()
    parked_vehicles: tuple[ParkedVehicleParams, ...] = ()
    red_light_queues: tuple[RedLightQueueParams, ...] = ()
    step_out: StepOutParams | None = None  # a pedestrian stepping out in front of the ego (a critical event)
    # Jaywalking: SUMO's junction model on the pedestrians' type (jmIgnoreFoeProb, every foe ignored at
    # whatever speed, and jmDriveAfterRedTime): the chance, per decision at a crossing, that a pedestrian
    # steps out regardless of approaching vehicles, and goes on red. 0: pedestrians keep the rules.
    jaywalk_probability: float = 0.0
    random_trips: RandomTripsParams | None = None

    @staticmethod
    def from_spec(spec: ScenarioSpec) -> "SumoParams":
        return _parse(spec.params, spec.source)

    @property
    def network_dir(self) -> Path:
        return NETWORKS_DIR / self.network

    def starts(self) -> tuple[EgoStartParams, ...]:
        """`ego_starts`, or the one start that `ego_route` and `ego_depart_*` give."""
        if self.ego_starts:
            return self.ego_starts
        return (EgoStartParams(self.ego_route, self.ego_depart_lane, self.ego_depart_pos_m, self.ego_depart_speed_mps),)

    def flow_rates_per_hour(self, seed: int) -> tuple[float, ...]:
        """The flows' rates in the episode of `seed` (`flow_rates_per_hour`)."""
        return flow_rates_per_hour(self.flows, seed)

    @property
    def draws_flow_rates(self) -> bool:
        """Whether some flow's rate is a range drawn per seed (so the routes file is the seed's own)."""
        return any(isinstance(f.vehicles_per_hour, tuple) for f in self.flows)

    def start_index(self, seed: int) -> int:
        """Which of `starts()` the episode of `seed` uses: drawn from the seed's own stream (0 for one start)."""
        count = len(self.starts())
        return 0 if count == 1 else int(np.random.default_rng([int(seed), _START_STREAM]).integers(count))


# ------------------------------------------------------------------------------ network sources


@dataclass(frozen=True)
class SourceEdge:
    """A normal edge as its network source declares it."""

    from_node: str
    to_node: str
    lanes: int | None  # SUMO lanes (a sidewalk and a bike lane count); None when left to netconvert's types


@dataclass(frozen=True)
class SourceNetwork:
    """A network as its source files declare it, read without netconvert."""

    edges: dict[str, SourceEdge]
    successors: dict[str, frozenset[str]]  # edge id -> the edges a vehicle may drive onto from its end

    def reachable(self, from_edge: str, to_edge: str) -> bool:
        """Whether some chain of successors leads from `from_edge` to `to_edge` (depth-first)."""
        seen, frontier = {from_edge}, [from_edge]
        while frontier:
            edge = frontier.pop()
            if edge == to_edge:
                return True
            for nxt in self.successors[edge] - seen:
                seen.add(nxt)
                frontier.append(nxt)
        return False


_START_STREAM = 60493  # the random stream of the ego's start, apart from SUMO's and the events'
_GRID_DEFAULT_NUMBER = 5  # netgenerate's --grid.number
_NETGENERATE_DEFAULT_LANES = 1  # netgenerate's --default.lanenumber
_GRID_MAX_LETTERS = 26  # x indices A..Z; beyond, netgenerate's ids are not modelled here
_EDGES_LISTED = 12  # an unknown edge's error lists this many of the network's edges


@functools.lru_cache(maxsize=None)
def source_network(network: str) -> SourceNetwork | None:
    """The edges of a network under NETWORKS_DIR and how they connect, from its source files: plain
    XML (`*.edg.xml` edges, `*.con.xml` connections) or `netgenerate --grid` options (edges `A0B0`,
    fringe `left1A1`, ...). Edges meeting at a node connect unless the connection files list an
    edge's successors, or it is a turnaround that the build removes. None for a source not read
    (another netgenerate network, extra netconvert options, an OpenStreetMap import): its edges are
    checked once built."""
    source_dir = NETWORKS_DIR / network
    if (source_dir / "netconvert.args").exists() or any(source_dir.glob("*.osm")):
        return None  # what netconvert makes of it is known once it is built
    if (source_dir / "netgenerate.args").exists():
        options = _options(read_args(source_dir / "netgenerate.args"))
        edges = _grid_edges(options)
        return None if edges is None else _connect(edges, {}, _is_true(options.get("no-turnarounds", "false")))
    edges: dict[str, SourceEdge] = {}
    for path in sorted(source_dir.glob("*.edg.xml")):
        for edge in ElementTree.parse(path).getroot().iter("edge"):
            lanes = edge.get("numLanes")
            # netconvert adds a sidewalk (lane 0) and a bike lane (next) to the edge's numLanes
            extra = sum(1 for side in ("sidewalkWidth", "bikeLaneWidth") if float(edge.get(side, "0")) > 0.0)
            edges[edge.get("id")] = SourceEdge(edge.get("from", ""), edge.get("to", ""),
                                               None if lanes is None else int(lanes) + extra)
    explicit: dict[str, set[str]] = {}
    for path in sorted(source_dir.glob("*.con.xml")):
        for connection in ElementTree.parse(path).getroot().iter("connection"):
            explicit.setdefault(connection.get("from"), set()).add(connection.get("to"))
    return _connect(edges, explicit, _is_true(_options(NETCONVERT_OPTIONS).get("no-turnarounds", "false")))


def _is_true(value: str) -> bool:
    return value.lower() in ("true", "1", "yes", "on")


def _options(args: list[str]) -> dict[str, str]:
    """SUMO tool options ("--key value", "--key=value", a bare "--flag") as key -> value."""
    options: dict[str, str] = {}
    for i, arg in enumerate(args):
        if arg.startswith("-"):
            key, _, value = arg.lstrip("-").partition("=")
            nxt = args[i + 1] if i + 1 < len(args) and not args[i + 1].startswith("-") else "true"
            options[key] = value or nxt
    return options


def _grid_edges(options: dict[str, str]) -> dict[str, SourceEdge] | None:
    """The edges `netgenerate --grid` names with alphanumerical ids, or None for another network."""
    if not _is_true(options.get("grid", options.get("g", "false"))):
        return None
    if not _is_true(options.get("grid.alphanumerical-ids", "true")):
        return None
    number = int(options.get("grid.number", _GRID_DEFAULT_NUMBER))
    nx, ny = int(options.get("grid.x-number", number)), int(options.get("grid.y-number", number))
    if nx > _GRID_MAX_LETTERS:
        return None
    lanes = int(options.get("default.lanenumber", options.get("L", _NETGENERATE_DEFAULT_LANES)))
    def node(x, y):
        return f"{chr(ord('A') + x)}{y}"
    pairs = []
    for x in range(nx):
        for y in range(ny):
            if x + 1 < nx:
                pairs += [(node(x, y), node(x + 1, y)), (node(x + 1, y), node(x, y))]
            if y + 1 < ny:
                pairs += [(node(x, y), node(x, y + 1)), (node(x, y + 1), node(x, y))]
    if float(options.get("grid.attach-length", 0.0)) > 0.0:
        fringe = ([(f"left{y}", node(0, y)) for y in range(ny)] + [(f"right{y}", node(nx - 1, y)) for y in range(ny)]
                  + [(f"bottom{x}", node(x, 0)) for x in range(nx)] + [(f"top{x}", node(x, ny - 1)) for x in range(nx)])
        pairs += fringe + [(b, a) for a, b in fringe]
    return {a + b: SourceEdge(a, b, lanes) for a, b in pairs}


def _connect(edges: dict[str, SourceEdge], explicit: dict[str, set[str]], no_turnarounds: bool) -> SourceNetwork:
    leaving: dict[str, list[str]] = {}
    for edge_id, edge in edges.items():
        leaving.setdefault(edge.from_node, []).append(edge_id)
    successors = {}
    for edge_id, edge in edges.items():
        if edge_id in explicit:  # netconvert computes no other connections for an edge that has some
            successors[edge_id] = frozenset(explicit[edge_id])
            continue
        successors[edge_id] = frozenset(
            nxt for nxt in leaving.get(edge.to_node, ())
            if not (no_turnarounds and edges[nxt].to_node == edge.from_node))
    return SourceNetwork(edges, successors)


# ----------------------------------------------------------------------------------------- parsing


class _Checker:
    def __init__(self, source: str):
        self.source = source

    def fail(self, field_name: str, problem: str) -> None:
        raise ScenarioError(self.source, field_name, problem)

    def number(self, value: Any, name: str) -> float | int:
        """A number inside its FIELD_RANGES range (an int for integer fields)."""
        return checked_number(value, self.source, SECTION, name)

    def boolean(self, value: Any, name: str) -> bool:
        if not isinstance(value, bool):
            self.fail(name, f"must be true or false, got {value!r}")
        return value

    def string(self, value: Any, name: str, *, choices: tuple[str, ...] | None = None) -> str:
        return checked_string(value, self.source, name, choices)

    def edges(self, value: Any, name: str) -> tuple[str, ...]:
        if not isinstance(value, list) or not value:
            self.fail(name, f"must be a non-empty list of edge ids, got {value!r}")
        for i, edge in enumerate(value):
            if not isinstance(edge, str) or not edge or edge.startswith(":"):
                self.fail(f"{name}[{i}]", f"must be a normal edge id (a non-empty string not starting with ':'), got {edge!r}")
        return tuple(value)

    def edge(self, value: Any, name: str) -> str:
        if not isinstance(value, str):
            self.fail(name, f"must be an edge id, got {value!r}")
        return self.edges([value], name)[0]

    def table(self, value: Any, name: str, cls: type, required: tuple[str, ...], convert: dict) -> dict:
        if not isinstance(value, dict):
            self.fail(name, f"must be a table, got {value!r}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(value) - known)
        if unknown:
            self.fail(f"{name}.{toml_key(unknown[0])}", f"unknown field (known: {sorted(known)})")
        for field_name in required:
            if field_name not in value:
                self.fail(f"{name}.{field_name}", "is required")
        return {k: convert[k](v, f"{name}.{k}") for k, v in value.items()}

    def tables(self, value: Any, name: str, cls: type, required: tuple[str, ...], convert: dict,
               non_empty: bool = False) -> list[tuple[str, dict]]:
        """An array of tables (`[[name]]`): (each table's field name, its checked fields), in order."""
        if not isinstance(value, list) or (non_empty and not value):
            kind = "a non-empty array" if non_empty else "an array"
            self.fail(name, f"must be {kind} of tables ([[{name}]]), got {value!r}")
        return [(f"{name}[{i}]", self.table(t, f"{name}[{i}]", cls, required, convert)) for i, t in enumerate(value)]


def _parse(params: dict[str, Any], source: str) -> SumoParams:
    c = _Checker(source)
    p = "params"

    def depart_lane(v: Any, name: str) -> str | int:
        if isinstance(v, str):
            return c.string(v, name, choices=DEPART_LANE_WORDS)
        return c.number(v, name)

    def depart_speed(v: Any, name: str) -> str | float:
        if isinstance(v, str):
            return c.string(v, name, choices=DEPART_SPEED_WORDS)
        return c.number(v, name)

    def interval(v: Any, name: str) -> tuple[float, float]:
        if not isinstance(v, list) or len(v) != 2:
            c.fail(name, f"must be [low, high], got {v!r}")
        low, high = (c.number(x, f"{name}[{k}]") for k, x in enumerate(v))
        if low > high:
            c.fail(name, f"low must not exceed high, got {v!r}")
        return (float(low), float(high))

    def rate(v: Any, name: str) -> float | tuple[float, float]:
        return interval(v, name) if isinstance(v, list) else c.number(v, name)

    flow_convert = {
        "vehicles_per_hour": rate,
        "route": c.edges,
        "from_edge": c.edge,
        "to_edge": c.edge,
        "vehicle_class": lambda v, n: c.string(v, n, choices=VEHICLE_CLASSES),
        "depart_lane": depart_lane,
        "depart_speed": depart_speed,
        "begin_s": c.number,
        "end_s": c.number,
    }
    pedestrian_convert = {
        "persons_per_hour": c.number,
        "from_edge": c.edge,
        "to_edge": c.edge,
        "depart_pos_m": c.number,
        "arrival_pos_m": c.number,
        "begin_s": c.number,
        "end_s": c.number,
    }
    parked_convert = {
        "edge": c.edge,
        "pos_m": c.number,
        "lane": c.number,
        "vehicle_class": lambda v, n: c.string(v, n, choices=PARKED_CLASSES),
    }
    queue_convert = {
        "edge": c.edge,
        "lane": c.number,
        "vehicles": c.number,
        "vehicle_class": lambda v, n: c.string(v, n, choices=PARKED_CLASSES),
    }
    start_convert = {
        "route": c.edges,
        "depart_lane": c.number,
        "depart_pos_m": c.number,
        "depart_speed_mps": c.number,
    }
    trips_convert = {"period_s": c.number, "fringe_factor": c.number, "min_distance_m": c.number, "end_s": c.number,
                     "pedestrian_period_s": c.number, "pedestrian_max_distance_m": c.number}

    def flows(v: Any, name: str) -> tuple[FlowParams, ...]:
        out = []
        for fname, kw in c.tables(v, name, FlowParams, ("vehicles_per_hour",), flow_convert):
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

    def pedestrian_flows(v: Any, name: str) -> tuple[PedestrianFlowParams, ...]:
        out = []
        required = ("persons_per_hour", "from_edge", "to_edge")
        for fname, kw in c.tables(v, name, PedestrianFlowParams, required, pedestrian_convert):
            flow = PedestrianFlowParams(**kw)
            if flow.end_s <= flow.begin_s:
                c.fail(f"{fname}.end_s", f"must be > begin_s ({flow.begin_s}), got {flow.end_s}")
            out.append(flow)
        return tuple(out)

    step_out_convert = {"from_edge": c.edge, "depart_pos_m": c.number, "to_edge": c.edge, "arrival_pos_m": c.number,
                        **{k: interval for k in STEP_OUT_RANGES}}

    def step_out(v: Any, name: str) -> StepOutParams:
        required = ("from_edge", "depart_pos_m", "to_edge", "arrival_pos_m", *STEP_OUT_RANGES)
        return StepOutParams(**c.table(v, name, StepOutParams, required, step_out_convert))

    def parked_vehicles(v: Any, name: str) -> tuple[ParkedVehicleParams, ...]:
        return tuple(ParkedVehicleParams(**kw)
                     for _, kw in c.tables(v, name, ParkedVehicleParams, ("edge", "pos_m"), parked_convert))

    def red_light_queues(v: Any, name: str) -> tuple[RedLightQueueParams, ...]:
        return tuple(RedLightQueueParams(**kw) for _, kw in
                     c.tables(v, name, RedLightQueueParams, ("edge", "lane", "vehicles"), queue_convert))

    def ego_starts(v: Any, name: str) -> tuple[EgoStartParams, ...]:
        return tuple(EgoStartParams(**kw)
                     for _, kw in c.tables(v, name, EgoStartParams, ("route",), start_convert, non_empty=True))

    def random_trips(v: Any, name: str) -> RandomTripsParams:
        return RandomTripsParams(**c.table(v, name, RandomTripsParams, ("period_s",), trips_convert))

    networks = available_networks()
    top_convert = {
        "network": lambda v, n: c.string(v, n, choices=tuple(networks)),
        "ego_route": c.edges,
        **{name: c.number for name in ("ego_depart_lane", "ego_depart_pos_m", "ego_depart_speed_mps", "ego_length_m",
                                       "ego_width_m", "ego_wheelbase_m", "ego_max_speed_mps", "warmup_s",
                                       "ego_insert_timeout_s", "max_vehicles", "time_to_teleport_s", "speed_dev",
                                       "jaywalk_probability")},
        "randomize_signal_offsets": c.boolean,
        "traffic_tactical_lane_changes": c.boolean,
        "ego_starts": ego_starts,
        "flows": flows,
        "pedestrian_flows": pedestrian_flows,
        "parked_vehicles": parked_vehicles,
        "red_light_queues": red_light_queues,
        "step_out": step_out,
        "random_trips": random_trips,
    }
    if not isinstance(params, dict):
        c.fail(p, "must be a table")
    kw = c.table(params, p, SumoParams, ("network",), top_convert)
    if "ego_starts" in kw:
        single = sorted(k for k in kw if k == "ego_route" or k.startswith("ego_depart_"))
        if single:
            c.fail(f"{p}.{single[0]}", "give either ego_starts or ego_route with ego_depart_*, not both")
    elif "ego_route" not in kw:
        c.fail(f"{p}.ego_route", "is required (or ego_starts)")
    out = SumoParams(**kw)
    if out.ego_wheelbase_m > out.ego_length_m:
        c.fail(f"{p}.ego_wheelbase_m", f"must not exceed ego_length_m ({out.ego_length_m}), got {out.ego_wheelbase_m}")
    for name, start in start_fields(out):
        if start.depart_speed_mps > out.ego_max_speed_mps:
            c.fail(name("depart_speed_mps"),
                   f"must not exceed ego_max_speed_mps ({out.ego_max_speed_mps}), got {start.depart_speed_mps}")
    network = source_network(out.network)
    if network is not None:
        _check_edges(c, out, network)
    return out


def start_fields(params: SumoParams):
    """(field namer, start) per start: `params.ego_depart_lane` for the single start, else
    `params.ego_starts[i].depart_lane` (the namer takes the EgoStartParams field's name)."""
    if not params.ego_starts:
        single = {"route": "params.ego_route"}
        return [(lambda f: single.get(f, f"params.ego_{f}"), params.starts()[0])]
    return [(lambda f, i=i: f"params.ego_starts[{i}].{f}", s) for i, s in enumerate(params.ego_starts)]


def _check_edges(c: _Checker, params: SumoParams, net: SourceNetwork) -> None:
    """Edge ids against the network source: they exist, routes follow its connections, lane indices exist."""
    network = params.network

    def known(edge: str, name: str) -> None:
        if edge not in net.edges:
            listed = sorted(net.edges)[:_EDGES_LISTED]
            more = ", ..." if len(net.edges) > _EDGES_LISTED else ""
            c.fail(name, f"edge '{edge}' is not in network '{network}' (edges: {', '.join(listed)}{more})")

    def route(ids: tuple[str, ...], name: str) -> None:
        for i, edge in enumerate(ids):
            known(edge, f"{name}[{i}]")
        for i, (a, b) in enumerate(zip(ids[:-1], ids[1:])):
            if b not in net.successors[a]:
                c.fail(f"{name}[{i + 1}]", f"edge '{b}' does not follow '{a}' in network '{network}' "
                       f"(what follows '{a}': {sorted(net.successors[a]) or 'nothing'})")

    def lane(index: Any, edge: str, name: str) -> None:
        count = net.edges[edge].lanes
        if isinstance(index, int) and count is not None and index >= count:
            c.fail(name, f"edge '{edge}' has {count} lane(s), got lane index {index}")

    for name, start in start_fields(params):
        route(start.route, name("route"))
        lane(start.depart_lane, start.route[0], name("depart_lane"))
    for i, flow in enumerate(params.flows):
        name = f"params.flows[{i}]"
        if flow.route:
            route(flow.route, f"{name}.route")
        else:
            known(flow.from_edge, f"{name}.from_edge")
            known(flow.to_edge, f"{name}.to_edge")
            if not net.reachable(flow.from_edge, flow.to_edge):
                c.fail(f"{name}.to_edge", f"no route from '{flow.from_edge}' to '{flow.to_edge}' in network '{network}'")
        lane(flow.depart_lane, flow.route[0] if flow.route else flow.from_edge, f"{name}.depart_lane")
    if params.step_out is not None:
        known(params.step_out.from_edge, "params.step_out.from_edge")
        known(params.step_out.to_edge, "params.step_out.to_edge")
    for i, parked in enumerate(params.parked_vehicles):
        known(parked.edge, f"params.parked_vehicles[{i}].edge")
        lane(parked.lane, parked.edge, f"params.parked_vehicles[{i}].lane")
    for i, queue in enumerate(params.red_light_queues):
        known(queue.edge, f"params.red_light_queues[{i}].edge")
        lane(queue.lane, queue.edge, f"params.red_light_queues[{i}].lane")
    for i, walk in enumerate(params.pedestrian_flows):
        known(walk.from_edge, f"params.pedestrian_flows[{i}].from_edge")
        known(walk.to_edge, f"params.pedestrian_flows[{i}].to_edge")
