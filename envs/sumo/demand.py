"""Traffic demand files for one episode.

* `write_routes_file`: the vehicle types, the ego's type and route, the spec's flows, walkers, parked
  vehicles and red-light queues. Flows depart
  as a Poisson process (`period="exp(rate)"`), so *when* vehicles appear is drawn from SUMO's
  `--seed` (as are their desired speeds): the file itself depends on the seed only where a flow's
  rate is a range, which each seed draws from (`SumoParams.flow_rates_per_hour`).
* `random_trips_file`: `randomTrips.py --seed <seed>` routed by duarouter; cached per network,
  parameters and seed under `<cache>/sumo/demand/` (written to a temporary file, then renamed);
  `random_walks_file` the same for pedestrians (`--pedestrians`).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Callable
from xml.sax.saxutils import quoteattr

from envs.sumo.netbuild import BuiltNetwork, cache_root, sumo_home, tool_env
from scenarios.sumo_params import FlowParams, PedestrianFlowParams, RedLightQueueParams, SumoParams

EGO_ID = "ego"
EGO_TYPE = "ego_type"
EGO_ROUTE = "ego_route"  # the route of the ego's first start; ego_route_1, ... those of the others
TRAFFIC_PREFIX = "traffic_"
PEDESTRIAN_TYPE = "pedestrian_type"
STEP_OUT_ID = "step_out"  # the scripted pedestrian of `params.step_out`
STEP_OUT_TYPE = "step_out_type"  # it ignores traffic: SUMO's junction model told to ignore every foe
PARKED_PREFIX = "parked_"  # the type (and id) of a parked vehicle: the backend's STATIC agents
PARKED_VCLASS = "custom1"  # a parking lane allows only this class
QUEUED_PREFIX = "queued_"  # the type (and id) of a vehicle of a red-light queue: STATIC agents too
QUEUE_STOP_LINE_GAP_M = 1.0  # a queue's first vehicle stands this far before the stop line (front bumper)
QUEUE_MIN_GAP_M = 2.5  # bumper to bumper within a standing queue (SUMO's default minGap)
PARKED_SIZE_M = {"passenger": (5.0, 1.8), "delivery": (6.5, 2.16)}  # SUMO's default length, width per class
FOREVER_S = 1.0e7  # the duration of a stop or a wait that lasts the whole simulation
# A jaywalker ignores foes at any speed below this (m/s), i.e. all of them (SUMO's jmIgnoreFoeSpeed)
_IGNORE_FOES_BELOW_MPS = 100.0
_WALKS_SEED_OFFSET = 104729  # randomTrips.py seed of the walks: seed + this


class DemandError(RuntimeError):
    """randomTrips.py / duarouter failed."""


def _flow_xml(i: int, flow: FlowParams, vehicles_per_hour: float) -> str:
    rate_per_s = vehicles_per_hour / 3600.0
    attrs = {
        "id": f"flow{i}",
        "type": f"{TRAFFIC_PREFIX}{flow.vehicle_class}",
        "begin": f"{flow.begin_s:.3f}",
        "end": f"{flow.end_s:.3f}",
        "period": f"exp({rate_per_s:.9g})",
        "departLane": str(flow.depart_lane),
        "departSpeed": str(flow.depart_speed),
    }
    if flow.route:
        head = " ".join(f"{k}={quoteattr(v)}" for k, v in attrs.items())
        return f'    <flow {head}>\n        <route edges={quoteattr(" ".join(flow.route))}/>\n    </flow>'
    attrs["from"], attrs["to"] = flow.from_edge, flow.to_edge
    return "    <flow " + " ".join(f"{k}={quoteattr(v)}" for k, v in attrs.items()) + "/>"


def ego_route_id(start_index: int) -> str:
    """The routes file's id of the route of `SumoParams.starts()[start_index]`."""
    return EGO_ROUTE if start_index == 0 else f"{EGO_ROUTE}_{start_index}"


def _pedestrian_flow_xml(i: int, walk: PedestrianFlowParams) -> str:
    rate_per_s = walk.persons_per_hour / 3600.0
    return (
        f'    <personFlow id="walkers{i}" type="{PEDESTRIAN_TYPE}" begin="{walk.begin_s:.3f}" end="{walk.end_s:.3f}" '
        f'period="exp({rate_per_s:.9g})" departPos="{walk.depart_pos_m:.3f}">\n'
        f'        <walk from={quoteattr(walk.from_edge)} to={quoteattr(walk.to_edge)} '
        f'arrivalPos="{walk.arrival_pos_m:.3f}"/>\n'
        "    </personFlow>"
    )


def _parked_xml(params: SumoParams) -> list[str]:
    """Types and vehicles of the parked cars: each departs at t = 0 where it stands and stops there for good."""
    lines = []
    for cls in sorted({v.vehicle_class for v in params.parked_vehicles}):
        length, width = PARKED_SIZE_M[cls]
        lines.append(f'    <vType id="{PARKED_PREFIX}{cls}" vClass="{PARKED_VCLASS}" length="{length:g}" '
                     f'width="{width:g}" minGap="0.5" color="0.5,0.5,0.5"/>')  # parked bumper to bumper
    for i, v in enumerate(params.parked_vehicles):
        lines.append(
            f'    <vehicle id="{PARKED_PREFIX}{i}" type="{PARKED_PREFIX}{v.vehicle_class}" depart="0" '
            f'departLane="{v.lane}" departPos="{v.pos_m:.3f}" departSpeed="0">\n'
            f"        <route edges={quoteattr(v.edge)}/>\n"
            f'        <stop lane={quoteattr(f"{v.edge}_{v.lane}")} endPos="{v.pos_m:.3f}" duration="{FOREVER_S:g}"/>\n'
            "    </vehicle>"
        )
    return lines


def queue_positions_m(queue: RedLightQueueParams, lane_length_m: float) -> list[float]:
    """Front bumper positions along the lane of a red-light queue's vehicles, the first nearest the stop line."""
    length, _ = PARKED_SIZE_M[queue.vehicle_class]
    first = lane_length_m - QUEUE_STOP_LINE_GAP_M
    return [first - k * (length + QUEUE_MIN_GAP_M) for k in range(queue.vehicles)]


def _queue_xml(params: SumoParams, lane_length_m: Callable[[str, int], float]) -> list[str]:
    """Types and vehicles of the red-light queues: each departs at t = 0 where it stands (its class's own
    lane, not a parking lane) and stops there for good."""
    lines = []
    for cls in sorted({q.vehicle_class for q in params.red_light_queues}):
        length, width = PARKED_SIZE_M[cls]
        lines.append(f'    <vType id="{QUEUED_PREFIX}{cls}" vClass="{cls}" length="{length:g}" width="{width:g}" '
                     f'minGap="{QUEUE_MIN_GAP_M:g}" color="0.6,0.3,0.3"/>')
    for i, queue in enumerate(params.red_light_queues):
        lane_id = f"{queue.edge}_{queue.lane}"
        for k, pos in enumerate(queue_positions_m(queue, lane_length_m(queue.edge, queue.lane))):
            lines.append(
                f'    <vehicle id="{QUEUED_PREFIX}{i}_{k}" type="{QUEUED_PREFIX}{queue.vehicle_class}" depart="0" '
                f'departLane="{queue.lane}" departPos="{pos:.3f}" departSpeed="0">\n'
                f"        <route edges={quoteattr(queue.edge)}/>\n"
                f'        <stop lane={quoteattr(lane_id)} endPos="{pos:.3f}" duration="{FOREVER_S:g}"/>\n'
                "    </vehicle>"
            )
    return lines


def _pedestrian_type_xml(type_id: str, ignore_traffic_probability: float) -> str:
    """A pedestrian type that, with the given probability per decision, ignores approaching vehicles (at
    any speed) and red lights: SUMO's junction model (jmDriveAfterRedTime is how long after the light
    turned red one still goes)."""
    attrs = f'id="{type_id}" vClass="pedestrian"'
    if ignore_traffic_probability > 0.0:
        attrs += (f' jmIgnoreFoeProb="{ignore_traffic_probability:.6g}" jmIgnoreFoeSpeed="{_IGNORE_FOES_BELOW_MPS:g}"'
                  ' jmDriveAfterRedTime="3600"')
    return f"    <vType {attrs}/>"


def routes_xml(params: SumoParams, lane_length_m: Callable[[str, int], float] | None = None, seed: int = 0) -> str:
    """The routes file of the episode of `seed` (which only the flows' drawn rates depend on);
    `lane_length_m(edge, SUMO lane index)` places the red-light queues (needed with any)."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
    classes = sorted({f.vehicle_class for f in params.flows} | {"passenger"})
    for cls in classes:
        strategic_only = "" if params.traffic_tactical_lane_changes else ' lcSpeedGain="0" lcKeepRight="0"'
        lines.append(f'    <vType id="{TRAFFIC_PREFIX}{cls}" vClass="{cls}" speedDev="{params.speed_dev:.6g}"{strategic_only}/>')
    lines.append(
        f'    <vType id="{EGO_TYPE}" vClass="passenger" length="{params.ego_length_m:.6g}" '
        f'width="{params.ego_width_m:.6g}" maxSpeed="{params.ego_max_speed_mps:.6g}" speedDev="0" '
        # SUMO's driver as the expert: no dawdling (sigma), comfortable accel / decel and headway.
        f'sigma="0" accel="1.5" decel="3.0" tau="1.5" '
        f'color="1,0,0"/>'
    )
    for k, start in enumerate(params.starts()):
        lines.append(f"    <route id={quoteattr(ego_route_id(k))} edges={quoteattr(' '.join(start.route))}/>")
    if params.pedestrian_flows:
        lines.append(_pedestrian_type_xml(PEDESTRIAN_TYPE, params.jaywalk_probability))
    if params.step_out is not None:
        lines.append(_pedestrian_type_xml(STEP_OUT_TYPE, 1.0))
    lines += _parked_xml(params)
    if params.red_light_queues:
        if lane_length_m is None:
            raise ValueError("red-light queues need the network's lane lengths (lane_length_m)")
        lines += _queue_xml(params, lane_length_m)
    for i, (flow, rate) in enumerate(zip(params.flows, params.flow_rates_per_hour(seed))):
        lines.append(_flow_xml(i, flow, rate))
    for i, walk in enumerate(params.pedestrian_flows):
        lines.append(_pedestrian_flow_xml(i, walk))
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def write_routes_file(params: SumoParams, path: Path,
                      lane_length_m: Callable[[str, int], float] | None = None, seed: int = 0) -> Path:
    path.write_text(routes_xml(params, lane_length_m, seed))
    return path


def random_trips_file(params: SumoParams, net: BuiltNetwork, seed: int, end_s: float) -> Path:
    """Seeded random trips for `net`, cached by (network hash, parameters, seed, end)."""
    rt = params.random_trips
    assert rt is not None
    end = rt.end_s if rt.end_s > 0 else end_s
    key = f"{net.content_hash}|{rt.period_s}|{rt.fringe_factor}|{rt.min_distance_m}|{end}|{seed}|v1"
    return _cached_random_trips(key, net, [
        "--seed", str(int(seed)),
        "--period", f"{rt.period_s:.6g}",
        "--fringe-factor", f"{rt.fringe_factor:.6g}",
        "--min-distance", f"{rt.min_distance_m:.6g}",
        "-b", "0", "-e", f"{end:.3f}",
        "--prefix", "trip",
        "--vehicle-class", "passenger",
        "--trip-attributes", 'departLane="best" departSpeed="max"',
        "--remove-loops",
    ])


def random_walks_file(params: SumoParams, net: BuiltNetwork, seed: int, end_s: float) -> Path:
    """Seeded random walks (`randomTrips.py --pedestrians`) over `net`'s sidewalks and crossings, cached as
    the trips are; a random stream of their own, apart from the vehicles'."""
    rt = params.random_trips
    assert rt is not None and rt.pedestrian_period_s > 0.0
    end = rt.end_s if rt.end_s > 0 else end_s
    key = f"{net.content_hash}|walks|{rt.pedestrian_period_s}|{rt.pedestrian_max_distance_m}|{end}|{seed}|v1"
    return _cached_random_trips(key, net, [
        "--seed", str((int(seed) + _WALKS_SEED_OFFSET) % (2**31 - 1)),
        "--period", f"{rt.pedestrian_period_s:.6g}",
        "--pedestrians",
        "--max-distance", f"{rt.pedestrian_max_distance_m:.6g}",
        "-b", "0", "-e", f"{end:.3f}",
        "--prefix", "walker",
    ])


def _cached_random_trips(key: str, net: BuiltNetwork, options: list[str]) -> Path:
    """`randomTrips.py -n net <options>` routed by duarouter, under `<cache>/sumo/demand/<hash of key>`
    (written to a temporary file, then renamed)."""
    out_dir = cache_root() / "demand"
    out = out_dir / f"{hashlib.sha256(key.encode()).hexdigest()[:32]}.rou.xml"
    if out.exists():
        return out
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".tmp-") as tmp:
        tmp_path = Path(tmp)
        cmd = [
            sys.executable, str(sumo_home() / "tools" / "randomTrips.py"),
            "-n", str(net.net_file),
            "-o", str(tmp_path / "trips.xml"),
            "-r", str(tmp_path / "routes.rou.xml"),
            *options,
        ]
        proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, env=tool_env())
        routes = tmp_path / "routes.rou.xml"
        if proc.returncode != 0 or not routes.exists():
            raise DemandError(f"randomTrips.py failed (exit {proc.returncode}): {(proc.stderr or proc.stdout)[-2000:]}")
        os.replace(routes, out)
    return out
