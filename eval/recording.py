"""Episode recordings for the rerun viewer: one `.rrd` file per closed-loop episode.

`record_episode` turns an `EpisodeLog` (plus the static map and, optionally, the policy's plans)
into a rerun recording on a single duration timeline `time` (seconds since the episode start, the
log's own clock). Entity layout (world frame, metres, z up; boxes are 1.5 m tall, map at z = 0):

    world/map/<centerline|divider|boundary|crossing>  LineStrips3D, static, coloured by type
    world/map/drivable_area                           LineStrips3D, static: polygon outlines
    world/ego                                         Boxes3D per tick (red while colliding)
    world/agents                                      Boxes3D per tick; label = agent id,
                                                      class id = AgentClass (annotation context)
    world/plan, world/plan/waypoints                  LineStrips3D / Points3D per planning step
    world/predictions                                 LineStrips3D per planning step, one strip
                                                      per agent and mode, alpha = mode score
    world/collisions                                  Points3D: red markers, cumulative
    bev                                               EncodedImage (JPEG) per planning step: the
                                                      ego-centred bird's-eye view (`envs.render`)
                                                      with the plan
    events                                            TextLog: collision and red-light onsets
    episode                                           TextDocument, static: a short summary
    metrics/speed/{ego,limit}_mps, metrics/accel/{lon,lat}_mps2, metrics/jerk_mps3,
    metrics/yaw_rate_radps, metrics/route_progress_m,
    metrics/safety/{nearest_gap_m,ttc_s,collision}    Scalars per tick (NaN where undefined)

Everything time-varying goes through `send_columns` (one call per entity), which is fast and adds
no wall-clock `log_time` timeline. The recording uses its own `RecordingStream`, never the global
one, and needs no viewer or network.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import uuid
from collections import defaultdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import shapely

from envs.episode_log import EpisodeLog
from envs.geometry import box_corners, ego_to_world
from envs.render import BevRenderer, scenes_at_ticks
from envs.scene import AgentClass, MapElementType, StaticMap
from envs.trajectory import PlannedTrajectory
from eval.metrics.closed_loop.comfort import Comfort
from eval.metrics.closed_loop.common import ego_agent_overlaps
from eval.metrics.closed_loop.ttc import TimeToCollision

APPLICATION_ID = "sparsead"
TIMELINE = "time"  # duration timeline, seconds
BOX_HEIGHT_M = 1.5
DRAW_Z_M = 0.2  # plans and predictions float this high, above the map lines
DEFAULT_PLAN_PERIOD_S = 0.5  # the scenarios' default plan_hz = 2; pass plan_times_s otherwise
BEV_SCALE = 2  # the bird's-eye view at 2 x 128 pixels
BEV_JPEG_QUALITY = 85

_MAP_STYLE: dict[MapElementType, tuple[tuple[int, int, int], float]] = {  # colour, line radius m
    MapElementType.CENTERLINE: ((80, 110, 150), 0.05),
    MapElementType.DIVIDER: ((190, 190, 190), 0.08),
    MapElementType.BOUNDARY: ((245, 245, 245), 0.15),
    MapElementType.CROSSING: ((235, 200, 40), 0.10),
}
_DRIVABLE_COLOUR = (70, 100, 70)
_CLASS_COLOUR = {
    AgentClass.VEHICLE: (70, 140, 255),
    AgentClass.PEDESTRIAN: (255, 160, 40),
    AgentClass.CYCLIST: (180, 90, 230),
    AgentClass.STATIC: (150, 150, 150),
}
_EGO_COLOUR = (40, 210, 90)
_COLLISION_COLOUR = (255, 30, 30)
_PLAN_COLOUR = (40, 255, 140)
_PREDICTION_COLOUR = (255, 200, 60)


class RecordingError(RuntimeError):
    """A recording could not be written or read; the message names the file."""


class ViewerUnavailableError(RecordingError):
    """No rerun viewer can be started here; the recording itself is fine."""


# ------------------------------------------------------------------------------------------------
def record_episode(
    path: str | Path,
    log: EpisodeLog,
    static_map: StaticMap,
    plans: Sequence[PlannedTrajectory] | None = None,
    plan_times_s: Sequence[float] | np.ndarray | None = None,
    title: str = "",
) -> Path:
    """Write one episode to the `.rrd` file `path` (parents created) and return its path.

    `plans[k]` is the plan made at `plan_times_s[k]` (seconds on the log's clock); its ego-frame
    waypoints and predictions are placed in the world with the logged ego pose of the nearest tick.
    Without `plan_times_s` the plans are taken to be `DEFAULT_PLAN_PERIOD_S` apart from the first
    tick (the default 2 Hz planning); pass the times for any other rate.
    The file is written under a temporary name and renamed, so the final name never holds a partial
    recording.
    """
    path = Path(path)
    if path.suffix != ".rrd":
        raise RecordingError(f"recording path must end in .rrd, got {str(path)!r}")
    if log.num_ticks == 0:
        raise RecordingError(f"cannot record {path}: the episode log has no ticks")
    plans = list(plans or [])
    times = _plan_times(log, len(plans), plan_times_s)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RecordingError(f"cannot write recording {path}: {err}") from err
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")

    rec = rr.RecordingStream(application_id=APPLICATION_ID, recording_id=uuid.uuid4().hex)
    if not rr.is_enabled(rec):
        raise RecordingError(f"cannot write recording {path}: rerun logging is disabled (RERUN=off?)")
    try:
        rec.save(tmp, default_blueprint=_blueprint())
        if title:
            rec.send_recording_name(title)
        _log_static(rec, log, static_map, title)
        _log_ticks(rec, log)
        _log_plans(rec, log, plans, times)
        _log_bev(rec, log, static_map, plans, times)
        rec.flush()
        rec.disconnect()  # closes the file and writes its footer
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise RecordingError(f"rerun wrote nothing to {tmp}")
        os.replace(tmp, path)
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, (RecordingError, KeyboardInterrupt, SystemExit)):
            raise
        raise RecordingError(f"cannot write recording {path}: {type(err).__name__}: {err}") from err
    return path


def plan_times_for(log: EpisodeLog, num_plans: int, ticks_per_plan: int) -> np.ndarray:
    """(num_plans,) times, s, of the planning steps of an episode planned every `ticks_per_plan`."""
    return log.time_s[0] + np.arange(num_plans) * ticks_per_plan * log.dt_s


def _plan_times(log: EpisodeLog, num_plans: int, plan_times_s) -> np.ndarray:
    if plan_times_s is None:
        times = log.time_s[0] + DEFAULT_PLAN_PERIOD_S * np.arange(num_plans)
    else:
        times = np.asarray(plan_times_s, dtype=np.float64).reshape(-1)
        if len(times) != num_plans:
            raise RecordingError(f"got {num_plans} plans but {len(times)} plan times")
    late = times > log.time_s[-1] + 0.5 * log.dt_s
    if late.any():
        raise RecordingError(
            f"plan time {times[late][0]:.2f} s is after the last logged tick ({log.time_s[-1]:.2f} s); "
            "pass plan_times_s for a planning rate other than 2 Hz"
        )
    return times


# ------------------------------------------------------------------------------------------------
def _blueprint() -> rrb.Blueprint:
    """Scene on the left (camera follows the ego), metric plots and events on the right."""
    plots = [
        rrb.TimeSeriesView(origin="metrics/speed", name="speed, m/s"),
        rrb.TimeSeriesView(origin="metrics/accel", name="acceleration, m/s²"),
        rrb.TimeSeriesView(origin="metrics", contents=["metrics/jerk_mps3", "metrics/yaw_rate_radps"],
                           name="jerk m/s³, yaw rate rad/s"),
        rrb.TimeSeriesView(origin="metrics/safety", name="gap m, TTC s, collision"),
        rrb.TimeSeriesView(origin="metrics/route_progress_m", name="route progress, m"),
        rrb.TextLogView(origin="events", name="events"),
    ]
    scene = rrb.Spatial3DView(origin="world", name="scene",
                              eye_controls=rrb.EyeControls3D(tracking_entity="world/ego"))
    bev = rrb.Spatial2DView(origin="bev", name="bird's-eye view (ego up)")
    return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(scene, bev, row_shares=[3, 2]), rrb.Vertical(*plots),
                                        column_shares=[3, 2]), collapse_panels=True)


def _log_static(rec: rr.RecordingStream, log: EpisodeLog, static_map: StaticMap, title: str) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    by_type: dict[MapElementType, list[np.ndarray]] = defaultdict(list)
    for line in static_map.polylines:
        if len(line.points_xy_m) >= 2:
            by_type[MapElementType(line.element_type)].append(_lift(line.points_xy_m, 0.0))
    for element_type, strips in by_type.items():
        colour, radius = _MAP_STYLE[element_type]
        rec.log(f"world/map/{element_type.name.lower()}",
                rr.LineStrips3D(strips, colors=colour, radii=radius), static=True)
    outlines = _outlines(static_map.drivable_area)
    if outlines:
        rec.log("world/map/drivable_area", rr.LineStrips3D(outlines, colors=_DRIVABLE_COLOUR, radii=0.05),
                static=True)
    rec.log("world/agents", rr.AnnotationContext(
        [rr.AnnotationInfo(id=int(c), label=c.name.lower(), color=_CLASS_COLOUR[c]) for c in AgentClass]), static=True)
    overlaps = ego_agent_overlaps(log)
    summary = [
        f"# {title or 'episode'}",
        f"- ticks: {log.num_ticks} at {log.dt_s:g} s ({log.duration_s:.1f} s)",
        f"- route progress: {log.route_progress_m[-1]:.1f} of {log.route_length_m:.1f} m",
        f"- agents seen: {len(log.agent_ids)}",
        f"- ticks in collision: {int(overlaps.any(axis=1).sum())}",
    ]
    rec.log("episode", rr.TextDocument("\n".join(summary), media_type=rr.MediaType.MARKDOWN), static=True)


def _log_ticks(rec: rr.RecordingStream, log: EpisodeLog) -> None:
    time_col = [rr.TimeColumn(TIMELINE, duration=log.time_s)]
    overlaps = ego_agent_overlaps(log)  # (T, N): the metrics' own collision test
    colliding = overlaps.any(axis=1)

    ego_colours = np.where(colliding[:, None], _COLLISION_COLOUR, _EGO_COLOUR).astype(np.uint8)
    rec.send_columns("world/ego", time_col, rr.Boxes3D.columns(
        **_box_columns(log.ego_boxes), colors=ego_colours, labels=["ego"] * log.num_ticks))

    ticks, slots = np.nonzero(log.agent_valid)  # row-major: grouped by tick, in time order
    classes = log.agent_classes[slots]
    colours = np.array([_CLASS_COLOUR.get(AgentClass(c), (150, 150, 150)) for c in range(len(AgentClass))],
                       dtype=np.uint8)[np.clip(classes, 0, len(AgentClass) - 1)]
    colours[overlaps[ticks, slots]] = _COLLISION_COLOUR
    rec.send_columns("world/agents", time_col, rr.Boxes3D.columns(
        **_box_columns(log.agent_boxes[ticks, slots]), colors=colours,
        labels=log.agent_ids[slots].astype(str).tolist(), class_ids=classes,
    ).partition(log.agent_valid.sum(axis=1)))

    _log_events(rec, log, overlaps)
    for name, values in _metric_series(log, overlaps).items():
        rec.send_columns(f"metrics/{name}", time_col, rr.Scalars.columns(scalars=values))


def _log_events(rec: rr.RecordingStream, log: EpisodeLog, overlaps: np.ndarray) -> None:
    """Collision onsets (an agent starts overlapping the ego) and red-light onsets."""
    onset = overlaps & ~np.vstack([np.zeros((1, overlaps.shape[1]), bool), overlaps[:-1]])
    events: list[tuple[int, str, str]] = []  # tick, level, text
    marker_ticks, markers = [], []
    for t, j in zip(*np.nonzero(onset)):
        agent_id = int(log.agent_ids[j])
        events.append((t, "ERROR", f"collision with {AgentClass(int(log.agent_classes[j])).name.lower()} "
                                   f"{agent_id} at t={log.time_s[t]:.2f} s, ego speed {log.ego_speed_mps[t]:.1f} m/s"))
        marker_ticks.append(t)
        markers.append(0.5 * (log.ego_boxes[t, :2] + log.agent_boxes[t, j, :2]))  # about the contact point
    red = log.ran_red_light & ~np.concatenate([[False], log.ran_red_light[:-1]])
    events += [(t, "WARN", f"ran a red light at t={log.time_s[t]:.2f} s") for t in np.flatnonzero(red)]
    if events:
        events.sort(key=lambda e: e[0])
        rec.send_columns("events", [rr.TimeColumn(TIMELINE, duration=log.time_s[[e[0] for e in events]])],
                         rr.TextLog.columns(text=[e[2] for e in events], level=[e[1] for e in events]))
    if markers:
        # Each row repeats the earlier markers so that every collision stays marked once it happened.
        ticks = np.unique(marker_ticks)
        counts = np.array([np.sum(np.array(marker_ticks) <= t) for t in ticks])
        points = np.concatenate([_lift(np.array(markers[:n]), BOX_HEIGHT_M) for n in counts])
        labels = [f"collision {i + 1}" for n in counts for i in range(n)]
        rec.send_columns("world/collisions", [rr.TimeColumn(TIMELINE, duration=log.time_s[ticks])],
                         rr.Points3D.columns(positions=points, radii=np.full(len(points), 1.2, np.float32),
                                             colors=_tile(_COLLISION_COLOUR, len(points)),
                                             labels=labels).partition(counts))


def _metric_series(log: EpisodeLog, overlaps: np.ndarray) -> dict[str, np.ndarray]:
    """(T,) series per entity name below `metrics/`, NaN where undefined."""
    nan = np.full(log.num_ticks, np.nan)
    kin = Comfort().kinematics(log)  # Savitzky-Golay series, as the comfort metric sees them
    ttc = TimeToCollision()
    return {
        "speed/ego_mps": log.ego_speed_mps,
        "speed/limit_mps": np.where(np.isfinite(log.speed_limit_mps), log.speed_limit_mps, np.nan),
        "accel/lon_mps2": log.ego_acceleration_mps2,
        "accel/lat_mps2": kin["lat_acceleration"] if len(kin["lat_acceleration"]) else nan,
        "jerk_mps3": kin["jerk"] if len(kin["jerk"]) else nan,
        "yaw_rate_radps": log.ego_yaw_rate_radps,
        "route_progress_m": log.route_progress_m,
        "safety/nearest_gap_m": _nearest_gap_m(log),
        # Capped at the horizon: a flat line at 3 s means no conflict projected.
        "safety/ttc_s": np.minimum(ttc.compute(log).ttc_s_per_tick, ttc.horizon_s),
        "safety/collision": overlaps.any(axis=1).astype(np.float64),
    }


def _nearest_gap_m(log: EpisodeLog) -> np.ndarray:
    """(T,) least distance between the ego box and any valid agent box, m (0 when touching)."""
    gap = np.full(log.num_ticks, np.inf)
    ticks, slots = np.nonzero(log.agent_valid)
    if len(ticks):
        ego = shapely.polygons(box_corners(log.ego_boxes))
        agents = shapely.polygons(box_corners(log.agent_boxes[ticks, slots]))
        np.minimum.at(gap, ticks, shapely.distance(ego[ticks], agents))
    return np.where(np.isfinite(gap), gap, np.nan)


def _log_plans(rec: rr.RecordingStream, log: EpisodeLog, plans: list[PlannedTrajectory], times: np.ndarray) -> None:
    if not plans:
        return
    ticks = np.abs(log.time_s[None, :] - times[:, None]).argmin(axis=1)
    time_col = [rr.TimeColumn(TIMELINE, duration=times)]
    strips, waypoints, pred_strips, pred_colours, pred_counts = [], [], [], [], []
    for plan, t in zip(plans, ticks):
        xy, yaw = log.ego_boxes[t, :2], float(log.ego_boxes[t, 2])
        world = ego_to_world(plan.waypoints_xy_m, xy, yaw)
        strips.append(_lift(np.vstack([xy, world]), DRAW_Z_M))  # from the ego centre on
        waypoints.append(_lift(world, DRAW_Z_M))
        p = plan.predictions
        n = 0 if p is None else len(p.agent_ids)
        if n:
            trajectories = ego_to_world(np.asarray(p.trajectories_xy_m, np.float64), xy, yaw)  # (N, M, S, 2)
            pred_strips += [_lift(s, DRAW_Z_M) for s in trajectories.reshape(-1, *trajectories.shape[-2:])]
            alpha = (60 + 195 * np.clip(np.asarray(p.mode_scores, np.float64).reshape(-1), 0, 1)).astype(np.uint8)
            pred_colours.append(np.column_stack([_tile(_PREDICTION_COLOUR, len(alpha)), alpha]))
        pred_counts.append(n * (0 if p is None else p.trajectories_xy_m.shape[1]))
    rec.send_columns("world/plan", time_col, rr.LineStrips3D.columns(
        strips=strips, colors=_tile(_PLAN_COLOUR, len(strips)),
        radii=np.full(len(strips), 0.12, np.float32)))
    rec.send_columns("world/plan/waypoints", time_col, rr.Points3D.columns(
        positions=np.concatenate(waypoints), radii=np.full(sum(map(len, waypoints)), 0.25, np.float32),
        colors=_tile(_PLAN_COLOUR, sum(map(len, waypoints))),
    ).partition([len(w) for w in waypoints]))
    if pred_strips:
        # Plans without predictions get an empty row, so stale predictions do not linger.
        rec.send_columns("world/predictions", time_col, rr.LineStrips3D.columns(
            strips=pred_strips, colors=np.concatenate(pred_colours), radii=np.full(len(pred_strips), 0.06, np.float32),
        ).partition(pred_counts))


def _log_bev(rec: rr.RecordingStream, log: EpisodeLog, static_map: StaticMap, plans: list[PlannedTrajectory],
             times: np.ndarray) -> None:
    """The bird's-eye view at every planning step (every `DEFAULT_PLAN_PERIOD_S` without plans), JPEG-compressed:
    a 128 x 128 picture per step, tens of kB per episode."""
    if not len(times):
        times = np.arange(log.time_s[0], log.time_s[-1] + 1e-9, DEFAULT_PLAN_PERIOD_S)
    renderer = BevRenderer(static_map)
    ticks = np.abs(log.time_s[None, :] - np.asarray(times)[:, None]).argmin(axis=1)
    for k, (t, scene) in enumerate(zip(times, scenes_at_ticks(log, ticks.tolist(), static_map))):
        plan = plans[k].waypoints_xy_m if k < len(plans) else None
        picture = renderer.rgb(scene, plan, scale=BEV_SCALE)
        rec.set_time(TIMELINE, duration=float(t))
        rec.log("bev", rr.Image(picture).compress(jpeg_quality=BEV_JPEG_QUALITY))


def _box_columns(boxes: np.ndarray) -> dict[str, np.ndarray]:
    """(K, 5) boxes -> Boxes3D centers, half sizes and yaw quaternions (x, y, z, w)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    k = len(boxes)
    half_height = np.full(k, BOX_HEIGHT_M / 2)
    quaternions = np.zeros((k, 4))
    quaternions[:, 2], quaternions[:, 3] = np.sin(boxes[:, 2] / 2), np.cos(boxes[:, 2] / 2)
    return {
        "centers": np.column_stack([boxes[:, 0], boxes[:, 1], half_height]),
        "half_sizes": np.column_stack([boxes[:, 3] / 2, boxes[:, 4] / 2, half_height]),
        "quaternions": quaternions,
    }


def _tile(colour: tuple[int, int, int], count: int) -> np.ndarray:
    """(count, 3) uint8 RGB rows."""
    return np.tile(np.array(colour, np.uint8), (count, 1))


def _lift(points_xy: np.ndarray, z: float) -> np.ndarray:
    """(K, 2) -> (K, 3) at height z."""
    points_xy = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    return np.column_stack([points_xy, np.full(len(points_xy), z)])


def _outlines(area: shapely.Geometry) -> list[np.ndarray]:
    """Exterior and hole rings of every polygon of `area`, as (K, 3) strips."""
    rings = []
    for polygon in getattr(area, "geoms", [area]):
        if isinstance(polygon, shapely.Polygon) and not polygon.is_empty:
            for ring in (polygon.exterior, *polygon.interiors):
                rings.append(_lift(np.asarray(ring.coords)[:, :2], 0.0))
    return rings


# ------------------------------------------------------------------------------------------------
def read_back_summary(path: str | Path) -> dict[str, Any]:
    """Read a recording with the rerun SDK and summarise it.

    Returns {"application_id", "recording_id", "num_frames" (distinct `time` values),
    "time_range_s" (first, last), "entities": {entity path without the leading "/":
    {"static" (no temporal data), "rows" (static rows included), "frames" (distinct times),
    "components"}}, "events": [(time_s, level, text), ...] from every TextLog}.
    Rerun's internal entities (`__properties`, ...) are left out.
    """
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recording at {path}")
    try:
        reader = RrdReader(path)
        stores = reader.recordings()
        if not stores:
            raise RecordingError(f"{path} holds no rerun recording")
        chunks = list(reader.stream(store=stores[0]))
    except RecordingError:
        raise
    except Exception as err:
        raise RecordingError(f"{path} is not a readable rerun recording: {err}") from err

    entities: dict[str, dict[str, Any]] = {}
    frame_ns: dict[str, set[int]] = defaultdict(set)
    events: list[tuple[float, str, str]] = []
    for chunk in chunks:
        name = chunk.entity_path.lstrip("/")
        if name.startswith("__"):
            continue
        batch = chunk.to_record_batch()
        entry = entities.setdefault(name, {"static": True, "rows": 0, "frames": 0, "components": set()})
        entry["static"] &= chunk.is_static  # static only if no chunk of it is on a timeline
        entry["rows"] += chunk.num_rows
        entry["components"].update(c for c in batch.schema.names if ":" in c)
        if TIMELINE in batch.schema.names:
            times = batch.column(TIMELINE).cast("int64").to_pylist()
            frame_ns[name].update(times)
            if "TextLog:text" in batch.schema.names:
                texts = batch.column("TextLog:text").to_pylist()
                levels = batch.column("TextLog:level").to_pylist() if "TextLog:level" in batch.schema.names else None
                for i, (t_ns, text) in enumerate(zip(times, texts)):
                    for k, line in enumerate(text or []):
                        events.append((t_ns / 1e9, (levels[i] or [""])[k] if levels else "", line))
    for name, entry in entities.items():
        entry["frames"] = len(frame_ns[name])
        entry["components"] = sorted(entry["components"])
    all_ns = set().union(*frame_ns.values()) if frame_ns else set()
    return {
        "application_id": stores[0].application_id,
        "recording_id": stores[0].recording_id,
        "num_frames": len(all_ns),
        "time_range_s": (min(all_ns) / 1e9, max(all_ns) / 1e9) if all_ns else (float("nan"), float("nan")),
        "entities": entities,
        "events": sorted(events),
    }


def viewer_command() -> list[str] | None:
    """The command that starts this environment's rerun viewer, or None if there is none."""
    sibling = Path(sys.executable).with_name("rerun")  # the venv's own, same version as the SDK
    if sibling.is_file() and os.access(sibling, os.X_OK):
        return [str(sibling)]
    if importlib.util.find_spec("rerun_cli") is not None:  # ships the viewer binary with rerun-sdk
        return [sys.executable, "-m", "rerun"]
    found = shutil.which("rerun")  # last resort: may be another version than the SDK
    return [found] if found else None


def view(path: str | Path) -> None:
    """Open a recording in the rerun viewer and wait until the viewer is closed.

    Raises FileNotFoundError / RecordingError for a missing or unreadable file, and
    ViewerUnavailableError where no viewer can start (no rerun executable, or no display).
    """
    path = Path(path)
    read_back_summary(path)  # a clear error for a missing or broken file before any viewer starts
    where_else = (
        f"The recording {path} is fine: open it on a machine with a display with `rerun {path.name}` "
        f"(pip install 'rerun-sdk=={rr.__version__}'), or serve it to a browser from here with "
        f"`rerun --serve-web {path}`, or open it in the web viewer at https://app.rerun.io/version/{rr.__version__}/."
    )
    command = viewer_command()
    if command is None:
        raise ViewerUnavailableError(f"no rerun viewer is installed here. {where_else}")
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewerUnavailableError(f"no display here (DISPLAY and WAYLAND_DISPLAY are unset). {where_else}")
    try:
        result = subprocess.run([*command, str(path)], check=False)
    except OSError as err:
        raise ViewerUnavailableError(f"the rerun viewer did not start ({err}). {where_else}") from err
    if result.returncode != 0:
        raise ViewerUnavailableError(f"the rerun viewer exited with status {result.returncode}. {where_else}")
