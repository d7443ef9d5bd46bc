"""Static view of a built SUMO network: lanes, links, the scene's `StaticMap` and ego routes.

Read once per network file and process (sumolib, with internal lanes) and cached. Everything here
is in the world frame of `envs.scene`; SUMO's network coordinates already are x east, y north.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from envs.geometry import polyline_arclength
from envs.scene import MapElementType, MapPolyline, Route, StaticMap

VEHICLE_CLASS = "passenger"  # lanes that do not allow it (sidewalks, rail) are left out of the map


@dataclass(frozen=True)
class LaneInfo:
    lane_id: str
    edge_id: str
    index: int  # 0 = rightmost
    shape_xy_m: np.ndarray  # (K, 2) in driving direction
    width_m: float
    speed_limit_mps: float
    internal: bool


@dataclass(frozen=True)
class Link:
    """A connection from the end of an incoming lane, through the junction, to an outgoing lane."""

    from_lane: str
    to_lane: str
    via: tuple[str, ...]  # internal lanes in order (may be empty)
    tls_id: str  # "" when unsignalised
    link_index: int  # index into the signal state string (-1 when unsignalised)
    direction: str  # s, l, r, t, L, R


@dataclass(frozen=True)
class RouteLaneChoice:
    """Per route edge the lane the ego enters on and the lane it leaves on (a lane change between)."""

    entry_lanes: tuple[str, ...]
    exit_lanes: tuple[str, ...]
    links: tuple[Link, ...]  # between consecutive edges


def _dedupe(points: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    if len(points) < 2:
        return points
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > tol])
    return points[keep]


def _line_coords(geom: shapely.Geometry) -> np.ndarray:
    """Coordinates of an offset curve; multi-part results are joined in order."""
    if geom.is_empty:
        return np.zeros((0, 2))
    if geom.geom_type == "LineString":
        return np.asarray(geom.coords)[:, :2]
    parts = [np.asarray(g.coords)[:, :2] for g in getattr(geom, "geoms", []) if not g.is_empty]
    return _dedupe(np.concatenate(parts)) if parts else np.zeros((0, 2))


def offset_polyline(points_xy: np.ndarray, distance_m: float) -> np.ndarray:
    """Parallel curve, `distance_m` to the LEFT of the driving direction (negative: right)."""
    line = shapely.LineString(points_xy)
    return _line_coords(shapely.offset_curve(line, distance_m, join_style="mitre", mitre_limit=5.0))


class NetIndex:
    """Lanes, links and derived map products of one `.net.xml`."""

    def __init__(self, net_file: Path):
        import sumolib

        self.net_file = Path(net_file)
        net = sumolib.net.readNet(str(net_file), withInternal=True)
        self.lanes: dict[str, LaneInfo] = {}
        self.edge_lanes: dict[str, tuple[str, ...]] = {}  # the lanes cars may use, rightmost first
        self.edge_lane_count: dict[str, int] = {}  # all of SUMO's lanes (sidewalk and bike lane too)
        self.crossings: dict[str, tuple[np.ndarray, float]] = {}  # crossing lane id -> (centreline (K, 2), width m)
        self.edge_nodes: dict[str, tuple[str, str]] = {}
        self.junction_shapes: dict[str, np.ndarray] = {}
        internal_next: dict[str, list[str]] = {}
        for edge in net.getEdges(withInternal=True):
            internal = edge.getFunction() == "internal"
            if edge.getFunction() == "crossing":
                for lane in edge.getLanes():
                    shape = _dedupe(np.asarray(lane.getShape(), dtype=np.float64)[:, :2])
                    if len(shape) >= 2:
                        self.crossings[lane.getID()] = (shape, float(lane.getWidth()))
                continue
            if edge.getFunction() not in ("", "normal", "internal"):
                continue  # walking areas, connectors
            lane_ids = []
            for lane in edge.getLanes():
                if not lane.allows(VEHICLE_CLASS):
                    continue
                shape = _dedupe(np.asarray(lane.getShape(), dtype=np.float64)[:, :2])
                if len(shape) < 2:
                    continue
                info = LaneInfo(lane.getID(), edge.getID(), lane.getIndex(), shape, float(lane.getWidth()),
                                float(lane.getSpeed()), internal)
                self.lanes[info.lane_id] = info
                lane_ids.append(info.lane_id)
                if internal:
                    internal_next[info.lane_id] = [
                        c.getViaLaneID() or c.getToLane().getID() for c in lane.getOutgoing()
                    ]
            if not internal:
                self.edge_lanes[edge.getID()] = tuple(lane_ids)
                self.edge_lane_count[edge.getID()] = len(edge.getLanes())
                self.edge_nodes[edge.getID()] = (edge.getFromNode().getID(), edge.getToNode().getID())
        for node in net.getNodes():
            shape = np.asarray(node.getShape(), dtype=np.float64)
            if len(shape) >= 3:
                self.junction_shapes[node.getID()] = shape[:, :2]

        self.links_from: dict[str, list[Link]] = {}
        for lane_ids in self.edge_lanes.values():
            for lane_id in lane_ids:
                out = []
                for c in net.getLane(lane_id).getOutgoing():
                    to_lane = c.getToLane().getID()
                    if to_lane not in self.lanes:
                        continue  # onto a lane cars may not use (a bike lane)
                    chain: list[str] = []
                    nxt = c.getViaLaneID()
                    while nxt and nxt.startswith(":") and nxt not in chain and len(chain) < 8:
                        chain.append(nxt)
                        following = internal_next.get(nxt, [])
                        nxt = following[0] if following else ""
                    out.append(Link(lane_id, to_lane, tuple(l for l in chain if l in self.lanes), c.getTLSID() or "",
                                    int(c.getTLLinkIndex()) if c.getTLSID() else -1, c.getDirection()))
                self.links_from[lane_id] = out
        self._static_map: StaticMap | None = None

    # ------------------------------------------------------------------------------------ map

    def static_map(self) -> StaticMap:
        if self._static_map is None:
            self._static_map = self._build_static_map()
        return self._static_map

    def _build_static_map(self) -> StaticMap:
        polylines: list[MapPolyline] = []
        for info in self.lanes.values():
            # road_id: lanes of one SUMO edge lie side by side (an internal edge's lanes too)
            polylines.append(MapPolyline(MapElementType.CENTERLINE, info.shape_xy_m, info.lane_id,
                                         lane_width_m=info.width_m, speed_limit_mps=info.speed_limit_mps,
                                         road_id=info.edge_id))
        pairs = set(self.edge_nodes.values())
        for edge_id, lane_ids in self.edge_lanes.items():
            if not lane_ids:
                continue
            lanes = [self.lanes[l] for l in lane_ids]
            for lo in lanes[:-1]:  # a divider along each lane but the last
                pts = offset_polyline(lo.shape_xy_m, 0.5 * lo.width_m)
                if len(pts) >= 2:
                    polylines.append(MapPolyline(MapElementType.DIVIDER, pts, f"{edge_id}#divider{lo.index}"))
            right = offset_polyline(lanes[0].shape_xy_m, -0.5 * lanes[0].width_m)
            if len(right) >= 2:
                polylines.append(MapPolyline(MapElementType.BOUNDARY, right, f"{edge_id}#boundary_right"))
            left = offset_polyline(lanes[-1].shape_xy_m, 0.5 * lanes[-1].width_m)
            from_node, to_node = self.edge_nodes[edge_id]
            if (to_node, from_node) in pairs:
                # Two-way road: the left edge is the line between the two directions, kept once.
                opposite = [e for e, n in self.edge_nodes.items() if n == (to_node, from_node)]
                if len(left) >= 2 and edge_id < min(opposite):
                    polylines.append(MapPolyline(MapElementType.DIVIDER, left, f"{edge_id}#divider_opposite"))
            elif len(left) >= 2:
                polylines.append(MapPolyline(MapElementType.BOUNDARY, left, f"{edge_id}#boundary_left"))

        for crossing_id, (centre, width) in self.crossings.items():
            # a crossing as MapTR's ped_crossing: the outline of its surface, closed
            outline = shapely.LineString(centre).buffer(0.5 * width, cap_style="flat", join_style="mitre")
            if not outline.is_empty:
                polylines.append(MapPolyline(MapElementType.CROSSING, np.asarray(outline.exterior.coords)[:, :2],
                                             crossing_id))

        surfaces = [
            shapely.LineString(info.shape_xy_m).buffer(0.5 * info.width_m, cap_style="flat", join_style="mitre")
            for info in self.lanes.values()
        ]
        surfaces += [shapely.Polygon(s).buffer(0) for s in self.junction_shapes.values()]
        drivable = shapely.union_all([s for s in surfaces if not s.is_empty])
        return StaticMap(tuple(polylines), drivable)

    # ---------------------------------------------------------------------------------- routes

    def check_route(self, edges: tuple[str, ...]) -> str | None:
        """None if `edges` is a connected route for cars, else what is wrong."""
        for i, edge in enumerate(edges):
            if edge not in self.edge_lanes or not self.edge_lanes[edge]:
                return f"edge '{edge}' (index {i}) is not a drivable edge of the network"
        for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
            if not any(self.lanes[l.to_lane].edge_id == b for lane in self.edge_lanes[a] for l in self.links_from[lane]):
                return f"edges '{a}' and '{b}' (index {i}, {i + 1}) are not connected"
        return None

    def reachable(self, from_edge: str, to_edge: str) -> bool:
        """Whether some route leads from `from_edge` to `to_edge` (breadth-first over edges)."""
        successors: dict[str, set[str]] = {}
        for edge, lanes in self.edge_lanes.items():
            successors[edge] = {self.lanes[l.to_lane].edge_id for lane in lanes for l in self.links_from[lane]}
        seen, frontier = {from_edge}, [from_edge]
        while frontier:
            edge = frontier.pop()
            if edge == to_edge:
                return True
            for nxt in successors.get(edge, ()):
                if nxt not in seen:
                    seen.add(nxt)
                    frontier.append(nxt)
        return False

    def car_lane(self, edge: str, index: int) -> str | None:
        """The lane of `edge` with SUMO's lane index `index` if cars may use it (a sidewalk is index 0)."""
        return next((l for l in self.edge_lanes.get(edge, ()) if self.lanes[l].index == index), None)

    def choose_route_lanes(self, edges: tuple[str, ...], depart_lane: int) -> RouteLaneChoice:
        """Lanes along `edges` from `depart_lane` (SUMO's index on the first edge) with the fewest lane
        changes (dynamic programme)."""
        first = self.edge_lanes[edges[0]]
        start = self.car_lane(edges[0], depart_lane) or first[min(depart_lane, len(first) - 1)]
        # best[lane entered on edge i] = (cost, entry lane on edge i-1, exit lane on edge i-1, link)
        best: list[dict[str, tuple[int, str | None, str | None, Link | None]]] = [{start: (0, None, None, None)}]
        for i in range(len(edges) - 1):
            nxt: dict[str, tuple[int, str | None, str | None, Link | None]] = {}
            lanes_i = self.edge_lanes[edges[i]]
            for entry, (cost, *_rest) in best[i].items():
                for exit_lane in lanes_i:
                    change = abs(self.lanes[exit_lane].index - self.lanes[entry].index)
                    for link in self.links_from[exit_lane]:
                        if self.lanes[link.to_lane].edge_id != edges[i + 1]:
                            continue
                        total = cost + change
                        if link.to_lane not in nxt or total < nxt[link.to_lane][0]:
                            nxt[link.to_lane] = (total, entry, exit_lane, link)
            if not nxt:
                raise ValueError(f"edges '{edges[i]}' and '{edges[i + 1]}' are not connected")
            best.append(nxt)
        # the last edge is driven without a lane change: pick its cheapest entry lane
        entry = min(best[-1], key=lambda lane: (best[-1][lane][0], self.lanes[lane].index))
        entries, exits, links = [entry], [entry], []
        for i in range(len(edges) - 1, 0, -1):
            _, prev_entry, prev_exit, link = best[i][entries[0]]
            entries.insert(0, prev_entry)
            exits.insert(0, prev_exit)
            links.insert(0, link)
        return RouteLaneChoice(tuple(entries), tuple(exits), tuple(links))

    def route_polyline(self, choice: RouteLaneChoice) -> np.ndarray:
        parts: list[np.ndarray] = []
        for i, (entry, exit_lane) in enumerate(zip(choice.entry_lanes, choice.exit_lanes)):
            parts.append(self._edge_path(entry, exit_lane))
            if i < len(choice.links):
                parts.extend(self.lanes[v].shape_xy_m for v in choice.links[i].via)
        return _dedupe(np.concatenate(parts), tol=0.05)

    def _edge_path(self, entry: str, exit_lane: str) -> np.ndarray:
        a = self.lanes[entry].shape_xy_m
        if entry == exit_lane:
            return a
        b = self.lanes[exit_lane].shape_xy_m
        # Lane change spread smoothly over the middle of the edge (the lanes are parallel offsets).
        n = max(len(a), len(b), int(polyline_arclength(a)[-1] // 2.0) + 2)
        fa = _resample_fraction(a, n)
        fb = _resample_fraction(b, n)
        u = np.linspace(0.0, 1.0, n)
        w = np.clip((u - 0.2) / 0.6, 0.0, 1.0)
        w = (w * w * (3.0 - 2.0 * w))[:, None]  # smoothstep
        return (1.0 - w) * fa + w * fb

    def route(self, edges: tuple[str, ...], depart_lane: int) -> tuple[Route, RouteLaneChoice]:
        choice = self.choose_route_lanes(edges, depart_lane)
        pts = self.route_polyline(choice)
        return Route(pts, float(polyline_arclength(pts)[-1])), choice

    def signalised_links(self) -> list[Link]:
        return [l for links in self.links_from.values() for l in links if l.tls_id]


def _resample_fraction(points: np.ndarray, count: int) -> np.ndarray:
    s = polyline_arclength(points)
    target = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(target, s, points[:, 0]), np.interp(target, s, points[:, 1])], -1)


@functools.lru_cache(maxsize=16)
def net_index(net_file: str) -> NetIndex:
    """One `NetIndex` per network file and process."""
    return NetIndex(Path(net_file))
