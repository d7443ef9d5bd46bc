"""highway-env road network -> `StaticMap` and routes, in our frame.

highway-env draws with the screen's y axis pointing down, so its (x, y) frame is mirrored: traffic
that looks right-hand on screen is left-hand in its raw coordinates. We flip y (and yaw) so that
our world frame is right-handed with right-hand traffic, as in SUMO.
"""

from __future__ import annotations

import numpy as np
import shapely
from highway_env.road.lane import AbstractLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork

from envs.geometry import polyline_arclength, project_on_polyline
from envs.scene import MapElementType, MapPolyline, Route, StaticMap

CURVE_SAMPLE_SPACING_M = 1.0  # along curved lanes
STRAIGHT_SAMPLE_SPACING_M = 20.0  # along straight lanes (clipping is exact, spacing only limits length)

LaneIndex = tuple[str, str, int]


def to_world(xy_raw: np.ndarray) -> np.ndarray:
    """highway-env (x, y) -> our world frame (x, -y)."""
    xy = np.array(xy_raw, dtype=np.float64)
    xy[..., 1] = -xy[..., 1]
    return xy


def lane_samples(lane: AbstractLane) -> np.ndarray:
    """Longitudinal sample positions along a lane, metres, including both ends."""
    # SineLane subclasses StraightLane, so test the exact type.
    spacing = STRAIGHT_SAMPLE_SPACING_M if type(lane) is StraightLane else CURVE_SAMPLE_SPACING_M
    count = max(2, int(np.ceil(lane.length / spacing)) + 1)
    return np.linspace(0.0, lane.length, count)


def lane_line(lane: AbstractLane, lateral_fraction: float) -> np.ndarray:
    """(K, 2) world points at `lateral_fraction` of the lane width (0 = centre, +-0.5 = edges)."""
    s = lane_samples(lane)
    raw = np.array([lane.position(si, lateral_fraction * lane.width_at(si)) for si in s])
    return to_world(raw)


STATIC_MAP_CACHE_SIZE = 16  # maps kept per process: one per layout a worker runs


def _value_key(value) -> tuple:
    """A lane attribute as an exact, hashable key (arrays by dtype, shape and bytes; floats by repr)."""
    if isinstance(value, np.ndarray):
        return ("ndarray", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, (list, tuple)):
        return ("seq", tuple(_value_key(v) for v in value))
    return (type(value).__name__, repr(value))


def network_key(network: RoadNetwork) -> tuple:
    """Every lane of the network, its type and all its parameters, in the graph's order: two networks with
    the same key have the same geometry (a lane's points are a function of its parameters alone)."""
    return tuple((start, end, index, type(lane).__name__,
                  tuple((name, _value_key(v)) for name, v in sorted(vars(lane).items())))
                 for start, ends in network.graph.items() for end, lanes in ends.items()
                 for index, lane in enumerate(lanes))


_STATIC_MAPS: dict[tuple, StaticMap] = {}


def static_map_of(network: RoadNetwork, speed_limit_mps: float | None = None) -> StaticMap:
    """`build_static_map`, built once per network geometry and speed limit: highway-env rebuilds the same
    road at every reset, and the map (the drivable area's union above all) cost more than a tick."""
    key = (network_key(network), repr(speed_limit_mps))
    cached = _STATIC_MAPS.get(key)
    if cached is None:
        if len(_STATIC_MAPS) >= STATIC_MAP_CACHE_SIZE:
            _STATIC_MAPS.pop(next(iter(_STATIC_MAPS)))
        cached = _STATIC_MAPS[key] = build_static_map(network, speed_limit_mps)
    return cached


def build_static_map(network: RoadNetwork, speed_limit_mps: float | None = None) -> StaticMap:
    """All lanes as centerlines, their striped / continuous sides as dividers / boundaries."""
    polylines: list[MapPolyline] = []
    surfaces = []
    for start, ends in network.graph.items():
        for end, lanes in ends.items():
            for index, lane in enumerate(lanes):
                lane_id = f"{start}->{end}:{index}"
                centre = lane_line(lane, 0.0)
                polylines.append(MapPolyline(MapElementType.CENTERLINE, centre, lane_id,
                                             lane_width_m=float(lane.width_at(0.0)),
                                             speed_limit_mps=float(speed_limit_mps or lane.speed_limit or np.nan),
                                             road_id=f"{start}->{end}"))
                for side, fraction in ((0, -0.5), (1, 0.5)):
                    line_type = lane.line_types[side]
                    if line_type == LineType.STRIPED:
                        kind = MapElementType.DIVIDER
                    elif line_type in (LineType.CONTINUOUS, LineType.CONTINUOUS_LINE):
                        kind = MapElementType.BOUNDARY
                    else:
                        continue
                    polylines.append(MapPolyline(kind, lane_line(lane, fraction), f"{lane_id}:side{side}"))
                left, right = lane_line(lane, -0.5), lane_line(lane, 0.5)
                surfaces.append(shapely.Polygon(np.concatenate([left, right[::-1]])))
    surfaces += _junction_surfaces(network) + _connection_surfaces(network)
    drivable = shapely.union_all(shapely.make_valid(np.array(surfaces)))
    return StaticMap(polylines=tuple(polylines), drivable_area=drivable)


JUNCTION_GAP_M = 12.0  # lanes whose end and start are this close are joined by a junction surface


def _junction_surfaces(network: RoadNetwork) -> list:
    """One surface per node: the hull of the cross-sections of the lanes ending and starting there.

    highway-env's lanes do not always meet (its roundabout's entries and exits end metres from the
    ring); vehicles cross the gap anyway, so the gap is road, as a junction is in SUMO.
    """
    sections: dict[str, list[np.ndarray]] = {}
    for start, ends in network.graph.items():
        for end, lanes in ends.items():
            for lane in lanes:
                sections.setdefault(end, []).append(_cross_section(lane, lane.length))
                sections.setdefault(start, []).append(_cross_section(lane, 0.0))
    surfaces = []
    for parts in sections.values():
        centre = np.mean([p.mean(axis=0) for p in parts], axis=0)
        near = [p for p in parts if np.linalg.norm(p.mean(axis=0) - centre) <= JUNCTION_GAP_M]
        if len(near) >= 2:
            hull = shapely.MultiPoint(np.concatenate(near)).convex_hull
            if hull.area > 0:
                surfaces.append(hull)
    return surfaces


CONNECTION_M = 5.0  # of a lane's end and of the lanes it leads into, joined by their convex hull
SMOOTH_JOIN_GAP_M = 0.1  # a lane continuing another this close to its end, and within
SMOOTH_JOIN_ANGLE_RAD = np.deg2rad(2.0)  # this of its heading, joins it smoothly: no fillet needed
CONTINUATION_ANGLE_RAD = np.deg2rad(60.0)  # lanes turning more than this from a lane's end do not continue it


def _connection_surfaces(network: RoadNetwork) -> list:
    """One surface per kinked join of a lane and a lane of a road starting where it ends: the convex
    hull of the last `CONNECTION_M` of the one and the first `CONNECTION_M` of the other.

    highway-env's lanes meet at kinks (its roundabout's entries and exits meet the ring at an angle,
    the merge's acceleration lane ends square beside the lane it merges into) and its own cars, which
    track their lanes, cut across those kinks by up to a metre: a real road has a fillet there. A lane
    is joined to the nearest lane of each road starting at its end (within `JUNCTION_GAP_M` and
    `CONTINUATION_ANGLE_RAD`) where it is that lane's nearest on its road or has no smooth continuation
    of its own (it ends: cars must cross over); smooth joins need nothing."""
    surfaces = []
    for ends in network.graph.values():
        for end, lanes in ends.items():
            following_roads = list(network.graph.get(end, {}).values())
            joins = {id(lane): [_join(lane, f) for road in following_roads for f in road] for lane in lanes}
            for lane in lanes:
                continues = any(_smooth(gap, turn) for gap, turn in joins[id(lane)])
                for road in following_roads:
                    gap, turn, following = min(((*_join(lane, f), f) for f in road), key=lambda j: j[0])
                    if gap > JUNCTION_GAP_M or turn > CONTINUATION_ANGLE_RAD or _smooth(gap, turn):
                        continue
                    nearest = min(lanes, key=lambda other: _join(other, following)[0]) is lane
                    if not (nearest or not continues):
                        continue
                    tail = _lane_piece(lane, max(0.0, lane.length - CONNECTION_M), lane.length)
                    head = _lane_piece(following, 0.0, min(following.length, CONNECTION_M))
                    hull = shapely.MultiPoint(np.concatenate([tail, head])).convex_hull
                    if hull.area > 0:
                        surfaces.append(hull)
    return surfaces


def _join(lane: AbstractLane, following: AbstractLane) -> tuple[float, float]:
    """(gap m, heading change rad) from a lane's end to another's start."""
    gap = float(np.linalg.norm(following.position(0.0, 0.0) - lane.position(lane.length, 0.0)))
    turn = abs((following.heading_at(0.0) - lane.heading_at(lane.length) + np.pi) % (2 * np.pi) - np.pi)
    return gap, float(turn)


def _smooth(gap_m: float, turn_rad: float) -> bool:
    return gap_m <= SMOOTH_JOIN_GAP_M and turn_rad <= SMOOTH_JOIN_ANGLE_RAD


def _lane_piece(lane: AbstractLane, s_from: float, s_to: float) -> np.ndarray:
    """(K, 2) world points on both edges of a lane between two arclengths, every metre or so."""
    s = np.linspace(s_from, s_to, max(2, int(np.ceil(s_to - s_from)) + 1))
    return to_world(np.array([lane.position(si, f * lane.width_at(si)) for si in s for f in (-0.5, 0.5)]))


def _cross_section(lane: AbstractLane, s: float) -> np.ndarray:
    """(2, 2) world points of the lane's edges at `s`."""
    return to_world(np.array([lane.position(s, f * lane.width_at(s)) for f in (-0.5, 0.5)]))


def route_lanes(network: RoadNetwork, start_lane: LaneIndex, destination: str | None) -> list[LaneIndex]:
    """Lane indices from the ego's lane to `destination` (a node), or straight on when None."""
    _, target, _ = start_lane
    lanes = [start_lane]
    if destination is not None and destination != target:
        path = network.shortest_path(target, destination)
        if not path:
            raise ValueError(f"no road from {target!r} to destination {destination!r}")
        nodes = [target] + path[1:] if path[0] == target else [target] + path
        for a, b in zip(nodes[:-1], nodes[1:]):
            lanes.append((a, b, _continuing_lane(network, lanes[-1], a, b)))
    else:  # follow the road while it continues
        seen = {start_lane[:2]}
        while target in network.graph and len(network.graph[target]) == 1:
            nxt = next(iter(network.graph[target]))
            if (target, nxt) in seen:
                break
            seen.add((target, nxt))
            lanes.append((target, nxt, _continuing_lane(network, lanes[-1], target, nxt)))
            target = nxt
    return lanes


def _continuing_lane(network: RoadNetwork, previous: LaneIndex, a: str, b: str) -> int:
    """The lane of road a->b that starts where the previous lane ends (no lane change at joints)."""
    end = network.get_lane(previous).position(network.get_lane(previous).length, 0.0)
    starts = [np.linalg.norm(lane.position(0.0, 0.0) - end) for lane in network.graph[a][b]]
    return int(np.argmin(starts))


def build_route(network: RoadNetwork, lanes: list[LaneIndex], start_xy: np.ndarray | None = None,
                ahead_m: float | None = None) -> Route:
    """The lanes' centerlines joined; with `ahead_m`, cut that far beyond the projection of `start_xy`."""
    parts = []
    for lane_index in lanes:
        line = lane_line(network.get_lane(lane_index), 0.0)
        parts.append(line if not parts else line[1:])
    points = np.concatenate(parts)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6])
    points = points[keep]
    if ahead_m is not None and start_xy is not None:
        s = polyline_arclength(points)
        end = project_on_polyline(np.asarray(start_xy, dtype=np.float64), points)[0] + ahead_m
        if end < s[-1]:
            cut = np.array([np.interp(end, s, points[:, 0]), np.interp(end, s, points[:, 1])])
            points = np.concatenate([points[s < end], cut[None]])
    length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    return Route(points_xy_m=points, length_m=length)
