"""Open-loop evaluation: replay a logged expert episode and score a policy's plan at every frame.

The expert drove; at each 0.5 s frame the policy is shown the observation the expert saw and
its plan (and, where it predicts agents, its predictions) is scored against the logged future
with the nuScenes open-loop metrics of `eval.metrics.open_loop` (METRICS.md, "Open-loop
planning" and "Motion prediction"). Nothing is simulated: the policy's plans are never executed,
so its memory runs along the expert's log (frames in order, `reset(seed)` once, no reset between).

API::

    from sparsead.dataset import load_episode
    from eval.open_loop import evaluate_open_loop, ground_truth_audit, open_loop_record

    episode = load_episode("data/expert/episodes/merge__seed0__expert.npz")
    evaluate_open_loop(episode, policy)      # flat dict, the columns of METRIC_COLUMNS
    ground_truth_audit(episode)              # the logged expert's own collision rates (AUDIT_COLUMNS)
    open_loop_record(episode, "cv", policy)  # record for the results store; never raises

Choices (every one named here; `OPEN_LOOP_CHOICES` holds them for summaries):

- Batch = the episode's frames. Every rate is the protocol's: per waypoint, the mean over the
  frames whose ground truth is valid at that waypoint (and not masked); ``per_step`` takes the
  waypoint at 1 / 2 / 3 s, ``running_mean`` the mean of the per-waypoint means up to it (the
  ST-P3 / VAD order), ``avg`` the mean of the three (`eval.metrics.open_loop.common`). Collision
  values are fractions of frames in [0, 1]; L2 in metres. Waypoints past the log's end
  (`ego_future_valid` False, the last 2.5 s of an episode) are left out.
- Ground truth: `ego_future_xy_m` / `ego_future_valid` (the logged expert); agents: every logged
  agent's box at the same future tick (`sparsead.dataset.future_agent_boxes`), padded over frames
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
  over the episode's frames (`aggregate_motion`); NaN when the policy never predicts.
- Privileged policies (the expert) are refused: they read the simulator, which a log replay has not.
- Only clean expert episodes (source "expert") are replayed: in DART / DAgger shards the logged
  future is not the expert's driving. The frame spacing must be 0.5 s (plan_hz 2).
- ``act_time_s`` is the total time spent in `policy.act` over the episode, as in closed loop.
"""

from __future__ import annotations

import math
import time

import numpy as np

from envs.scene import AgentClass
from envs.trajectory import PLAN_DT_S, PLAN_STEPS, validate_waypoints
from eval.metrics.open_loop import (
    MOTION_MATCHING,
    aggregate_motion,
    l2_errors,
    motion_frame_metrics,
    occupancy_collisions,
    sparse_collision_flags,
    sparse_collisions,
    summarise_horizon,
)
from eval.metrics.open_loop.common import PER_STEP, RUNNING_MEAN

OPEN_LOOP_AGENTS = "open-loop"  # the `agents` field of an open-loop record (closed loop: reactive / replay)
CONVENTIONS = (PER_STEP, RUNNING_MEAN)
HORIZONS = ("1s", "2s", "3s", "avg")
OCCUPANCY_CLASSES = (AgentClass.VEHICLE, AgentClass.PEDESTRIAN, AgentClass.CYCLIST)
REPLAYABLE_SOURCES = ("expert",)

_PLAN_METRICS = ("l2", "obj_col", "obj_box_col", "sparse_col", "sparse_col_unmasked")
_AUDIT_METRICS = ("obj_col", "obj_box_col", "sparse_col")
MOTION_COLUMNS = ("min_ade_m", "min_fde_m", "miss_rate", "epa")


def _columns(metrics, prefix: str = "") -> tuple[str, ...]:
    return tuple(f"{prefix}{m}_{h}__{c}" for c in CONVENTIONS for m in metrics for h in HORIZONS)


PLAN_COLUMNS = _columns(_PLAN_METRICS)
METRIC_COLUMNS = PLAN_COLUMNS + MOTION_COLUMNS + ("frames", "act_time_s", "motion_matching")
AUDIT_COLUMNS = _columns(_AUDIT_METRICS, "gt_") + ("frames", "simulator")
RECORD_BASE = ("policy", "scenario", "seed", "agents", "family", "simulator", "status", "error")

OPEN_LOOP_CHOICES = {
    "batch": "the episode's frames; per waypoint the mean over valid frames, then per_step / running_mean",
    "occupancy_ego": "fixed nuScenes box 4.084 x 1.85 m, 0.5 m ahead, unrotated",
    "occupancy_classes": "vehicle, pedestrian, cyclist (static obstacles not rasterised)",
    "sparse_ego": "the ego's real box from ego_status[3:5], heading from the plan",
    "sparse_classes": "every logged agent, static obstacles included",
    "masks": "obj_col / obj_box_col / sparse_col GT-masked, sparse_col_unmasked and the gt_ audit unmasked",
    "motion_matching": MOTION_MATCHING,
    "motion_current_xy": "the observed centre of the predicted agent's id",
    "motion_frames": "frames where the policy returns predictions",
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
        from sparsead.dataset import future_agent_boxes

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


def _sparse(plans: np.ndarray, t: _Targets) -> dict:
    """Sparse collision rates with the ego's real size (`sparse_collisions`' dict)."""
    sizes = np.unique(t.ego_size, axis=0)
    if len(sizes) == 1:
        length, width = sizes[0]
        return sparse_collisions(plans, t.gt, t.boxes, t.valid, t.gt_valid, float(length), float(width))
    # The API takes one ego size per call: flag the frames of each size, then reduce as the API does.
    col = np.zeros(t.gt_valid.shape, dtype=bool)
    gt_col = np.zeros(t.gt_valid.shape, dtype=bool)
    for length, width in sizes:
        rows = np.flatnonzero((t.ego_size == (length, width)).all(axis=1))
        col[rows] = sparse_collision_flags(plans[rows], t.boxes[rows], t.valid[rows], float(length), float(width))
        gt_col[rows] = sparse_collision_flags(t.gt[rows], t.boxes[rows], t.valid[rows], float(length), float(width))
    return {
        "unmasked": summarise_horizon(col, t.gt_valid, "col"),
        "gt_masked": summarise_horizon(col, t.gt_valid & ~gt_col, "col"),
        "gt": summarise_horizon(gt_col, t.gt_valid, "col"),
    }


def _flatten(out: dict, name: str, summary: dict, inner: str) -> None:
    """{"per_step": {f"{inner}_1s": v, ...}, ...} -> out[f"{name}_1s__per_step"] = v, ..."""
    for conv in CONVENTIONS:
        for h in HORIZONS:
            out[f"{name}_{h}__{conv}"] = float(summary[conv][f"{inner}_{h}"])


def score_plans(plans: np.ndarray, targets: _Targets) -> dict:
    """(F, 6, 2) plans of one episode -> the PLAN_COLUMNS."""
    out: dict = {}
    _flatten(out, "l2", l2_errors(plans, targets.gt, targets.gt_valid), "l2")
    occ = occupancy_collisions(plans, targets.gt, targets.occ_boxes, targets.occ_valid, targets.gt_valid)
    _flatten(out, "obj_col", occ["obj_col"], "obj_col")
    _flatten(out, "obj_box_col", occ["obj_box_col"], "obj_box_col")
    sparse = _sparse(plans, targets)
    _flatten(out, "sparse_col", sparse["gt_masked"], "col")
    _flatten(out, "sparse_col_unmasked", sparse["unmasked"], "col")
    return {c: out[c] for c in PLAN_COLUMNS}


def _motion_frame(obs: dict, labels: dict, frame: int, predictions):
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
                                gt_trajs, gt_valid, agents_xy)


# ----------------------------------------------------------------------------------------------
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
    motion, act_time = [], 0.0
    for f in range(episode.frames):
        obs = episode.observation(f)
        t0 = time.perf_counter()
        plan = policy.act(obs)
        act_time += time.perf_counter() - t0
        plans[f] = validate_waypoints(plan.waypoints_xy_m)
        predictions = getattr(plan, "predictions", None)
        if predictions is not None:
            motion.append(_motion_frame(obs, episode.labels, f, predictions))
    record = score_plans(plans, targets)
    if motion:
        record.update({k: float(v) for k, v in aggregate_motion(motion).items()})
    else:
        record.update({k: math.nan for k in MOTION_COLUMNS})
    record.update(frames=int(episode.frames), act_time_s=float(act_time), motion_matching=MOTION_MATCHING)
    return {c: record[c] for c in METRIC_COLUMNS}


def ground_truth_audit(episode) -> dict:
    """The logged expert trajectory's own collision rates, every test UNmasked (AUDIT_COLUMNS)."""
    _check_episode(episode)
    t = _Targets(episode)
    out: dict = {}
    occ = occupancy_collisions(t.gt, t.gt, t.occ_boxes, t.occ_valid, t.gt_valid)
    _flatten(out, "gt_obj_col", occ["gt_obj_col"], "obj_col")
    _flatten(out, "gt_obj_box_col", occ["gt_obj_box_col"], "obj_box_col")
    _flatten(out, "gt_sparse_col", _sparse(t.gt, t)["gt"], "col")
    out.update(frames=int(episode.frames), simulator=str(episode.meta.simulator))
    return {c: out[c] for c in AUDIT_COLUMNS}


def empty_metrics() -> dict:
    """The metric columns of a record with nothing measured (a failed evaluation)."""
    out = {c: math.nan for c in PLAN_COLUMNS + MOTION_COLUMNS}
    out.update(frames=0, act_time_s=0.0, motion_matching=MOTION_MATCHING)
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
