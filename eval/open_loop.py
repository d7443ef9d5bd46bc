"""Open-loop evaluation: replay a logged expert episode and score a policy's plan at every frame.

The expert drove; at each 0.5 s frame the policy is shown the observation the expert saw and
its plan (and, where it predicts agents, its predictions) is scored against the logged future
with the nuScenes open-loop metrics of `eval.metrics.open_loop` (METRICS.md, "Open-loop
planning" and "Motion prediction"). Nothing is simulated: the policy's plans are never executed,
so its memory runs along the expert's log (frames in order, `reset(seed)` once, no reset between).

API::

    from envs.shards import load_episode
    from eval.open_loop import evaluate_open_loop, ground_truth_audit, open_loop_record

    episode = load_episode("data/expert/episodes/merge__seed0__expert.npz")
    evaluate_open_loop(episode, policy)      # flat dict, the columns of METRIC_COLUMNS
    ground_truth_audit(episode)              # the logged expert's own collision rates (AUDIT_COLUMNS)
    audit_sums(episode)                      # the same as HorizonSums per convention, to pool episodes
    open_loop_record(episode, "cv", policy)  # record for the results store; never raises

Choices (every one named here; `OPEN_LOOP_CHOICES` holds them for summaries):

- Batch = the episode's frames. Every rate is the protocol's: per waypoint, the mean over the
  frames whose ground truth is valid at that waypoint (and not masked); ``per_step`` takes the
  waypoint at 1 / 2 / 3 s, ``running_mean`` the mean of the per-waypoint means up to it (the
  ST-P3 / VAD order), ``avg`` the mean of the three (`eval.metrics.open_loop.common`). Collision
  values are fractions of frames in [0, 1]; L2 in metres. Waypoints past the log's end
  (`ego_future_valid` False, the last 2.5 s of an episode) are left out.
- Ground truth: `ego_future_xy_m` / `ego_future_valid` (the logged expert); agents: every logged
  agent's box at the same future tick (`envs.shards.future_agent_boxes`), padded over frames
  to a common count with valid False.
- Occupancy (``obj_col``, ``obj_box_col``): the fixed nuScenes ego box 4.084 m x 1.85 m, 0.5 m
  ahead of the waypoint, unrotated (METRICS.md); only vehicles, pedestrians and cyclists are
  rasterised (nuScenes' vehicle and pedestrian categories; cyclists are nuScenes vehicles),
  static obstacles are not. GT-masked as the API does: steps where the logged trajectory
  collides under the same test are excluded.
- Sparse (``sparse_col`` GT-masked, ``sparse_col_unmasked``): the ego's real box, length and
  width from the observation's `ego_status[3:5]` (the API takes the ego size as arguments; the
  size is constant over an episode, frames of different sizes are scored in groups); every
  logged agent counts, static obstacles included (a box overlap is a collision).
- Ground-truth audit: the logged trajectory scored as the plan, every test UNmasked (masked by
  `ego_future_valid` only), same ego boxes and agent sets as above.
- Motion: on frames where the policy returns `predictions`; ground truth = the observation's
  agent slots with `agents_mask` (`agent_futures_xy_m` / `agent_futures_valid`, current centre
  `agents[:, :2]`). A prediction's current centre (for the metric's own matching,
  ``greedy_by_confidence``, 2 m) is the observed centre of the agent whose id it carries; a
  prediction whose id is not among the observed agents has no centre, is never matched and counts
  as a false positive. Frames where the policy returns no predictions at all are left out of the
  motion metrics (an empty `AgentPredictions` is a frame with no predictions, and counts). Sums
  over the episode's frames (`motion_totals`); NaN when the policy never predicts.
- Conventions: every plan and motion metric is reported twice, ours (METRICS.md, the column
  names above) and the published code's (`eval.metrics.open_loop.PUBLISHED` / `MOTION_PUBLISHED`,
  ST-P3 / UniAD / VAD / SparseDrive / ViP3D as we understand them), whose columns carry the
  suffix ``__published`` (``l2_avg__running_mean__published``, ``epa__published``, ...).
- Pooling: ``open_loop_accum`` (a JSON string) holds the episode's per-waypoint sums and counts of
  every plan metric and the motion totals, in both conventions, so that `eval.compare` can pool
  episodes exactly (the reduction ``pooled_over_frames``) as well as average their rates
  (``mean_of_episode_rates``), see `REDUCTION_CHOICES`.
- Perception (`eval.metrics.perception`): on frames where the policy returns
  ``extras["perception"]`` (boxes, box_scores, box_labels, track_ids, map_polylines, map_scores,
  map_labels, every decoded query unthresholded), against the observation's agents
  (``agents[:, :7]``, class ``agents[:, 7]``, ids ``agent_ids``, ``agents_mask``) and map elements
  (``map_points``, ``map_types``, ``map_mask``). The PERCEPTION_COLUMNS hold the episode's own
  values, ``perception_accum`` its accumulation (pooled per policy by `eval.compare`);
  ``perception_frames`` counts the frames scored. Without ``extras["perception"]`` (baselines)
  every perception column is NaN and ``perception_accum`` is "".
- Privileged policies (the expert) are refused: they read the simulator, which a log replay has not.
- Only clean expert episodes (source "expert") are replayed: in DART / DAgger shards the logged
  future is not the expert's driving. The frame spacing must be 0.5 s (plan_hz 2).
- ``act_time_s`` is the total time spent in `policy.act` over the episode, as in closed loop.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from envs.scene import AgentClass
from eval.epdms import frame_maps
from eval.pseudo_sim import PSEUDO_SIM_CHOICES, PSEUDO_SIM_COLUMNS, pseudo_sim_columns
from eval.pseudo_sim import score_plans as score_pseudo_plans
from envs.trajectory import PLAN_DT_S, PLAN_STEPS, validate_waypoints
from eval.metrics.open_loop import (
    MOTION_SPEC,
    PLAN_SPECS,
    CONVENTION_CHOICES,
    MOTION_CONVENTION_CHOICES,
    MOTION_MATCHING,
    MOTION_OURS,
    MOTION_PUBLISHED,
    OURS,
    PUBLISHED,
    HorizonSums,
    PlanningConvention,
    l2_sums,
    motion_frame_metrics,
    motion_from_totals,
    motion_totals,
    occupancy_collision_sums,
    sparse_collision_flags,
)
from eval.metrics.open_loop.common import HORIZON_CONVENTIONS as CONVENTIONS
from eval.metrics.open_loop.common import HORIZONS, PUBLISHED_SUFFIX, horizon_column_key
from eval.metrics.open_loop.conventions import gt_masked, sample_valid
from eval.metrics.perception import (
    PERCEPTION_COLUMNS,
    PerceptionAccumulation,
    detection_frame,
    map_frame,
    perception_metrics,
    tracking_frame,
)

OPEN_LOOP_AGENTS = "open-loop"  # the `agents` field of an open-loop record (closed loop: reactive / replay)
OCCUPANCY_CLASSES = (AgentClass.VEHICLE, AgentClass.PEDESTRIAN, AgentClass.CYCLIST)
REPLAYABLE_SOURCES = ("expert",)

_PLAN_METRICS = tuple(spec.name for spec in PLAN_SPECS)
_AUDIT_METRICS = ("obj_col", "obj_box_col", "sparse_col")
MOTION_COLUMNS = tuple(c.key for c in MOTION_SPEC.columns if not c.key.endswith(PUBLISHED_SUFFIX))
PLAN_CONVENTIONS = {"": OURS, PUBLISHED_SUFFIX: PUBLISHED}  # column suffix -> planning convention
MOTION_CONVENTIONS_BY_SUFFIX = {"": MOTION_OURS, PUBLISHED_SUFFIX: MOTION_PUBLISHED}


def _columns(metrics, prefix: str = "", suffix: str = "") -> tuple[str, ...]:
    """Every metric's horizon columns, convention by convention (the records' column order)."""
    return tuple(horizon_column_key(m, h, c, prefix, suffix) for c in CONVENTIONS for m in metrics for h in HORIZONS)


PLAN_COLUMNS = _columns(_PLAN_METRICS)
PUBLISHED_PLAN_COLUMNS = _columns(_PLAN_METRICS, suffix=PUBLISHED_SUFFIX)
PUBLISHED_MOTION_COLUMNS = tuple(f"{c}{PUBLISHED_SUFFIX}" for c in MOTION_COLUMNS)
ACCUM_COLUMNS = ("open_loop_accum", "perception_accum")  # strings: what pools exactly across episodes
METRIC_COLUMNS = (PLAN_COLUMNS + PUBLISHED_PLAN_COLUMNS + MOTION_COLUMNS + PUBLISHED_MOTION_COLUMNS
                  + PERCEPTION_COLUMNS + ("perception_frames", "frames", "act_time_s", "motion_matching")
                  + ACCUM_COLUMNS + PSEUDO_SIM_COLUMNS)
AUDIT_COLUMNS = _columns(_AUDIT_METRICS, "gt_") + _columns(_AUDIT_METRICS, "gt_", PUBLISHED_SUFFIX) + (
    "frames", "simulator")
RECORD_BASE = ("policy", "scenario", "seed", "agents", "family", "simulator", "status", "error")
ACCUM_VERSION = 1  # of the open_loop_accum JSON

POOLED = "pooled_over_frames"
EPISODE_MEAN = "mean_of_episode_rates"
REDUCTIONS = (POOLED, EPISODE_MEAN)
REDUCTION_CHOICES = {
    "alternatives": {
        POOLED: "all frames of all episodes as one batch: per waypoint the summed numerators over the summed "
                "counts, then per_step / running_mean (the protocol's reduction over a dataset; motion: summed "
                "totals; perception: pooled matches); exact from each record's open_loop_accum",
        EPISODE_MEAN: "the mean over episodes of each episode's own rate (every episode weighs the same)",
    },
    "used": POOLED,
    "where": "policies' open-loop rates (compare tables, compare.json, report) and the ground-truth audit alike; "
             "compare.json holds both reductions; the correlations pair per-episode values",
}

OPEN_LOOP_CHOICES = {
    "harness": {
        "batch": "the episode's frames; per waypoint the mean over valid frames, then per_step / running_mean",
        "occupancy_ego": "fixed nuScenes box 4.084 x 1.85 m, 0.5 m ahead, unrotated; its cells: centre in the box",
        "occupancy_classes": "vehicle, pedestrian, cyclist (static obstacles not rasterised)",
        "sparse_ego": "the ego's real box from ego_status[3:5], heading from the plan (both conventions; "
                      "SparseDrive's code uses 4.084 x 1.85 m)",
        "sparse_classes": "every logged agent, static obstacles included",
        "masks": "obj_col / obj_box_col / sparse_col GT-masked, sparse_col_unmasked and the gt_ audit unmasked",
        "motion_matching": MOTION_MATCHING,
        "motion_current_xy": "the observed centre of the predicted agent's id",
        "motion_frames": "frames where the policy returns predictions",
        "waypoints": "non-finite waypoints are refused with a ValueError naming the argument (plans, gt_plans)",
    },
    "columns": {"ours": "metric_<h>__per_step / __running_mean, min_ade_m, ... (METRICS.md)",
                "published": f"the same name + {PUBLISHED_SUFFIX!r}: every published-code convention below at once"},
    "conventions": {**CONVENTION_CHOICES, **MOTION_CONVENTION_CHOICES},
    "reduction": REDUCTION_CHOICES,
    "pseudo_simulation": PSEUDO_SIM_CHOICES,
}


class OpenLoopError(ValueError):
    """An episode or policy that cannot be evaluated open loop; the message says why."""


class PrivilegedPolicyError(OpenLoopError):
    """A privileged policy (reads the simulator) cannot plan from a log."""


# ----------------------------------------------------------------------------------------------
def _policy_name(policy) -> str:
    return str(getattr(policy, "name", type(policy).__name__))


def _check_episode(episode) -> None:
    meta = episode.meta
    if episode.log is None:
        raise OpenLoopError(f"{meta.key}: the episode was loaded without its log (load_episode(..., with_log=True))")
    if meta.source not in REPLAYABLE_SOURCES:
        raise OpenLoopError(f"{meta.key}: source {meta.source!r} is not a clean expert run; its logged future is not "
                            f"the expert's driving (open loop replays sources {REPLAYABLE_SOURCES})")
    spacing = meta.ticks_per_plan * meta.sim_dt_s
    if abs(spacing - PLAN_DT_S) > 1e-6:
        raise OpenLoopError(f"{meta.key}: frames are {spacing:g} s apart; the open-loop protocol needs {PLAN_DT_S} s")
    if meta.frames == 0:
        raise OpenLoopError(f"{meta.key}: the episode has no frames")


def _select_agents(log, keep: np.ndarray):
    """The log restricted to the agent slots in `keep` (N,) bool (a view for `future_agent_boxes`)."""
    from dataclasses import replace

    return replace(log, agent_ids=log.agent_ids[keep], agent_classes=log.agent_classes[keep],
                   agent_boxes=log.agent_boxes[:, keep], agent_velocities_xy_mps=log.agent_velocities_xy_mps[:, keep],
                   agent_valid=log.agent_valid[:, keep])


def _pad_frames(per_frame: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """[(6, N_f, 5) boxes, (6, N_f) valid] per frame -> (F, 6, N, 5), (F, 6, N) padded with valid False."""
    n = max((b.shape[1] for b, _ in per_frame), default=0)
    boxes = np.zeros((len(per_frame), PLAN_STEPS, n, 5))
    valid = np.zeros((len(per_frame), PLAN_STEPS, n), dtype=bool)
    for f, (b, v) in enumerate(per_frame):
        boxes[f, :, : b.shape[1]] = b
        valid[f, :, : v.shape[1]] = v
    return boxes, valid


class _Targets:
    """What every plan of one episode is scored against (computed once per episode)."""

    def __init__(self, episode):
        from envs.shards import future_agent_boxes

        log, meta = episode.log, episode.meta
        labels = episode.labels
        self.gt = np.asarray(labels["ego_future_xy_m"], dtype=np.float64)  # (F, 6, 2)
        self.gt_valid = np.asarray(labels["ego_future_valid"], dtype=bool)  # (F, 6)
        ticks = np.asarray(labels["frame_tick"], dtype=np.int64)
        occ_log = _select_agents(log, np.isin(log.agent_classes, [int(c) for c in OCCUPANCY_CLASSES]))
        tpp = meta.ticks_per_plan
        self.boxes, self.valid = _pad_frames([future_agent_boxes(log, int(t), tpp) for t in ticks])
        self.occ_boxes, self.occ_valid = _pad_frames([future_agent_boxes(occ_log, int(t), tpp) for t in ticks])
        self.ego_size = np.asarray(episode.obs["ego_status"], dtype=np.float64)[:, 3:5]  # (F, 2) length, width


def _sparse_sums(plans: np.ndarray, t: _Targets, convention: PlanningConvention = OURS) -> dict[str, HorizonSums]:
    """Sparse collision sums with the ego's real size (`sparse_collision_sums`' keys)."""
    col = np.zeros(t.gt_valid.shape, dtype=bool)
    gt_col = np.zeros(t.gt_valid.shape, dtype=bool)
    # The API takes one ego size per call: flag the frames of each size, then reduce as the API does.
    for length, width in np.unique(t.ego_size, axis=0):
        rows = np.flatnonzero((t.ego_size == (length, width)).all(axis=1))
        col[rows] = sparse_collision_flags(plans[rows], t.boxes[rows], t.valid[rows], float(length), float(width),
                                           convention)
        gt_col[rows] = sparse_collision_flags(t.gt[rows], t.boxes[rows], t.valid[rows], float(length),
                                              float(width), convention)
    valid = sample_valid(t.gt_valid, convention)
    return {
        "unmasked": HorizonSums.of(col, valid),
        "gt_masked": HorizonSums.of(*gt_masked(col, gt_col, valid, convention)),
        "gt": HorizonSums.of(gt_col, valid),
    }


def _sparse(plans: np.ndarray, t: _Targets, convention: PlanningConvention = OURS) -> dict:
    """Sparse collision rates with the ego's real size (`sparse_collisions`' dict)."""
    return {k: v.summary("col") for k, v in _sparse_sums(plans, t, convention).items()}


def _flatten(out: dict, name: str, summary: dict, inner: str, suffix: str = "") -> None:
    """{"per_step": {f"{inner}_1s": v, ...}, ...} -> out[f"{name}_1s__per_step{suffix}"] = v, ..."""
    for conv in CONVENTIONS:
        for h in HORIZONS:
            out[f"{name}_{h}__{conv}{suffix}"] = float(summary[conv][f"{inner}_{h}"])


def plan_sums(plans: np.ndarray, targets: _Targets, convention: PlanningConvention = OURS) -> dict[str, HorizonSums]:
    """(F, 6, 2) plans of one episode -> {plan metric: HorizonSums} under `convention`."""
    occ = occupancy_collision_sums(plans, targets.gt, targets.occ_boxes, targets.occ_valid, targets.gt_valid,
                                   convention=convention)
    sparse = _sparse_sums(plans, targets, convention)
    return {"l2": l2_sums(plans, targets.gt, targets.gt_valid, convention), "obj_col": occ["obj_col"],
            "obj_box_col": occ["obj_box_col"], "sparse_col": sparse["gt_masked"],
            "sparse_col_unmasked": sparse["unmasked"]}


def plan_columns(sums: dict[str, HorizonSums], suffix: str = "") -> dict:
    """{plan metric: HorizonSums} -> the plan columns with `suffix`."""
    out: dict = {}
    for name, hs in sums.items():
        _flatten(out, name, hs.summary(name), name, suffix)
    return out


def score_plans(plans: np.ndarray, targets: _Targets) -> dict:
    """(F, 6, 2) plans of one episode -> the PLAN_COLUMNS and PUBLISHED_PLAN_COLUMNS."""
    out: dict = {}
    for suffix, convention in PLAN_CONVENTIONS.items():
        out.update(plan_columns(plan_sums(plans, targets, convention), suffix))
    return {c: out[c] for c in PLAN_COLUMNS + PUBLISHED_PLAN_COLUMNS}


def _motion_frame(obs: dict, labels: dict, frame: int, predictions, convention=MOTION_OURS):
    """One frame's `MotionFrameResult` against the observed agent slots."""
    real = np.asarray(obs["agents_mask"]) > 0.5
    agents_xy = np.asarray(obs["agents"], dtype=np.float64)[real, :2]
    gt_trajs = np.asarray(labels["agent_futures_xy_m"][frame], dtype=np.float64)[real]
    gt_valid = np.asarray(labels["agent_futures_valid"][frame], dtype=bool)[real]
    ids = np.rint(np.asarray(obs["agent_ids"], dtype=np.float64)[real]).astype(np.int64)
    centre = {int(i): xy for i, xy in zip(ids, agents_xy)}
    pred_ids = np.asarray(predictions.agent_ids).reshape(-1)
    pred_xy = np.array([centre.get(int(i), (math.nan, math.nan)) for i in pred_ids], dtype=np.float64).reshape(-1, 2)
    return motion_frame_metrics(predictions.trajectories_xy_m, predictions.mode_scores, pred_xy,
                                gt_trajs, gt_valid, agents_xy, convention=convention)


PERCEPTION_KEYS = ("boxes", "box_scores", "box_labels", "track_ids", "map_polylines", "map_scores", "map_labels")


def _perception_frame(obs: dict, perception: dict):
    """One frame's (detection, map, tracking) accumulations of `extras["perception"]` against the observation."""
    missing = [k for k in PERCEPTION_KEYS if k not in perception]
    if missing:
        raise OpenLoopError(f"extras['perception'] lacks {missing} (needs {list(PERCEPTION_KEYS)})")
    real = np.asarray(obs["agents_mask"]) > 0.5
    agents = np.asarray(obs["agents"], dtype=np.float64)[real]
    gt_boxes, gt_labels = agents[:, :7], np.rint(agents[:, 7]).astype(np.int64)
    gt_ids = np.rint(np.asarray(obs["agent_ids"], dtype=np.float64)[real]).astype(np.int64)
    map_real = np.asarray(obs["map_mask"]) > 0.5
    gt_lines = np.asarray(obs["map_points"], dtype=np.float64)[map_real]
    gt_types = np.rint(np.asarray(obs["map_types"], dtype=np.float64)[map_real]).astype(np.int64)
    boxes, scores, labels = perception["boxes"], perception["box_scores"], perception["box_labels"]
    det = detection_frame(boxes, scores, labels, gt_boxes, gt_labels)
    trk = tracking_frame(boxes, scores, labels, perception["track_ids"], gt_boxes, gt_labels, gt_ids)
    mp = map_frame(perception["map_polylines"], perception["map_scores"], perception["map_labels"], gt_lines, gt_types)
    return det, mp, trk


# ----------------------------------------------------------------------------------------------
def _raster_drawer(episode, policy):
    """For a policy that reads `bev_raster` and a log that holds none of its kind (the env's default raster
    is stored where the env drew one): (frame, its observation) -> the raster the env would have drawn for
    it (`sparsead.training.rasters`, the policy's `RasterConfig`); else None."""
    from envs.policy import raster_config_of
    from envs.render import RasterConfig

    config = raster_config_of(policy)
    if config is None or ("bev_raster" in episode.obs and config == RasterConfig()):
        return None
    from sparsead.training.rasters import rasterizer_for

    rasterize = rasterizer_for([episode], config)
    return lambda f, obs: rasterize(np.array([f]), {k: np.asarray(v)[None] for k, v in obs.items()})[0]


def evaluate_open_loop(episode, policy) -> dict:
    """Run `policy` along the logged episode and score every frame; returns the METRIC_COLUMNS.

    `policy.reset(episode.meta.seed)` once, then `act` on every frame in order. Raises
    `PrivilegedPolicyError` for a privileged policy and `OpenLoopError` for an episode that
    cannot be replayed; a policy's own exception propagates (`open_loop_record` catches it).
    """
    if getattr(policy, "privileged", False):
        raise PrivilegedPolicyError(
            f"policy {_policy_name(policy)!r} is privileged (it reads the simulator's ground truth) and cannot be "
            f"evaluated open loop from a log; the expert's open-loop numbers are the ground-truth audit")
    _check_episode(episode)
    targets = _Targets(episode)
    policy.reset(episode.meta.seed)
    plans = np.zeros((episode.frames, PLAN_STEPS, 2))
    motion = {suffix: [] for suffix in MOTION_CONVENTIONS_BY_SUFFIX}
    perception, act_time = [], 0.0
    draw_raster = _raster_drawer(episode, policy)
    for f in range(episode.frames):
        obs = episode.observation(f)
        if draw_raster is not None:
            obs["bev_raster"] = draw_raster(f, obs)
        t0 = time.perf_counter()
        plan = policy.act(obs)
        act_time += time.perf_counter() - t0
        plans[f] = validate_waypoints(plan.waypoints_xy_m)
        predictions = getattr(plan, "predictions", None)
        if predictions is not None:
            for suffix, convention in MOTION_CONVENTIONS_BY_SUFFIX.items():
                motion[suffix].append(_motion_frame(obs, episode.labels, f, predictions, convention))
        extras = getattr(plan, "extras", None) or {}
        if extras.get("perception") is not None:
            perception.append(_perception_frame(obs, extras["perception"]))
    record: dict = {}
    accum: dict = {"version": ACCUM_VERSION, "horizon": {}, "motion": {}}
    for suffix, convention in PLAN_CONVENTIONS.items():
        sums = plan_sums(plans, targets, convention)
        record.update(plan_columns(sums, suffix))
        accum["horizon"][convention.name] = {k: v.to_list() for k, v in sums.items()}
    for suffix, convention in MOTION_CONVENTIONS_BY_SUFFIX.items():
        totals = motion_totals(motion[suffix])
        accum["motion"][convention.name] = totals if motion[suffix] else None
        values = motion_from_totals(totals, convention) if motion[suffix] else dict.fromkeys(MOTION_COLUMNS, math.nan)
        record.update({f"{k}{suffix}": float(values[k]) for k in MOTION_COLUMNS})
    if perception:
        acc = PerceptionAccumulation.of_frames(*zip(*perception))
        record.update(perception_metrics(acc))
        record.update(perception_accum=acc.encode(), perception_frames=len(perception))
    else:
        record.update(dict.fromkeys(PERCEPTION_COLUMNS, math.nan), perception_accum="", perception_frames=0)
    record.update(frames=int(episode.frames), act_time_s=float(act_time), motion_matching=MOTION_MATCHING,
                  open_loop_accum=json.dumps(accum, allow_nan=True))
    record.update(_pseudo_simulation(episode, plans))
    return {c: record[c] for c in METRIC_COLUMNS}


def _pseudo_simulation(episode, plans: np.ndarray) -> dict[str, float]:
    """The same plans executed non-reactively over their horizon and PDM-scored (`eval.pseudo_sim`), EPDMS on
    the map the logged observations show (`eval.epdms`)."""
    from envs.factory import ego_vehicle_model
    from scenarios.catalog import get_scenario

    try:
        vehicle = ego_vehicle_model(get_scenario(episode.meta.scenario))
    except KeyError:  # a scenario no longer shipped: its ego model is unknown
        return pseudo_sim_columns([])
    ticks = np.asarray(episode.labels["frame_tick"], dtype=np.int64)
    maps = frame_maps(episode.obs, episode.log.ego_boxes[ticks, :3])
    return pseudo_sim_columns(score_pseudo_plans(episode.log, ticks, plans, vehicle, maps))


def audit_sums(episode) -> dict[str, dict[str, HorizonSums]]:
    """The logged trajectory's own collision sums, every test UNmasked, per convention name:
    {"ours": {"gt_obj_col", "gt_obj_box_col", "gt_sparse_col"}, "published": {...}} (pool them across episodes)."""
    _check_episode(episode)
    targets = _Targets(episode)
    return {c.name: _audit_sums(targets, c) for c in PLAN_CONVENTIONS.values()}


def _audit_sums(t: _Targets, convention: PlanningConvention) -> dict[str, HorizonSums]:
    occ = occupancy_collision_sums(t.gt, t.gt, t.occ_boxes, t.occ_valid, t.gt_valid, convention=convention)
    return {"gt_obj_col": occ["gt_obj_col"], "gt_obj_box_col": occ["gt_obj_box_col"],
            "gt_sparse_col": _sparse_sums(t.gt, t, convention)["gt"]}


def ground_truth_audit(episode) -> dict:
    """The logged expert trajectory's own collision rates, every test UNmasked (AUDIT_COLUMNS), both conventions."""
    sums = audit_sums(episode)
    out: dict = {}
    for suffix, convention in PLAN_CONVENTIONS.items():
        for name, hs in sums[convention.name].items():
            inner = name[len("gt_"):]
            _flatten(out, name, hs.summary(inner), inner, suffix)
    out.update(frames=int(episode.frames), simulator=str(episode.meta.simulator))
    return {c: out[c] for c in AUDIT_COLUMNS}


def empty_metrics() -> dict:
    """The metric columns of a record with nothing measured (a failed evaluation)."""
    out = {c: math.nan for c in PLAN_COLUMNS + PUBLISHED_PLAN_COLUMNS + MOTION_COLUMNS + PUBLISHED_MOTION_COLUMNS
           + PERCEPTION_COLUMNS}
    out.update(perception_frames=0, frames=0, act_time_s=0.0, motion_matching=MOTION_MATCHING, open_loop_accum="",
               perception_accum="")
    out.update(pseudo_sim_columns([]))
    return out


def open_loop_record(episode, policy_name: str, policy) -> dict:
    """The results-store record of one open-loop evaluation (RECORD_BASE + METRIC_COLUMNS); never raises."""
    meta = getattr(episode, "meta", None)
    record = {"policy": str(policy_name), "scenario": str(getattr(meta, "scenario", "")),
              "seed": int(getattr(meta, "seed", -1)), "agents": OPEN_LOOP_AGENTS,
              "family": str(getattr(meta, "family", "")), "simulator": str(getattr(meta, "simulator", "")),
              "status": "failed", "error": ""}
    record.update(empty_metrics())
    try:
        from scenarios.catalog import get_scenario

        try:
            record["family"] = get_scenario(meta.scenario).family
        except KeyError:  # a scenario file no longer shipped: keep the family the shard recorded
            pass
        record.update(evaluate_open_loop(episode, policy))
        record["status"] = "ok"
    except Exception as err:  # one bad policy or shard must not end the run
        record["error"] = f"{type(err).__name__}: {err}"
    return record
