"""NAVSIM v2's extended PDM score (EPDMS) of one pseudo-simulated plan, with NAVSIM's human filter.

    EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16

(NAVSIM v2.2: `pdm_scorer.py` and `run_pdm_score_one_stage.compute_final_scores`, autonomousvision/navsim
d34764b9). Where EC is undefined (the episode's first scored frame, or one after an unscored frame) EC and its
weight are left out, so the sum is divided by 14, as NAVSIM does with a NaN EC.

The terms, on the stretch `eval.pseudo_sim.simulate_plan` makes of a plan (our choices in `EPDMS_CHOICES`):
- NC, DAC, TTC: the closed-loop units, exactly as in PDMS (NAVSIM v2's NC and TTC differ slightly: `EPDMS_CHOICES`);
- DDC: the closed-loop driving-direction unit (distance against the lane's direction in any 1 s window:
  <= 2 m -> 1, <= 6 m -> 0.5, else 0) with the lane under the simulated ego taken from the map below;
- TLC: 0 when the ego's front crosses a stop line on red: the end of the route's centreline lit red at that
  tick where a junction's own (short, signalised) lane starts (NAVSIM: the ego polygon meets a red lane
  connector); checked against SUMO's own red-light flag on logged drives (`red_light_crossings`);
- EP: NAVSIM v2.2's rule: p / max(p * NC * DAC * DDC * TLC, reference), clipped to [0, 1], when that maximum
  exceeds 5 m, else 1; p is the progress clipped at 0, the reference the expert's logged drive;
- LK: 0 when the ego's centre stays more than 0.5 m from the route's centreline for 2 s in a row;
- HC: comfort (the closed-loop bounds and filter) of the logged past 1.5 s followed by the stretch;
- EC: the plan against the previous frame's over the time both cover: the RMS differences of acceleration
  magnitude, jerk, yaw rate and yaw acceleration within 0.7 m/s^2, 0.5 m/s^3, 0.1 rad/s and 0.1 rad/s^2.

The human filter (NAVSIM v2, as fixed upstream for issue #151 so that it reaches the score): the logged
expert's own drive over the same stretch is scored by the same terms, and every term it scores 0 on is set to 1
for the plan before the score is formed (the human is scored only on the terms the plan fails: a term at 1 has
nothing to drop). EP and HC are 1 for the human by construction (NAVSIM scores it with no history against
itself) and EC is never filtered. `epdms_unfiltered` keeps the score without the filter.

The map comes from the episode's logged observations: the step at tick t reads the frame at or before t (its
centrelines, their traffic-light states and the route ahead, moved to the world frame by that frame's logged
ego pose), so lights change as logged and the map follows the stretch beyond one frame's range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import shapely

from envs.episode_log import EpisodeLog
from envs.geometry import ego_to_world, polyline_arclength, wrap_angle
from envs.lanes import LaneLocator
from envs.observation import ObservationConfig
from envs.scene import MapElementType, MapPolyline, StaticMap, TrafficLight
from eval.metrics.closed_loop import Comfort, DrivableAreaCompliance, NoAtFaultCollisions, TimeToCollision
from eval.metrics.closed_loop.driving_direction import DrivingDirectionCompliance
from eval.metrics.spec import Column, MetricSpec

MULTIPLIERS = ("nc", "dac", "ddc", "tlc")
WEIGHTS = {"ep": 5.0, "ttc": 5.0, "lk": 2.0, "hc": 2.0, "ec": 2.0}  # NAVSIM v2 (pdm_scorer.yaml)
EPDMS_TERMS = (*MULTIPLIERS, *WEIGHTS)
HUMAN_FILTERED = ("nc", "dac", "ddc", "tlc", "ttc", "lk")  # the terms the human can score 0 on

PROGRESS_DISTANCE_THRESHOLD_M = 5.0  # NAVSIM's small-progress rule
LANE_HALF_WIDTH_M = 1.75  # the observation carries no lane widths: a lane's strip is its centreline +- this
LANE_KEEPING_DEVIATION_M = 0.5  # NAVSIM v2
LANE_KEEPING_WINDOW_S = 2.0  # NAVSIM v2
HISTORY_S = 1.5  # NAVSIM v2's history comfort: the logged past this long before the frame
EC_BOUNDS = {"acceleration": 0.7, "jerk": 0.5, "yaw_rate": 0.1, "yaw_acceleration": 0.1}  # RMS: m/s^2, m/s^3, rad/s, rad/s^2
EC_MAX_GAP_S = 0.55  # NAVSIM: consecutive frames at most this far apart are compared
STOP_LINE_JOIN_M = 0.5  # a junction lane starting this close to a red lane's end makes that end a stop line
JUNCTION_LANE_MAX_M = 40.0  # a signalised lane at most this long is a junction's own (SUMO's internal lanes)
STOP_LINE_HEADING_RAD = math.pi / 4  # the ego crosses a stop line heading along its lane within this
STOP_LINE_APPROACH_M = 5.0  # ... and came along the lane's last this many metres
ROUTE_LANE_M = 0.5  # a lane whose end and approach lie this close to the route is the route's
RANGE_EDGE_MARGIN_M = 1.0  # a centreline ending this close to the observation's range was cut there: no stop line

EPDMS_CHOICES = {
    "formula": "EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16 per frame (NAVSIM v2.2), "
               "/ 14 without EC where it is undefined (an episode's first scored frame); the episode's mean over "
               "its scored frames",
    "human_filter": "on: a term the expert's logged drive over the same stretch scores 0 on is 1 for the plan, and "
                    "the score is formed from the filtered terms (NAVSIM after the fix of issue #151; before it the "
                    "filter reached only the reported sub-scores); EP, HC and EC never filtered; epdms_unfiltered "
                    "without it",
    "horizon_s": "the plan's 3 s at the simulator rate (NAVSIM 4 s at 0.1 s)",
    "nc_ttc": "as PDMS's: the closed-loop units on the whole stretch, agents overlapping the ego at the frame's tick "
              "ignored; NAVSIM v2 no longer ignores them (its collided-track list is reset when the observation is "
              "rebuilt) and checks TTC only at its steps 0-31 of 40 (its projection looks 0.9 s ahead, "
              "40 - 9 steps)",
    "map": "from the logged observations: each tick reads the frame at or before it (centrelines, light states, "
           "route ahead) in the world frame; lanes are their centreline +- "
           f"{LANE_HALF_WIDTH_M:g} m (the observation has no widths)",
    "ddc": "the closed-loop unit (against the lane direction, 1 s windows, 2 m / 6 m) on the lane under the ego's "
           "centre; NAVSIM: progress off the route's lanes in ~1.1 s windows",
    "tlc": "0 if the ego's front (centre + half its length) crosses, on red, a junction's entry on the route: the "
           "end of a red-lit route centreline from which a signalised lane of at most "
           f"{JUNCTION_LANE_MAX_M:g} m starts (the observation does not mark junction lanes), heading along it (within "
           f"{math.degrees(STOP_LINE_HEADING_RAD):g} deg) and along its last {STOP_LINE_APPROACH_M:g} m; SUMO's "
           "'s' (pass after a stop) shows as red; NAVSIM: the ego polygon meets a red lane connector",
    "ep": f"v2.2: clip(p / max(p * NC * DAC * DDC * TLC, ref), 0, 1) if that max > {PROGRESS_DISTANCE_THRESHOLD_M:g} m "
          "else 1; p clipped at 0; ref the expert's logged drive (NAVSIM: PDM-Closed)",
    "lk": f"0 if the ego's centre is > {LANE_KEEPING_DEVIATION_M:g} m from the route's centreline for "
          f"{LANE_KEEPING_WINDOW_S:g} s in a row (the route's ends extended); no intersection exemption (our maps "
          "mark no intersection areas; NAVSIM skips steps inside one)",
    "hc": f"the closed-loop comfort unit (nuPlan bounds, Savitzky-Golay 15 ticks) on the logged past {HISTORY_S:g} s "
          "+ the stretch (NAVSIM v2's windows are 8 / 15 / 5 / 5 ticks)",
    "ec": "RMS differences over the overlap of this frame's stretch and the previous frame's (2.5 s) of the comfort "
          "unit's acceleration magnitude, jerk, yaw rate and yaw acceleration, each slice filtered on its own; "
          "bounds 0.7 / 0.5 / 0.1 / 0.1 (NAVSIM's; its filter windows differ)",
}

TERM_TITLES = {"nc": "NC", "dac": "DAC", "ddc": "DDC", "tlc": "TLC", "ep": "EP", "ttc": "TTC", "lk": "LK", "hc": "HC",
               "ec": "EC"}
SPEC = MetricSpec(
    name="epdms",
    tier="pseudo_simulation",
    columns=(Column("epdms", "EPDMS"), Column("epdms_unfiltered", "no filter"),
             *(Column(f"epdms_{t}", TERM_TITLES[t]) for t in EPDMS_TERMS)),
    depends_on=("plan", "expert log", "observation map"),
    choices=EPDMS_CHOICES,
)
EPDMS_COLUMNS = tuple(c.key for c in SPEC.columns)


@dataclass(frozen=True, eq=False)
class FrameMap:
    """What one logged frame's observation shows of the map, in the world frame."""

    centerlines: np.ndarray  # (L, P, 2) world, in driving direction
    lights: np.ndarray  # (L,) int64 TrafficLight
    cut_end: np.ndarray  # (L,) bool: the centreline ends at the observation's range, not at its real end
    route: np.ndarray  # (R, 2) world, the route ahead, consecutive repeats removed

    # geometry derived once per map, however many ticks and plans read it
    @cached_property
    def lanes(self) -> LaneLocator:
        """The closed-loop lane locator on these centrelines, each LANE_HALF_WIDTH_M either side."""
        lines = tuple(MapPolyline(MapElementType.CENTERLINE, line, f"lane{k}", lane_width_m=2.0 * LANE_HALF_WIDTH_M)
                      for k, line in enumerate(self.centerlines))
        return LaneLocator(StaticMap(lines, shapely.Polygon()))

    @cached_property
    def red_stop_lines(self) -> _StopLines:
        return _red_stop_lines(self)


def frame_maps(obs: dict[str, np.ndarray], ego_poses: np.ndarray,
               perception_range_m: float = ObservationConfig().perception_range_m) -> list[FrameMap]:
    """One `FrameMap` per frame from an episode's observation arrays (F, ...) and the logged ego pose (F, 3)
    x_m, y_m, yaw_rad at each frame."""
    out = []
    for f, (x, y, yaw) in enumerate(np.asarray(ego_poses, dtype=np.float64)):
        keep = (obs["map_mask"][f] > 0.5) & (np.rint(obs["map_types"][f]) == MapElementType.CENTERLINE)
        local = np.asarray(obs["map_points"][f][keep], dtype=np.float64)  # (L, P, 2) ego frame
        cut = np.abs(local[:, -1]).max(-1) >= perception_range_m - RANGE_EDGE_MARGIN_M if len(local) else np.zeros(0, bool)
        route = np.asarray(obs["route"][f], dtype=np.float64)
        route = route[np.concatenate([[True], np.linalg.norm(np.diff(route, axis=0), axis=1) > 1e-6])]
        out.append(FrameMap(ego_to_world(local, np.array([x, y]), yaw).reshape(local.shape),
                            np.rint(obs["map_traffic_lights"][f][keep]).astype(np.int64), cut,
                            ego_to_world(route, np.array([x, y]), yaw)))
    return out


@dataclass(frozen=True)
class ExtendedScore:
    """The EPDMS of one plan: its terms after the human filter, the score, and the score without the filter."""

    nc: float
    dac: float
    ddc: float
    tlc: float
    ep: float
    ttc: float
    lk: float
    hc: float
    ec: float  # NaN where undefined
    epdms: float
    epdms_unfiltered: float
    filtered: tuple[str, ...]  # the terms the human filter set to 1


def extended_score(terms: dict[str, float]) -> float:
    """EPDMS from its terms (EPDMS_TERMS); a NaN EC leaves EC and its weight out."""
    product = math.prod(terms[m] for m in MULTIPLIERS)
    used = {k: w for k, w in WEIGHTS.items() if not (k == "ec" and math.isnan(terms["ec"]))}
    return product * sum(w * terms[k] for k, w in used.items()) / sum(used.values())


def ego_progress_v2(progress_m: float, reference_progress_m: float, multipliers: float) -> float:
    """NAVSIM v2.2's EP: the raw progress (clipped at 0) over the larger of its compliant share and the reference's."""
    p = max(progress_m, 0.0)
    top = max(p * multipliers, reference_progress_m)
    return float(np.clip(p / top, 0.0, 1.0)) if top > PROGRESS_DISTANCE_THRESHOLD_M else 1.0


# ---------------------------------------------------------------------------------------------- map queries
def _by_map(maps: list[FrameMap]) -> dict[int, tuple[FrameMap, np.ndarray]]:
    """The ticks (indices) that read each distinct map, so each map's geometry is queried once for all of them."""
    groups: dict[int, tuple[FrameMap, list[int]]] = {}
    for t, m in enumerate(maps):
        groups.setdefault(id(m), (m, []))[1].append(t)
    return {k: (m, np.array(ticks)) for k, (m, ticks) in groups.items()}


def lane_headings(centres: np.ndarray, yaws: np.ndarray, maps: list[FrameMap]) -> np.ndarray:
    """(T,) driving direction of the lane under each centre (T, 2) (`maps[t]`'s centrelines), NaN where none,
    picked as in closed loop (`envs.lanes.LaneLocator.headings`)."""
    out = np.full(len(centres), np.nan)
    for m, ticks in _by_map(maps).values():
        out[ticks] = m.lanes.headings(centres[ticks], yaws[ticks])
    return out


def _distances_to_polyline(points: np.ndarray, route: np.ndarray) -> np.ndarray:
    """(Q,) distance of points (Q, 2) to a polyline (R >= 2, 2) whose first and last segments are extended."""
    a, ab = route[:-1], np.diff(route, axis=0)
    u = ((points[:, None] - a[None]) * ab).sum(-1) / (ab * ab).sum(-1)  # (Q, R-1)
    lo, hi = np.zeros(len(a)), np.ones(len(a))
    lo[0], hi[-1] = -np.inf, np.inf
    foot = a + np.clip(u, lo, hi)[..., None] * ab
    return np.linalg.norm(points[:, None] - foot, axis=-1).min(-1)


def route_distances(centres: np.ndarray, maps: list[FrameMap]) -> np.ndarray:
    """(T,) distance m of each centre to `maps[t]`'s route polyline, its first and last segments extended
    (the route starts at the logged ego, which a slower plan stays behind). NaN without a route."""
    out = np.full(len(centres), np.nan)
    for m, ticks in _by_map(maps).values():
        if len(m.route) >= 2:
            out[ticks] = _distances_to_polyline(centres[ticks], m.route)
    return out


def _point_before_end(line: np.ndarray, distance_m: float) -> np.ndarray:
    """The point `distance_m` before a polyline's end along it (its start if shorter)."""
    s = polyline_arclength(line)
    target = max(s[-1] - distance_m, 0.0)
    return np.array([np.interp(target, s, line[:, 0]), np.interp(target, s, line[:, 1])])


@dataclass(frozen=True, eq=False)
class _StopLines:
    end: np.ndarray  # (K, 2) where each red junction entry on the route ends
    direction: np.ndarray  # (K, 2) unit, of its last segment
    approach: np.ndarray  # (K, 2) its point STOP_LINE_APPROACH_M before the end


def _red_stop_lines(m: FrameMap) -> _StopLines:
    """The red junction entries of a map that lie on its route (see `red_light_crossings`)."""
    ends, directions, approaches = [], [], []
    signalised = m.lights != TrafficLight.NONE
    lengths = np.linalg.norm(np.diff(m.centerlines, axis=1), axis=-1).sum(-1) if len(m.lights) else np.zeros(0)
    for k in np.flatnonzero((m.lights == TrafficLight.RED) & ~m.cut_end):
        line = m.centerlines[k]
        end = line[-1]
        # the lanes it runs on into: a junction's own lanes are short and signalised
        joins = signalised & ~m.cut_end & (np.arange(len(m.lights)) != k) & (lengths <= JUNCTION_LANE_MAX_M)
        joins &= np.linalg.norm(m.centerlines[:, 0] - end, axis=1) <= STOP_LINE_JOIN_M
        steps = np.diff(line, axis=0)
        steps = steps[np.linalg.norm(steps, axis=1) > 1e-6]
        if not joins.any() or not len(steps) or len(m.route) < 2:
            continue
        approach = _point_before_end(line, STOP_LINE_APPROACH_M)
        if (_distances_to_polyline(np.stack([end, approach]), m.route) > ROUTE_LANE_M).any():
            continue  # not the route's lane
        ends.append(end)
        directions.append(steps[-1] / np.linalg.norm(steps[-1]))
        approaches.append(approach)
    z = np.zeros((0, 2))
    return _StopLines(*(np.array(v) if v else z for v in (ends, directions, approaches)))


def red_light_crossings(centres: np.ndarray, yaws: np.ndarray, lengths_m: np.ndarray, maps: list[FrameMap]) -> np.ndarray:
    """(T,) bool: between ticks t-1 and t the ego's front (centre + half its length (T,) ahead) crossed a stop
    line that `maps[t]` shows red (SUMO's lane, and NAVSIM's polygon test, see the front first).

    A stop line is the end of a signalised centreline from which a junction's own lane starts (signalised,
    at most JUNCTION_LANE_MAX_M long, not cut by the observation's range): a junction's entry. A lane inside
    the junction, which runs on into the next road, has none, so a light turning red while the ego crosses
    the junction is not a violation (as in SUMO's own check). The ego crosses it on its own lane: it passes the
    end plane within the lane's strip, heading along the lane's last segment (within STOP_LINE_HEADING_RAD),
    and the lane's point STOP_LINE_APPROACH_M before its end lies on the ego's line of travel (within the
    strip) -- a lane of another movement that merges there does not count -- and the lane is the route's
    (its end and that point within ROUTE_LANE_M of the route: where two lanes end at one point, the observation
    says which the ego was meant to take, and a red right turn that SUMO lets pass after a stop, 's', shows as
    red on the others)."""
    out = np.zeros(len(centres), dtype=bool)
    forward = np.stack([np.cos(yaws), np.sin(yaws)], -1)  # (T, 2)
    fronts = centres + 0.5 * np.asarray(lengths_m)[:, None] * forward
    for m, ticks in _by_map(maps).values():
        lines = m.red_stop_lines
        ticks = ticks[ticks >= 1]
        if not len(lines.end) or not len(ticks):
            continue
        d = lines.direction[None]  # (1, K, 2)
        before = ((fronts[ticks - 1, None] - lines.end[None]) * d).sum(-1)  # (Q, K)
        after = ((fronts[ticks, None] - lines.end[None]) * d).sum(-1)
        rel = centres[ticks, None] - lines.end[None]
        lateral = np.abs(d[..., 0] * rel[..., 1] - d[..., 1] * rel[..., 0])
        back = lines.approach[None] - centres[ticks, None]
        f = forward[ticks, None]
        off_track = np.abs(f[..., 0] * back[..., 1] - f[..., 1] * back[..., 0])  # from the ego's line of travel
        heading = np.abs(wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - yaws[ticks, None]))
        crossed = ((before < 0.0) & (after >= 0.0) & (lateral <= LANE_HALF_WIDTH_M) & (off_track <= LANE_HALF_WIDTH_M)
                   & (heading <= STOP_LINE_HEADING_RAD))
        out[ticks] = crossed.any(-1)
    return out


# ---------------------------------------------------------------------------------------------- the terms
def lane_keeping(deviation_m: np.ndarray, dt_s: float) -> float:
    """1, or 0 when the deviation (T,) exceeds LANE_KEEPING_DEVIATION_M for LANE_KEEPING_WINDOW_S in a row
    (NAVSIM: ceil(2.0 / dt) consecutive steps); NaN deviations (no route) never count."""
    need = math.ceil(LANE_KEEPING_WINDOW_S / dt_s - 1e-9)
    run = 0
    for off in np.nan_to_num(deviation_m, nan=0.0) > LANE_KEEPING_DEVIATION_M:
        run = run + 1 if off else 0
        if run >= need:
            return 0.0
    return 1.0


def history_comfort(log: EpisodeLog, tick: int, stretch: EpisodeLog) -> float:
    """Comfort of the logged ego over the HISTORY_S before `tick`, followed by the stretch's ego."""
    first = max(0, tick - int(round(HISTORY_S / log.dt_s)))
    speed = np.concatenate([log.ego_speed_mps[first:tick], stretch.ego_speed_mps])
    yaw = np.concatenate([log.ego_boxes[first:tick, 2], stretch.ego_boxes[:, 2]])
    unit = Comfort()
    return unit.within_bounds(unit.ego_kinematics(speed, yaw, log.dt_s)).comfort


def extended_comfort(previous: EpisodeLog | None, current: EpisodeLog, gap_ticks: int) -> float:
    """EC of two stretches starting `gap_ticks` apart (the previous first): 1 if the RMS differences over the
    ticks both cover stay within EC_BOUNDS, else 0; NaN without a previous one or with too large a gap."""
    dt = current.dt_s
    if previous is None or not 0 < gap_ticks * dt < EC_MAX_GAP_S or gap_ticks >= previous.num_ticks:
        return math.nan
    n = min(previous.num_ticks - gap_ticks, current.num_ticks)
    unit = Comfort()

    def features(log: EpisodeLog, sl: slice) -> dict[str, np.ndarray]:
        k = unit.ego_kinematics(log.ego_speed_mps[sl], log.ego_boxes[sl, 2], dt)
        return {"acceleration": np.hypot(k["lon_acceleration"], k["lat_acceleration"]), "jerk": k["jerk"],
                "yaw_rate": k["yaw_rate"], "yaw_acceleration": k["yaw_acceleration"]}

    before = features(previous, slice(gap_ticks, gap_ticks + n))
    now = features(current, slice(0, n))
    for name, bound in EC_BOUNDS.items():
        if len(now[name]) and math.sqrt(float(np.mean((before[name] - now[name]) ** 2))) > bound:
            return 0.0
    return 1.0


def _terms(stretch: EpisodeLog, maps: list[FrameMap], which: tuple[str, ...]) -> dict[str, float]:
    """Those of NC, DAC, DDC, TLC, TTC and LK named in `which`, of a stretch (`maps`: one per tick)."""
    centres, yaws = stretch.ego_boxes[:, :2], stretch.ego_boxes[:, 2]
    units = {
        "nc": lambda: NoAtFaultCollisions().compute(stretch).no_at_fault_collision,
        "dac": lambda: DrivableAreaCompliance().compute(stretch).compliance,
        "ddc": lambda: DrivingDirectionCompliance().compute(
            replace(stretch, ego_lane_heading_rad=lane_headings(centres, yaws, maps))).compliance,
        "tlc": lambda: 0.0 if red_light_crossings(centres, yaws, stretch.ego_boxes[:, 3], maps).any() else 1.0,
        "ttc": lambda: TimeToCollision().compute(stretch).ttc_within_bound,
        "lk": lambda: lane_keeping(route_distances(centres, maps), stretch.dt_s),
    }
    return {name: units[name]() for name in which}


def score_extended(log: EpisodeLog, tick: int, stretch: EpisodeLog, human: EpisodeLog, maps: list[FrameMap],
                   progress_m: float, reference_progress_m: float, previous: EpisodeLog | None, gap_ticks: int,
                   known: dict[str, float] | None = None) -> ExtendedScore:
    """The EPDMS of the stretch simulated from `tick` (`human`: the logged drive over the same ticks; `maps`:
    one FrameMap per tick of the stretch; `previous`: the previous frame's stretch, `gap_ticks` earlier;
    `known`: terms already computed on this stretch, e.g. PDMS's nc, dac and ttc)."""
    known = dict(known or {})
    terms = {**known, **_terms(stretch, maps, tuple(t for t in HUMAN_FILTERED if t not in known))}
    terms["ep"] = ego_progress_v2(progress_m, reference_progress_m, math.prod(terms[m] for m in MULTIPLIERS))
    terms["hc"] = history_comfort(log, tick, stretch)
    terms["ec"] = extended_comfort(previous, stretch, gap_ticks)
    unfiltered = extended_score(terms)
    # the human is scored only on what the plan fails: a term at 1 has no penalty to drop
    failed = tuple(t for t in HUMAN_FILTERED if terms[t] != 1.0)
    human_terms = _terms(human, maps, failed)
    filtered = tuple(t for t in failed if human_terms[t] == 0.0)
    terms.update({t: 1.0 for t in filtered})
    return ExtendedScore(**terms, epdms=extended_score(terms), epdms_unfiltered=unfiltered, filtered=filtered)


def epdms_columns(scores: list[ExtendedScore | None]) -> dict[str, float]:
    """The episode's EPDMS_COLUMNS: means over its scored frames (EC over those where it is defined; NaN with none)."""
    scored = [s for s in scores if s is not None]
    out: dict[str, float] = {}
    for name in ("epdms", "epdms_unfiltered", *EPDMS_TERMS):
        column = name if name.startswith("epdms") else f"epdms_{name}"
        values = np.array([getattr(s, name) for s in scored], dtype=np.float64)
        out[column] = float(np.nanmean(values)) if np.isfinite(values).any() else math.nan
    return out
