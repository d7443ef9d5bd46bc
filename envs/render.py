"""Ego-centred bird's-eye-view pictures of a `SceneFrame`: a multi-channel raster and a colour image.

One renderer serves both simulators: it reads only the scene contract (`envs.scene`) and the static
map's drivable area.

Pixel frame. The ego sits at the image centre with its heading up. With range R and resolution res
(m per pixel), the raster is H = W = 2 R / res pixels; pixel (row r, column c) covers the ego-frame
square x in (R - (r + 1) res, R - r res], y in (R - (c + 1) res, R - c res] (x forward, y left), so
row 0 is the far front and column 0 the far left. Its centre is at x = R - (r + 1/2) res,
y = R - (c + 1/2) res.

Rules, per channel (uint8, `RASTER_CHANNELS`):
- agent boxes (`vehicle`, `vehicle_heading`, `other_agents`): a pixel belongs to a box when its
  centre lies inside the box or on its edge (tested exactly, in the box's own frame);
  `vehicle_heading` holds the box's yaw relative to the ego, (wrap(yaw) + pi) / (2 pi) mapped onto
  1..255 (0: no vehicle);
- map polylines (`centerline`, `divider`, `boundary`, `crossing`) are 1-pixel lines drawn by Pillow;
  `traffic_light` draws the centerlines that carry a signal with the state's value (64 green,
  128 yellow, 255 red);
- `drivable_area`: a pixel whose centre lies in the static map's drivable area, looked up in a world
  bitmap of the area made once per map (`AreaBitmap`, 0.2 m: the edge is exact to about 0.2 m).
Later channels never overwrite earlier ones: each has its own plane. With `RasterConfig.visibility` on
(off by default), every channel is cleared where an agent's box hides the ground from a sensor at the
ego's centre (`BevRenderer.occluded`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
import shapely
from PIL import Image, ImageDraw

from envs.geometry import box_corners, world_to_ego, wrap_angle
from envs.scene_builder import SceneBuilder
from envs.episode_log import EpisodeLog
from envs.scene import (
    HISTORY_FRAMES,
    AgentClass,
    AgentsInRange,
    AgentsSnapshot,
    Command,
    EgoState,
    MapElementType,
    Route,
    SceneFrame,
    StaticMap,
    TrafficLight,
)

RASTER_CHANNELS = ("vehicle", "vehicle_heading", "other_agents", "centerline", "divider", "boundary", "crossing",
                   "drivable_area", "traffic_light")
CHANNEL_OF_MAP_TYPE = {MapElementType.CENTERLINE: "centerline", MapElementType.DIVIDER: "divider",
                       MapElementType.BOUNDARY: "boundary", MapElementType.CROSSING: "crossing"}
AREA_BITMAP_RESOLUTION_M = 0.2  # the drivable area's world bitmap (a quarter of the raster's default pixel)
AREA_BITMAP_MAX_PIXELS = 16_000_000
LIGHT_VALUE = {TrafficLight.GREEN: 64, TrafficLight.YELLOW: 128, TrafficLight.RED: 255}
VRU_MARKER_COLOURS = {AgentClass.PEDESTRIAN: (255, 230, 60), AgentClass.CYCLIST: (60, 230, 230)}  # in `rgb`


@dataclass(frozen=True)
class RasterConfig:
    """Square ego-centred raster: +-range_m at resolution_m_per_px (default 128 x 128, the issue's)."""

    range_m: float = 51.2
    resolution_m_per_px: float = 0.8
    visibility: bool = False  # True: leave out what a vehicle hides from a sensor at the ego (`occluded`)

    def __post_init__(self) -> None:
        if not (self.range_m > 0 and self.resolution_m_per_px > 0):
            raise ValueError(f"RasterConfig needs range_m > 0 and resolution_m_per_px > 0, got {self}")
        size = 2.0 * self.range_m / self.resolution_m_per_px
        if abs(size - round(size)) > 1e-6:
            raise ValueError(f"2 * range_m / resolution_m_per_px must be a whole number of pixels, got {size}")

    @property
    def size_px(self) -> int:
        return int(round(2.0 * self.range_m / self.resolution_m_per_px))


def ego_to_pixel(points_ego_m: np.ndarray, config: RasterConfig) -> np.ndarray:
    """(..., 2) ego-frame x, y metres -> (..., 2) continuous (column, row) pixel coordinates, where pixel
    (r, c) spans [c, c + 1) x [r, r + 1) (module docstring)."""
    p = np.asarray(points_ego_m, dtype=np.float64)
    r, res = config.range_m, config.resolution_m_per_px
    return np.stack([(r - p[..., 1]) / res, (r - p[..., 0]) / res], axis=-1)


def pixel_centres_ego_m(config: RasterConfig) -> tuple[np.ndarray, np.ndarray]:
    """(H,) x of each row's centre and (W,) y of each column's centre, metres."""
    k = np.arange(config.size_px) + 0.5
    return config.range_m - k * config.resolution_m_per_px, config.range_m - k * config.resolution_m_per_px


class AreaBitmap:
    """A world-frame area rasterised once per map (Pillow's polygon fill at `resolution_m`, coarser only
    for maps so large that it would exceed `max_pixels`), so that each frame samples it at its pixel centres
    instead of clipping and filling the polygon again (several ms on a roundabout's)."""

    def __init__(self, area: shapely.Geometry, resolution_m: float = AREA_BITMAP_RESOLUTION_M,
                 max_pixels: int = AREA_BITMAP_MAX_PIXELS):
        x0, y0, x1, y1 = area.bounds
        self.resolution_m = max(resolution_m, math.sqrt((x1 - x0 + 1.0) * (y1 - y0 + 1.0) / max_pixels))
        self.origin = np.array([x0, y0])
        w = int(math.ceil((x1 - x0) / self.resolution_m)) + 1
        h = int(math.ceil((y1 - y0) / self.resolution_m)) + 1
        im = Image.new("L", (w, h))
        draw = ImageDraw.Draw(im)

        def pixels(coords) -> list[tuple[float, float]]:  # row index grows with y here
            return [tuple(p) for p in (np.asarray(coords)[:, :2] - self.origin) / self.resolution_m - 0.5]

        for poly in shapely.get_parts(area):
            if isinstance(poly, shapely.Polygon):
                draw.polygon(pixels(poly.exterior.coords), fill=255)
                for hole in poly.interiors:
                    draw.polygon(pixels(hole.coords), fill=0)
        self.mask = np.asarray(im) > 0  # (rows: y, cols: x)

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Whether each world point (metres) lies in the area, to the bitmap's resolution."""
        col = np.floor((x - self.origin[0]) / self.resolution_m).astype(np.int64)
        row = np.floor((y - self.origin[1]) / self.resolution_m).astype(np.int64)
        h, w = self.mask.shape
        ok = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        out = np.zeros(x.shape, dtype=bool)
        out[ok] = self.mask[row[ok], col[ok]]
        return out


def scenes_at_ticks(log: EpisodeLog, ticks: Iterable[int], static_map: StaticMap,
                    range_m: float = RasterConfig.range_m, points_per_element: int = 20) -> Iterator[SceneFrame]:
    """What a renderer needs of logged ticks, as `SceneFrame`s: the ego, the agents within `range_m` (per
    axis, the ego's frame) and the map elements clipped to it as the env clips them (the map's geometry is
    prepared once for all the ticks). An episode log keeps no traffic-light states, no history and no
    command: those fields are empty or neutral."""
    route = Route(np.zeros((2, 2)), 0.0)
    builder = SceneBuilder(static_map, route, range_m, points_per_element)
    h = HISTORY_FRAMES
    for tick in ticks:
        box = log.ego_boxes[tick]
        ego = EgoState(float(box[0]), float(box[1]), float(box[2]), float(log.ego_speed_mps[tick]),
                       float(log.ego_acceleration_mps2[tick]), float(log.ego_yaw_rate_radps[tick]), float(box[3]),
                       float(box[4]))
        valid = np.asarray(log.agent_valid[tick], dtype=bool)
        boxes = np.asarray(log.agent_boxes[tick], dtype=np.float64)
        near = valid & (np.abs(world_to_ego(boxes[:, 0:2], ego.xy, ego.yaw_rad)) <= range_m).all(axis=1)
        n = int(near.sum())
        agents = AgentsInRange(log.agent_ids[near], log.agent_classes[near], boxes[near],
                               np.asarray(log.agent_velocities_xy_mps[tick], dtype=np.float64)[near],
                               np.zeros((n, h, 5)), np.zeros((n, h), dtype=bool))
        yield SceneFrame(float(log.time_s[tick]), ego, np.zeros((h, 5)), np.zeros(h), np.zeros(h, dtype=bool), agents,
                         builder.map_in_range(ego, {}), route, float(log.route_progress_m[tick]), Command.STRAIGHT,
                         float(log.speed_limit_mps[tick]), range_m, AgentsSnapshot.empty())


def _in_box(dx: np.ndarray, dy: np.ndarray, yaw: float, length: float, width: float) -> np.ndarray:
    """Whether offsets (dx, dy) from a box's centre (same frame) lie inside the box or on its edge."""
    c, s = math.cos(yaw), math.sin(yaw)
    return (np.abs(c * dx + s * dy) <= 0.5 * length + 1e-9) & (np.abs(-s * dx + c * dy) <= 0.5 * width + 1e-9)


class BevRenderer:
    """Draws `SceneFrame`s of one map. `static_map` gives the drivable area (None: that channel stays 0)."""

    def __init__(self, static_map: StaticMap | None = None, config: RasterConfig = RasterConfig()):
        self.config = config
        self._drivable = None
        if static_map is not None and static_map.drivable_area is not None and not static_map.drivable_area.is_empty:
            self._drivable = AreaBitmap(static_map.drivable_area)
        self._row_x, self._col_y = pixel_centres_ego_m(config)
        self._grid_x, self._grid_y = np.meshgrid(self._row_x, self._col_y, indexing="ij")  # (H, W) pixel centres

    # ------------------------------------------------------------------ raster
    def raster(self, scene: SceneFrame) -> np.ndarray:
        """(len(RASTER_CHANNELS), H, W) uint8 raster of `scene` (module docstring)."""
        n = self.config.size_px
        out = np.zeros((len(RASTER_CHANNELS), n, n), np.uint8)
        ego = scene.ego
        self._draw_agents(out, scene, ego.xy, ego.yaw_rad)
        self._draw_map(out, scene, ego.xy, ego.yaw_rad)
        if self._drivable is not None:
            self._draw_drivable(out[RASTER_CHANNELS.index("drivable_area")], ego.xy, ego.yaw_rad)
        if self.config.visibility:
            out[:, self.occluded(scene)] = 0
        return out

    def occluded(self, scene: SceneFrame) -> np.ndarray:
        """(H, W) bool: the pixels a sensor at the ego's centre cannot see because an agent's box stands
        between them (2-D ray casting: the pixel centre lies behind the box, in the wedge its silhouette
        corners span and beyond the chord between them, and not inside the box itself). A box the ego stands
        in, or one wider than half the view from it, casts no shadow."""
        n = self.config.size_px
        hidden = np.zeros((n, n), dtype=bool)
        boxes = np.asarray(scene.agents.boxes, dtype=np.float64)
        if not len(boxes):
            return hidden
        ego = scene.ego
        local = boxes.copy()
        local[:, 0:2] = world_to_ego(boxes[:, 0:2], ego.xy, ego.yaw_rad)
        local[:, 2] = boxes[:, 2] - ego.yaw_rad
        corners = box_corners(local)  # (N, 4, 2) ego frame
        px, py = self._grid_x, self._grid_y
        for (cx, cy, yaw, length, width), quad in zip(local, corners):
            if _in_box(np.array(-cx), np.array(-cy), yaw, length, width):
                continue  # the sensor is inside this box
            # corner angles about the direction of the box centre: the extreme two are the silhouette
            base = math.atan2(cy, cx)
            rel = wrap_angle(np.arctan2(quad[:, 1], quad[:, 0]) - base)
            if rel.max() - rel.min() >= math.pi:
                continue
            a, b = quad[int(np.argmin(rel))], quad[int(np.argmax(rel))]  # right-hand, then left-hand silhouette
            in_wedge = (a[0] * py - a[1] * px >= 0) & (px * b[1] - py * b[0] >= 0)
            beyond = (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0]) < 0  # not on the sensor's side
            hidden |= in_wedge & beyond & ~_in_box(px - cx, py - cy, yaw, length, width)
        return hidden

    def _draw_agents(self, out: np.ndarray, scene: SceneFrame, ego_xy: np.ndarray, ego_yaw: float) -> None:
        boxes = np.asarray(scene.agents.boxes, dtype=np.float64)
        if not len(boxes):
            return
        centres = world_to_ego(boxes[:, 0:2], ego_xy, ego_yaw)
        yaws = wrap_angle(boxes[:, 2] - ego_yaw)
        n = self.config.size_px
        vehicle, heading = out[RASTER_CHANNELS.index("vehicle")], out[RASTER_CHANNELS.index("vehicle_heading")]
        other = out[RASTER_CHANNELS.index("other_agents")]
        for (cx, cy), yaw, (length, width), cls in zip(centres, yaws, boxes[:, 3:5], scene.agents.classes):
            reach = 0.5 * math.hypot(length, width)
            # the window of pixels whose centres can lie inside the box
            c0, r0 = ego_to_pixel(np.array([cx + reach, cy + reach]), self.config)
            c1, r1 = ego_to_pixel(np.array([cx - reach, cy - reach]), self.config)
            rows = np.arange(max(0, math.floor(r0)), min(n, math.ceil(r1)))
            cols = np.arange(max(0, math.floor(c0)), min(n, math.ceil(c1)))
            if not len(rows) or not len(cols):
                continue
            inside = _in_box(self._row_x[rows][:, None] - cx, self._col_y[cols][None, :] - cy, yaw, length, width)
            rr, cc = np.nonzero(inside)
            rr, cc = rows[rr], cols[cc]
            if int(cls) == AgentClass.VEHICLE:
                vehicle[rr, cc] = 255
                heading[rr, cc] = np.uint8(1 + round((yaw + math.pi) / (2 * math.pi) * 254))
            else:
                other[rr, cc] = 255

    def _draw_map(self, out: np.ndarray, scene: SceneFrame, ego_xy: np.ndarray, ego_yaw: float) -> None:
        elements = scene.map_elements
        if not len(elements.types):
            return
        n = self.config.size_px
        pixels = ego_to_pixel(world_to_ego(elements.points_xy_m, ego_xy, ego_yaw), self.config) - 0.5
        planes = {name: Image.new("L", (n, n)) for name in (*CHANNEL_OF_MAP_TYPE.values(), "traffic_light")}
        draws = {name: ImageDraw.Draw(im) for name, im in planes.items()}
        for kind, line, light in zip(elements.types, pixels, elements.traffic_lights):
            kind = MapElementType(int(kind))
            pts = line.ravel().tolist()  # a flat x0, y0, x1, y1, ... sequence: Pillow's fastest input
            draws[CHANNEL_OF_MAP_TYPE[kind]].line(pts, fill=255, width=1)
            if kind == MapElementType.CENTERLINE and int(light) in LIGHT_VALUE:
                draws["traffic_light"].line(pts, fill=LIGHT_VALUE[TrafficLight(int(light))], width=1)
        for name, im in planes.items():
            out[RASTER_CHANNELS.index(name)] = np.asarray(im)

    def _draw_drivable(self, plane: np.ndarray, ego_xy: np.ndarray, ego_yaw: float) -> None:
        c, s = math.cos(ego_yaw), math.sin(ego_yaw)
        x = ego_xy[0] + c * self._grid_x - s * self._grid_y
        y = ego_xy[1] + s * self._grid_x + c * self._grid_y
        plane[self._drivable.contains(x, y)] = 255

    # ------------------------------------------------------------------ colour
    def rgb(self, scene: SceneFrame, plan_ego_m: np.ndarray | None = None, scale: int = 4) -> np.ndarray:
        """(H * scale, W * scale, 3) uint8 picture: drivable area, lanes, agents (vehicles blue, other classes
        orange), traffic lights on their lanes, the ego (green) and its plan (magenta), upscaled `scale` times.
        Pedestrians (yellow) and cyclists (cyan) are also marked by a dot of `scale` pixels' radius at their
        centre: a box under a pixel wide covers no pixel centre of the raster, so it would not show."""
        raster = self.raster(scene)
        ch = {name: raster[i] for i, name in enumerate(RASTER_CHANNELS)}
        img = np.full(raster.shape[1:] + (3,), 30, np.uint8)
        paint = (("drivable_area", (70, 70, 70)), ("boundary", (230, 230, 230)), ("divider", (160, 160, 160)),
                 ("centerline", (90, 120, 170)), ("crossing", (200, 200, 120)), ("vehicle", (80, 160, 255)),
                 ("other_agents", (255, 170, 60)))
        for name, colour in paint:
            img[ch[name] > 0] = colour
        for value, colour in ((64, (60, 200, 60)), (128, (230, 200, 40)), (255, (230, 50, 50))):
            img[ch["traffic_light"] == value] = colour
        big = Image.fromarray(img).resize((img.shape[1] * scale, img.shape[0] * scale), Image.NEAREST)
        draw = ImageDraw.Draw(big)
        if plan_ego_m is not None and len(plan_ego_m):
            pts = ego_to_pixel(np.concatenate([np.zeros((1, 2)), np.asarray(plan_ego_m)[:, :2]]), self.config) * scale
            draw.line([tuple(p) for p in pts], fill=(255, 80, 200), width=max(1, scale // 2))
            for p in pts[1:]:
                draw.ellipse([p[0] - scale, p[1] - scale, p[0] + scale, p[1] + scale], fill=(255, 80, 200))
        boxes = np.asarray(scene.agents.boxes, dtype=np.float64).reshape(-1, 5)
        for cls, colour in ((AgentClass.PEDESTRIAN, VRU_MARKER_COLOURS[AgentClass.PEDESTRIAN]),
                            (AgentClass.CYCLIST, VRU_MARKER_COLOURS[AgentClass.CYCLIST])):
            centres = boxes[np.asarray(scene.agents.classes) == cls, 0:2]
            if not len(centres):
                continue
            for p in ego_to_pixel(world_to_ego(centres, scene.ego.xy, scene.ego.yaw_rad), self.config) * scale:
                draw.ellipse([p[0] - scale, p[1] - scale, p[0] + scale, p[1] + scale], fill=colour)
        ego = scene.ego  # over the plan and the markers
        corners = box_corners(np.array([0.0, 0.0, 0.0, ego.length_m, ego.width_m]))  # the ego frame's origin
        draw.polygon([tuple(p) for p in ego_to_pixel(corners, self.config) * scale], fill=(60, 220, 120))
        return np.asarray(big)
