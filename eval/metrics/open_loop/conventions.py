"""Named, selectable conventions of the open-loop planning metrics: ours (METRICS.md) and the published code's.

Our numbers follow `shared/METRICS.md`; the published evaluation scripts that users compare
against make other choices. Each choice is a field of `PlanningConvention`; `OURS` (the default
everywhere) and `PUBLISHED` (what ST-P3 / UniAD / VAD / SparseDrive's released code does, as we
understand that code) are the two presets, and any mix can be built for an ablation::

    from eval.metrics.open_loop import PUBLISHED, PlanningConvention, occupancy_collisions
    occupancy_collisions(plans, gt, agents, convention=PUBLISHED)
    occupancy_collisions(plans, gt, agents, convention=PlanningConvention(occupancy_raster="polygon_fill"))

`CONVENTION_CHOICES` describes every field: its alternatives, which one each preset uses, the
published code it comes from and the metrics it affects. The motion-metric conventions (ViP3D's
script) live beside the motion metric, `eval.metrics.open_loop.motion.MotionConvention`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

# partial_future: a sample whose logged future is shorter than the horizon (the end of a log).
PER_WAYPOINT = "per_waypoint"  # ours: each waypoint counts where its ground truth exists
SKIP_INCOMPLETE_SAMPLE = "skip_incomplete_sample"  # VAD, SparseDrive: the whole sample is left out
# gt_mask_denominator: what a step masked by the ground-truth collision does.
EXCLUDE_MASKED = "exclude_from_denominator"  # ours: the step leaves numerator and denominator
COUNT_MASKED_AS_NO_COLLISION = "count_as_no_collision"  # published: it stays in the denominator as a 0
# obj_col_gt_mask: which ground-truth test masks obj_col.
OWN_TEST = "own_test"  # ours: obj_col by the ground truth's obj_col, obj_box_col by its obj_box_col
BOX_TEST = "box_test"  # published: both by the ground truth's box test
# occupancy_raster: which cells an agent box occupies.
CELL_CENTRE = "cell_centre_in_box"  # ours: cells whose centre lies in the box (a small box may occupy none)
POLYGON_FILL = "polygon_fill"  # ST-P3 / UniAD / VAD: corners rounded to cells, polygon filled (>= 1 cell)
# sparse_box_centre: where the ego box of the sparse test sits.
AT_WAYPOINT = "at_waypoint"  # ours: centred on the waypoint
AHEAD_ALONG_HEADING = "0.5m_ahead_along_heading"  # SparseDrive: 0.5 m ahead along the box heading
# sparse_heading: the ego heading of the sparse test.
BACKWARD_DIFFERENCE = "backward_difference_hold_per_step"  # ours (METRICS.md)
CENTRAL_DIFFERENCE = "central_difference_hold_if_total_short"  # SparseDrive

_ALTERNATIVES = {
    "partial_future": (PER_WAYPOINT, SKIP_INCOMPLETE_SAMPLE),
    "gt_mask_denominator": (EXCLUDE_MASKED, COUNT_MASKED_AS_NO_COLLISION),
    "obj_col_gt_mask": (OWN_TEST, BOX_TEST),
    "occupancy_raster": (CELL_CENTRE, POLYGON_FILL),
    "sparse_box_centre": (AT_WAYPOINT, AHEAD_ALONG_HEADING),
    "sparse_heading": (BACKWARD_DIFFERENCE, CENTRAL_DIFFERENCE),
}


@dataclass(frozen=True)
class PlanningConvention:
    """One choice per field (see `CONVENTION_CHOICES`); the defaults are ours, METRICS.md (`OURS`); a mix
    built for an ablation is named "custom" unless named."""

    name: str = "custom"
    partial_future: str = PER_WAYPOINT
    gt_mask_denominator: str = EXCLUDE_MASKED
    obj_col_gt_mask: str = OWN_TEST
    occupancy_raster: str = CELL_CENTRE
    sparse_box_centre: str = AT_WAYPOINT
    sparse_heading: str = BACKWARD_DIFFERENCE

    def __post_init__(self) -> None:
        for f, allowed in _ALTERNATIVES.items():
            value = getattr(self, f)
            if value not in allowed:
                raise ValueError(f"PlanningConvention.{f} must be one of {allowed}, got {value!r}")

    def choices(self) -> dict[str, str]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}


OURS = PlanningConvention(name="ours")
PUBLISHED = PlanningConvention(
    name="published",
    partial_future=SKIP_INCOMPLETE_SAMPLE,
    gt_mask_denominator=COUNT_MASKED_AS_NO_COLLISION,
    obj_col_gt_mask=BOX_TEST,
    occupancy_raster=POLYGON_FILL,
    sparse_box_centre=AHEAD_ALONG_HEADING,
    sparse_heading=CENTRAL_DIFFERENCE,
)
CONVENTIONS = {OURS.name: OURS, PUBLISHED.name: PUBLISHED}

_STP3 = "ST-P3 planning_metrics.py PlanningMetric.evaluate_coll / compute"
_UNIAD = "UniAD planning_metric.py PlanningMetric.evaluate_coll / compute"
_VAD = "VAD planning_metric.py (metric_stp3) PlanningMetric.evaluate_coll; VAD compute_planner_metric_stp3"
_SPARSEDRIVE_FILE = "SparseDrive projects/mmdet3d_plugin/datasets/evaluation/planning/planning_eval.py"
_SPARSEDRIVE = f"{_SPARSEDRIVE_FILE} PlanningMetric.evaluate_coll / compute"

CONVENTION_CHOICES: dict[str, dict] = {
    "partial_future": {
        "alternatives": {
            PER_WAYPOINT: "each waypoint counts where its ground truth exists (the batch mean per waypoint "
                          "is over the samples valid there)",
            SKIP_INCOMPLETE_SAMPLE: "a sample whose logged future is incomplete (any of the 6 waypoints missing) "
                                    "is left out of every metric",
        },
        "ours": PER_WAYPOINT, "published": SKIP_INCOMPLETE_SAMPLE,
        "published_code": ["VAD compute_planner_metric_stp3 (fut_valid_flag) and its dataset's evaluate",
                           f"{_SPARSEDRIVE_FILE} planning_eval (incomplete gt skipped)"],
        "metrics": ["l2", "obj_col", "obj_box_col", "sparse_col", "sparse_col_unmasked", "gt_ audit"],
    },
    "gt_mask_denominator": {
        "alternatives": {
            EXCLUDE_MASKED: "a step where the logged trajectory itself collides leaves numerator and denominator",
            COUNT_MASKED_AS_NO_COLLISION: "it stays in the denominator as a non-collision (rate over all samples)",
        },
        "ours": EXCLUDE_MASKED, "published": COUNT_MASKED_AS_NO_COLLISION,
        "published_code": [_STP3, _UNIAD, _VAD, _SPARSEDRIVE],
        "metrics": ["obj_col", "obj_box_col", "sparse_col"],
    },
    "obj_col_gt_mask": {
        "alternatives": {
            OWN_TEST: "obj_col is masked by the ground truth's obj_col, obj_box_col by its obj_box_col",
            BOX_TEST: "both are masked by the ground truth's box test (obj_box_col)",
        },
        "ours": OWN_TEST, "published": BOX_TEST,
        "published_code": [_STP3, _UNIAD, _VAD],
        "metrics": ["obj_col"],
    },
    "occupancy_raster": {
        "alternatives": {
            CELL_CENTRE: "a cell is occupied when its centre lies in an agent box (edges included): a box "
                         "smaller than a cell (a pedestrian) can occupy no cell at all",
            POLYGON_FILL: "the box corners are rounded to the nearest cell and the polygon is filled, edges "
                          "included (cv2.fillPoly as we understand it): every box in the grid marks >= 1 cell. "
                          "The published code's half-cell pixel-origin offsets are not reproduced",
        },
        "ours": CELL_CENTRE, "published": POLYGON_FILL,
        "published_code": ["ST-P3 data/nuscenes get_birds_eye_view_label (cv2.fillPoly)",
                           "UniAD / VAD planning_metric.py PlanningMetric.get_birds_eye_view_label, "
                           "_get_poly_region_in_image (cv2.fillPoly)"],
        "metrics": ["obj_col", "obj_box_col", "gt_obj_col", "gt_obj_box_col"],
    },
    "sparse_box_centre": {
        "alternatives": {
            AT_WAYPOINT: "the ego box is centred on the waypoint (our waypoints are the box centre)",
            AHEAD_ALONG_HEADING: "the ego box centre is 0.5 m ahead of the waypoint along the box heading",
        },
        "ours": AT_WAYPOINT, "published": AHEAD_ALONG_HEADING,
        "published_code": [f"{_SPARSEDRIVE_FILE} check_collision"],
        "metrics": ["sparse_col", "sparse_col_unmasked", "gt_sparse_col"],
    },
    "sparse_heading": {
        "alternatives": {
            BACKWARD_DIFFERENCE: "heading of waypoint k = direction of waypoint k - waypoint k-1 (the first from "
                                 "the origin); a step shorter than 0.5 m keeps the previous heading (METRICS.md)",
            CENTRAL_DIFFERENCE: "heading of waypoint k = direction of waypoint k+1 - waypoint k-1 (the origin "
                                "before the first, a backward difference at the last); only when the whole "
                                "trajectory moves less than 0.5 m (first to last waypoint) is the heading held, "
                                "straight ahead, for every step",
        },
        "ours": BACKWARD_DIFFERENCE, "published": CENTRAL_DIFFERENCE,
        "published_code": [f"{_SPARSEDRIVE_FILE} get_yaw"],
        "metrics": ["sparse_col", "sparse_col_unmasked", "gt_sparse_col"],
    },
}


def sample_valid(gt_valid: np.ndarray, convention: PlanningConvention) -> np.ndarray:
    """(B, 6) ground-truth validity -> (B, 6) the steps that count under `convention.partial_future`."""
    gt_valid = np.asarray(gt_valid, dtype=bool)
    if convention.partial_future == SKIP_INCOMPLETE_SAMPLE:
        return gt_valid & gt_valid.all(axis=1, keepdims=True)
    return gt_valid


def gt_masked(flags: np.ndarray, gt_flags: np.ndarray, valid: np.ndarray,
              convention: PlanningConvention) -> tuple[np.ndarray, np.ndarray]:
    """(B, 6) plan flags, ground-truth flags, valid steps -> (values, valid) of the GT-masked rate."""
    if convention.gt_mask_denominator == COUNT_MASKED_AS_NO_COLLISION:
        return flags & ~gt_flags, valid
    return flags, valid & ~gt_flags
