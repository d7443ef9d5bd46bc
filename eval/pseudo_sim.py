"""Pseudo-simulation (NAVSIM v1's PDM score): each plan executed non-reactively over its horizon, then scored.

Between open loop (a plan compared with the logged future) and closed loop (the policy drives and the
world reacts), NAVSIM scores one plan at a time after a short simulation: the ego tracks the plan from
its logged state with a controller and a vehicle model, the other agents follow their logged futures,
and the PDM score combines

    PDMS = NC * DAC * (5 * TTC + 5 * EP + 2 * C) / 12        (METRICS.md; NAVSIM v1)

NC: no at-fault collision (1, 0.5 for a static object, 0); DAC: drivable-area compliance; TTC:
time-to-collision within bound; EP: ego progress against a reference's; C: comfort.

Here the plans are the ones the open-loop replay already asks for (`eval.open_loop`: the policy's
memory runs along the expert's log), so every open-loop record carries the PDMS columns of the same
frames. The closed-loop metric units score each pseudo-simulated stretch as a short `EpisodeLog`:
collisions (`NoAtFaultCollisions`), drivable area, TTC and comfort are computed exactly as in closed loop.

Our choices, where NAVSIM's differ (`PSEUDO_SIM_CHOICES`, written with the records):
- horizon: the plan's 3 s (6 waypoints at 0.5 s), simulated at the simulator's rate; NAVSIM simulates 4 s.
  A plan is never stretched, and frames without 3 s of log after them are not scored;
- controller and vehicle model: the harness's own (`envs.controller.TrajectoryController`, pure pursuit +
  PI speed with an actuator lag started at the logged acceleration, and the kinematic bicycle of the
  scenario's ego, `envs.factory.ego_vehicle_model`); NAVSIM: an LQR tracker and a kinematic bicycle;
- EP's reference: the expert's own logged drive over the same 3 s (NAVSIM: the PDM-Closed planner);
  progress is measured along the expert's logged path from the frame on (NAVSIM: the route's centreline);
  EP = policy / max(policy, reference) when the larger is above 5 m, else 1 (NAVSIM's small-progress rule),
  and 0 whenever NC * DAC is 0; the reference counts as compliant;
- NC: a lateral strike is at fault when an ego corner is off the drivable area (our harness's
  off-drivable rule; the pseudo-simulated ego has no lane assignment, so "in multiple lanes" is never
  set). Agents already overlapping the ego at the frame's own tick are not at fault (NAVSIM drops
  collisions present at the start);
- TTC, comfort and the drivable-area tolerance are our closed-loop units' (nuPlan's definitions, named in
  `eval.metrics.closed_loop.METRIC_CHOICES`), on the 3 s stretch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from envs.controller import ControllerConfig, TrajectoryController
from envs.episode_log import EpisodeLog
from envs.factory import EgoVehicleModel
from envs.geometry import boxes_overlap, polyline_arclength, project_on_polyline
from envs.scene import EgoState
from envs.sumo.kinematics import BicycleState, bicycle_step
from eval.epdms import EPDMS_CHOICES, EPDMS_COLUMNS, ExtendedScore, FrameMap, epdms_columns, score_extended
from eval.metrics.closed_loop import Comfort, DrivableAreaCompliance, NoAtFaultCollisions, TimeToCollision
from eval.metrics.spec import Column, MetricSpec

PLAN_HORIZON_S = 3.0
PROGRESS_DISTANCE_THRESHOLD_M = 5.0  # NAVSIM's small-progress rule
NEAR_AGENT_M = 100.0  # agents never this close to the simulated ego are left out of its stretch (TTC looks 1 s ahead)
PATH_HORIZONS = 2  # progress is measured along the expert's path over this many horizons from the frame on
WEIGHTS = {"ttc": 5.0, "ep": 5.0, "comfort": 2.0}  # NAVSIM v1 (METRICS.md)
PDMS_TERMS = ("nc", "dac", "ttc", "ep", "comfort")

PDMS_CHOICES = {
    "formula": "PDMS = NC * DAC * (5 TTC + 5 EP + 2 C) / 12 per frame (NAVSIM v1), the episode's mean over its "
               "scored frames; the terms' columns are their means",
    "horizon_s": f"{PLAN_HORIZON_S:g} (the plan's own; NAVSIM 4 s; frames without {PLAN_HORIZON_S:g} s of log after "
                 "them are not scored)",
    "simulation": "the harness's trajectory controller and the scenario's kinematic-bicycle ego at the simulator "
                  "rate, from the logged state (actuator lag started at the logged acceleration); agents follow "
                  "the log (NAVSIM: LQR tracker)",
    "ep_reference": "the expert's logged drive over the same horizon, compliant by definition; progress along the "
                    f"expert's logged path over {PATH_HORIZONS} horizons from the frame (NAVSIM: PDM-Closed, along the "
                    "route centreline); "
                    f"EP = p / max(p, ref) if max > {PROGRESS_DISTANCE_THRESHOLD_M:g} m else 1; 0 where NC * DAC = 0",
    "nc_lateral": "a lateral strike is at fault when an ego corner is off the drivable area (no lane assignment for "
                  "the simulated ego); agents overlapping the ego at the frame's tick are ignored",
    "units": "NC, DAC, TTC and comfort by the closed-loop metric units on the simulated stretch",
}
PDMS_TERM_TITLES = {"nc": "NC", "dac": "DAC", "ttc": "TTC", "ep": "EP", "comfort": "C"}
SPEC = MetricSpec(
    name="pdms",
    tier="pseudo_simulation",
    columns=(Column("pdms", "PDMS"), *(Column(f"pdms_{t}", PDMS_TERM_TITLES[t]) for t in PDMS_TERMS),
             Column("pdms_frames", "frames", unit="count", aggregation="sum")),
    depends_on=("plan", "expert log"),
    choices=PDMS_CHOICES,
)
PSEUDO_SIM_COLUMNS = (*(c.key for c in SPEC.columns), *EPDMS_COLUMNS)
PSEUDO_SIM_CHOICES = {**PDMS_CHOICES, "epdms": EPDMS_CHOICES}  # written into compare.json


@dataclass(frozen=True)
class FrameScore:
    """The PDM score of one plan and its terms."""

    nc: float
    dac: float
    ttc: float
    ep: float
    comfort: float
    pdms: float
    progress_m: float  # the simulated ego's progress along the expert's path
    reference_progress_m: float  # the expert's over the same horizon
    extended: ExtendedScore | None = None  # NAVSIM v2's EPDMS of the same stretch (`eval.epdms`), with a map


def pdm_score(nc: float, dac: float, ttc: float, ep: float, comfort: float) -> float:
    weighted = WEIGHTS["ttc"] * ttc + WEIGHTS["ep"] * ep + WEIGHTS["comfort"] * comfort
    return nc * dac * weighted / sum(WEIGHTS.values())


def ego_progress(progress_m: float, reference_progress_m: float, compliant: float) -> float:
    """NAVSIM's normalised EP: progress_m / max(progress_m, reference) when that exceeds the threshold, else 1;
    0 for a plan whose multipliers (NC * DAC) are 0."""
    if compliant == 0.0:
        return 0.0
    p = max(progress_m, 0.0)
    top = max(p, reference_progress_m)
    return p / top if top > PROGRESS_DISTANCE_THRESHOLD_M else 1.0


def simulate_plan(log: EpisodeLog, tick: int, plan_xy_ego_m: np.ndarray, vehicle: EgoVehicleModel,
                  horizon_ticks: int, controller: ControllerConfig | None = None) -> EpisodeLog:
    """The log's ticks tick .. tick + horizon_ticks with the ego replaced by one that tracks `plan_xy_ego_m`
    (6, 2) from its logged state at `tick`; the agents, drivable area and speed limits as logged."""
    end = tick + horizon_ticks + 1
    if end > log.num_ticks:
        raise ValueError(f"tick {tick} + {horizon_ticks} ticks runs past the log's {log.num_ticks} ticks")
    x, y, yaw, length, width = (float(v) for v in log.ego_boxes[tick])
    state = BicycleState(x, y, yaw, float(log.ego_speed_mps[tick]), float(log.ego_acceleration_mps2[tick]),
                         float(log.ego_yaw_rate_radps[tick]))
    tracker = TrajectoryController(vehicle.wheelbase_m, controller or ControllerConfig(), vehicle.centre_slips)
    tracker.reset(acceleration_mps2=state.acceleration_mps2)

    def ego(s: BicycleState) -> EgoState:
        return EgoState(s.x_m, s.y_m, s.yaw_rad, s.speed_mps, s.acceleration_mps2, s.yaw_rate_radps, length, width)

    t0 = float(log.time_s[tick])
    tracker.set_plan(plan_xy_ego_m, ego(state), t0)
    states = [state]
    for k in range(horizon_ticks):
        accel, steer = tracker.control(ego(state), t0 + k * log.dt_s, log.dt_s)
        state = bicycle_step(state, accel, steer, log.dt_s, vehicle.wheelbase_m, vehicle.max_speed_mps,
                             vehicle.centre_slips)
        states.append(state)
    boxes = np.array([[s.x_m, s.y_m, s.yaw_rad, length, width] for s in states])
    return _stretch(log, tick, end, boxes, np.array([s.speed_mps for s in states]),
                    np.array([s.acceleration_mps2 for s in states]), np.array([s.yaw_rate_radps for s in states]))


def logged_stretch(log: EpisodeLog, tick: int, horizon_ticks: int) -> EpisodeLog:
    """The log's own ticks tick .. tick + horizon_ticks as `simulate_plan` cuts them: the logged ego (the
    expert's drive, NAVSIM's human trajectory), the same agents."""
    end = tick + horizon_ticks + 1
    if end > log.num_ticks:
        raise ValueError(f"tick {tick} + {horizon_ticks} ticks runs past the log's {log.num_ticks} ticks")
    sl = slice(tick, end)
    return _stretch(log, tick, end, log.ego_boxes[sl], log.ego_speed_mps[sl], log.ego_acceleration_mps2[sl],
                    log.ego_yaw_rate_radps[sl])


def _stretch(log: EpisodeLog, tick: int, end: int, boxes: np.ndarray, speed_mps: np.ndarray,
             acceleration_mps2: np.ndarray, yaw_rate_radps: np.ndarray) -> EpisodeLog:
    """Ticks tick .. end - 1 of `log` with this ego (T, 5) and its kinematics (T,): time from 0, no lane
    assignment, agents near the ego and not overlapping the logged ego at `tick`."""
    n = end - tick
    sl = slice(tick, end)
    valid = _without_initial_overlaps(log, tick, sl)
    near = np.linalg.norm(log.agent_boxes[sl, :, :2] - boxes[:, None, :2], axis=-1) <= NEAR_AGENT_M
    keep = (valid & near).any(0)  # the others can neither touch the ego nor enter its TTC projection
    return replace(
        log, time_s=log.time_s[sl] - float(log.time_s[tick]), ego_boxes=np.asarray(boxes, dtype=np.float64),
        agent_ids=log.agent_ids[keep], agent_classes=log.agent_classes[keep],
        ego_speed_mps=np.asarray(speed_mps, dtype=np.float64),
        ego_acceleration_mps2=np.asarray(acceleration_mps2, dtype=np.float64),
        ego_yaw_rate_radps=np.asarray(yaw_rate_radps, dtype=np.float64),
        ego_lane_heading_rad=np.full(n, math.nan), ego_in_multiple_lanes=np.zeros(n, dtype=bool),
        speed_limit_mps=log.speed_limit_mps[sl], route_progress_m=np.zeros(n),
        agent_boxes=log.agent_boxes[sl][:, keep], agent_velocities_xy_mps=log.agent_velocities_xy_mps[sl][:, keep],
        agent_valid=valid[:, keep],
        simulator_collision=np.zeros(n, dtype=bool), ran_red_light=np.zeros(n, dtype=bool),
    )


def _without_initial_overlaps(log: EpisodeLog, tick: int, sl: slice) -> np.ndarray:
    """agent_valid over the stretch, agents whose box overlaps the logged ego's at `tick` left out."""
    valid = log.agent_valid[sl].copy()
    now = log.agent_valid[tick]
    if now.any():
        touching = np.zeros_like(now)
        touching[now] = boxes_overlap(log.ego_boxes[tick][None], log.agent_boxes[tick, now])
        valid[:, touching] = False
    return valid


def score_stretch(stretch: EpisodeLog, expert_path_xy: np.ndarray, reference_progress_m: float) -> FrameScore:
    """The PDM terms of one simulated stretch (`simulate_plan`); progress along `expert_path_xy` (K, 2) world."""
    nc = NoAtFaultCollisions().compute(stretch).no_at_fault_collision
    dac = DrivableAreaCompliance().compute(stretch).compliance
    ttc = TimeToCollision().compute(stretch).ttc_within_bound
    comfort = Comfort().compute(stretch).comfort
    start = project_on_polyline(stretch.ego_boxes[0, :2], expert_path_xy)[0]
    progress = project_on_polyline(stretch.ego_boxes[-1, :2], expert_path_xy)[0] - start
    ep = ego_progress(progress, reference_progress_m, nc * dac)
    return FrameScore(nc, dac, ttc, ep, comfort, pdm_score(nc, dac, ttc, ep, comfort), progress, reference_progress_m)


def score_plans(log: EpisodeLog, frame_ticks: np.ndarray, plans_xy_ego_m: np.ndarray, vehicle: EgoVehicleModel,
                maps: list[FrameMap] | None = None) -> list[FrameScore | None]:
    """Per frame (tick `frame_ticks[f]`, plan `plans_xy_ego_m[f]` (6, 2)), its score; None for a frame without
    `PLAN_HORIZON_S` of log after it. With `maps` (one `eval.epdms.FrameMap` per frame) each score carries
    its EPDMS too."""
    horizon = int(round(PLAN_HORIZON_S / log.dt_s))
    frame_ticks = np.asarray(frame_ticks, dtype=np.int64)
    out: list[FrameScore | None] = []
    previous: tuple[int, EpisodeLog] | None = None  # the last scored frame's tick and stretch
    for tick, plan in zip(frame_ticks, plans_xy_ego_m):
        tick = int(tick)
        if tick + horizon >= log.num_ticks:
            out.append(None)
            previous = None
            continue
        path = log.ego_boxes[tick : tick + PATH_HORIZONS * horizon + 1, :2]
        reference = float(polyline_arclength(path[: horizon + 1])[-1])
        stretch = simulate_plan(log, tick, plan, vehicle, horizon)
        score = score_stretch(stretch, path, reference)
        if maps is not None:
            # each tick reads the map of the last frame at or before it
            frames = np.searchsorted(frame_ticks, np.arange(tick, tick + horizon + 1), side="right") - 1
            tick_maps = [maps[max(int(f), 0)] for f in frames]
            prev_tick, prev_stretch = previous if previous is not None else (tick, None)
            score = replace(score, extended=score_extended(
                log, tick, stretch, logged_stretch(log, tick, horizon), tick_maps, score.progress_m, reference,
                prev_stretch, tick - prev_tick, known={"nc": score.nc, "dac": score.dac, "ttc": score.ttc}))
        out.append(score)
        previous = (tick, stretch)
    return out


def pseudo_sim_columns(scores: list[FrameScore | None]) -> dict[str, float]:
    """The episode's PSEUDO_SIM_COLUMNS: means over its scored frames (NaN with none; the EPDMS ones NaN
    without a map)."""
    scored = [s for s in scores if s is not None]
    out: dict[str, float] = {"pdms_frames": float(len(scored))}
    for name in ("pdms", *PDMS_TERMS):
        column = "pdms" if name == "pdms" else f"pdms_{name}"
        out[column] = float(np.mean([getattr(s, name) for s in scored])) if scored else math.nan
    extended = [s.extended for s in scored if s.extended is not None]
    out.update(epdms_columns(extended) if extended else dict.fromkeys(EPDMS_COLUMNS, math.nan))
    return out
