"""Open-loop planning metrics (METRICS.md, section "Open-loop planning"), one module per metric.

Plain numpy in, dicts of floats out. Inputs are in the ego frame at the current time (x forward,
y left, metres): plans and gt_plans (B, 6, 2) at 0.5 s spacing; agent_boxes (B, 6, N, 5) the
ground-truth boxes (x, y, yaw, length, width) at the same 6 future times, agent_valid (B, 6, N).
Every horizon metric is reported in both conventions, "per_step" (UniAD) and "running_mean"
(ST-P3 / VAD), see `eval.metrics.open_loop.common`. Waypoints must be finite (a NaN waypoint is a
ValueError naming the argument).

Where the published evaluation code differs from METRICS.md, each difference is a named field of
`PlanningConvention` (planning) or `MotionConvention` (motion); every metric takes
``convention=`` and defaults to ours (`OURS`, `MOTION_OURS`); `PUBLISHED` / `MOTION_PUBLISHED`
are the published code's choices as we understand them (`CONVENTION_CHOICES`,
`MOTION_CONVENTION_CHOICES` name each with its code). The ``*_sums`` functions return the
per-waypoint sums and counts (`HorizonSums`) that pool exactly across batches.

Example::

    import numpy as np
    from eval.metrics.open_loop import PUBLISHED, l2_errors, occupancy_collisions, sparse_collisions

    t = np.arange(1, 7) * 0.5
    gt = np.stack([5.0 * t, np.zeros(6)], -1)[None]  # (1, 6, 2): 5 m/s straight ahead
    plan = gt + np.array([0.0, 1.0])                 # 1 m to the left throughout
    l2_errors(plan, gt)["per_step"]["l2_3s"]         # 1.0
    agents = np.array([[[[20.0, 0.0, 0.0, 4.0, 2.0]]] * 6])  # (1, 6, 1, 5): a parked car ahead
    occupancy_collisions(plan, gt, agents)["obj_box_col"]["running_mean"]["obj_box_col_avg"]
    sparse_collisions(plan, gt, agents)["gt_masked"]["per_step"]["col_3s"]
    sparse_collisions(plan, gt, agents, convention=PUBLISHED)["gt_masked"]["per_step"]["col_3s"]
"""

from eval.metrics.open_loop.command import COMMAND_LATERAL_THRESHOLD_M, command_from_future
from eval.metrics.open_loop.common import (
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    NUM_WAYPOINTS,
    WAYPOINT_DT_S,
    HorizonSums,
    summarise_horizon,
)
from eval.metrics.open_loop.conventions import (
    CONVENTION_CHOICES,
    CONVENTIONS,
    OURS,
    PUBLISHED,
    PlanningConvention,
)
from eval.metrics.open_loop.l2 import SPEC as L2_SPEC
from eval.metrics.open_loop.l2 import l2_errors, l2_sums
from eval.metrics.open_loop.motion import SPEC as MOTION_SPEC
from eval.metrics.open_loop.motion import (
    MOTION_CONVENTION_CHOICES,
    MOTION_CONVENTIONS,
    MOTION_MATCHING,
    MOTION_MODES,
    MOTION_OURS,
    MOTION_PUBLISHED,
    MOTION_STEPS,
    MotionConvention,
    MotionFrameResult,
    aggregate_motion,
    match_greedy_by_confidence,
    match_hungarian,
    motion_frame_metrics,
    motion_from_totals,
    motion_totals,
)
from eval.metrics.open_loop.occupancy_collision import (
    OBJ_BOX_COL_SPEC,
    OBJ_COL_SPEC,
    BevGrid,
    OccupancyEgo,
    occupancy_collision_flags,
    occupancy_collision_sums,
    occupancy_collisions,
    rasterise_boxes,
)
from eval.metrics.open_loop.sparse_collision import (
    SPARSE_COL_SPEC,
    SPARSE_COL_UNMASKED_SPEC,
    plan_headings,
    sparse_collision_flags,
    sparse_collision_sums,
    sparse_collisions,
)

# The planning metrics in the records' column order (eval.open_loop), then motion.
PLAN_SPECS = (L2_SPEC, OBJ_COL_SPEC, OBJ_BOX_COL_SPEC, SPARSE_COL_SPEC, SPARSE_COL_UNMASKED_SPEC)
OPEN_LOOP_SPECS = (*PLAN_SPECS, MOTION_SPEC)

__all__ = [
    "OPEN_LOOP_SPECS",
    "PLAN_SPECS",
    "MOTION_SPEC",
    "COMMAND_LATERAL_THRESHOLD_M",
    "CONVENTIONS",
    "CONVENTION_CHOICES",
    "EGO_LENGTH_M",
    "EGO_WIDTH_M",
    "MOTION_CONVENTIONS",
    "MOTION_CONVENTION_CHOICES",
    "MOTION_MATCHING",
    "MOTION_MODES",
    "MOTION_OURS",
    "MOTION_PUBLISHED",
    "MOTION_STEPS",
    "NUM_WAYPOINTS",
    "OURS",
    "PUBLISHED",
    "WAYPOINT_DT_S",
    "BevGrid",
    "HorizonSums",
    "MotionConvention",
    "MotionFrameResult",
    "OccupancyEgo",
    "PlanningConvention",
    "aggregate_motion",
    "command_from_future",
    "l2_errors",
    "l2_sums",
    "match_greedy_by_confidence",
    "match_hungarian",
    "motion_frame_metrics",
    "motion_from_totals",
    "motion_totals",
    "occupancy_collision_flags",
    "occupancy_collision_sums",
    "occupancy_collisions",
    "plan_headings",
    "rasterise_boxes",
    "sparse_collision_flags",
    "sparse_collision_sums",
    "sparse_collisions",
    "summarise_horizon",
]
