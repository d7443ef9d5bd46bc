"""Perception metrics (METRICS.md, "Perception"), one module per metric family, plain numpy.

- `detection`: the nuScenes detection protocol (mAP over centre-distance thresholds 0.5 / 1 / 2 /
  4 m; mATE, mASE, mAOE, mAVE; NDS with four TP terms: the nuScenes NDS has a fifth, attributes,
  which we do not have).
- `tracking`: the nuScenes tracking protocol (AMOTA, AMOTP, ID switches; 2 m matching).
- `map`: the MapTR protocol (AP per map class over Chamfer thresholds 0.5 / 1.0 / 1.5 m).
- `episode`: an episode's accumulation of all three (stored with the open-loop record as one
  string) and `perception_metrics`, per episode or pooled over episodes.

Each family has a per-frame function that matches one frame into an accumulation and a
``compute_*`` that turns one accumulation, or many pooled, into the metrics. Inputs are in the
ego frame (x forward, y left, m; yaw rad; m/s). Example::

    import numpy as np
    from eval.metrics.perception import compute_detection, detection_frame

    gt = np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 5.0, 0.0]])      # (g, 7) x, y, yaw, l, w, vx, vy
    pred = np.array([[10.3, 0.0, 0.1, 4.0, 2.0, 5.0, 0.0]])    # 0.3 m off, 0.1 rad
    frame = detection_frame(pred, [0.9], [0], gt, [0])          # class 0: AgentClass.VEHICLE
    compute_detection([frame]).mean_ap                          # 1.0 (to rounding): matched at every threshold
    compute_detection([frame]).mate_m                           # 0.3 m

Every choice is named in `PERCEPTION_CHOICES` (written into summary.json and compare.json).
"""

from eval.metrics.perception.common import (
    DETECTION_CLASSES,
    MAP_CLASSES,
    PERCEPTION_RANGE_M,
    TRACKING_CLASSES,
)
from eval.metrics.perception.detection import (
    DETECTION_THRESHOLDS_M,
    MIN_PRECISION,
    MIN_RECALL,
    RECALL_POINTS,
    TP_ERRORS,
    TP_THRESHOLD_M,
    DetectionAccumulation,
    DetectionResult,
    aligned_iou,
    calc_ap,
    calc_tp,
    compute_detection,
    detection_frame,
)
from eval.metrics.perception.episode import (
    DETECTION_COLUMNS,
    MAP_COLUMNS,
    PERCEPTION_COLUMNS,
    TRACKING_COLUMNS,
    PerceptionAccumulation,
    perception_metrics,
)
from eval.metrics.perception.map import (
    MAP_RESAMPLE_POINTS,
    MAP_THRESHOLDS_M,
    MapAccumulation,
    MapResult,
    average_precision_area,
    chamfer_distance,
    compute_map,
    map_frame,
    resample_polylines,
)
from eval.metrics.perception.tracking import (
    RECALL_THRESHOLDS,
    TRACKING_DISTANCE_M,
    UNTRACKED_ID,
    TrackingResult,
    TrackingSequence,
    compute_tracking,
    recall_thresholds,
    tracking_frame,
)

NDS_NOTE = ("NDS here = (5 mAP + sum over mATE, mASE, mAOE, mAVE of (1 - min(1, err))) / 9: the nuScenes NDS "
            "has a fifth TP term (attributes, mAAE) and divides by 10; we have no attributes")

PERCEPTION_CHOICES = {
    "range": f"square |x|, |y| <= {PERCEPTION_RANGE_M} m in the ego frame (the observation's and SparseAD's "
             "perception range), by box centre, for ground truth and predictions alike (a map element counts when "
             "one of its resampled points is inside); not nuScenes' per-class radii (50 m cars, 40 m pedestrians, "
             "30 m barriers ...) nor MapTR's 30 m x 60 m patch",
    "ground_truth": "the observation's agent slots (agents_mask: the 32 nearest agents, ids agent_ids) and map "
                    "elements (map_mask: the 48 nearest, whole polylines as observed, not clipped to the range); "
                    "no lidar-point or visibility filter (nuScenes drops boxes without points)",
    "predictions": "extras['perception'] of the policy: every decoded non-padding query, unthresholded; frames "
                   "where a policy returns none are left out; a policy that never returns any has no perception "
                   "metrics (NaN, shown as '-')",
    "detection_classes": "vehicle, pedestrian, cyclist, static (envs.scene.AgentClass); matching within a class",
    "detection_matching": "nuscenes-devkit accumulate, as we understand it: predictions by decreasing score (ties: "
                          "the later first) take the nearest unmatched ground truth of their class and frame by BEV "
                          f"centre distance, a TP when strictly below the threshold; thresholds {DETECTION_THRESHOLDS_M} m",
    "detection_ap": f"nuscenes-devkit accumulate / calc_ap: precision interpolated at {RECALL_POINTS} recall points "
                    f"(np.interp, 0 beyond the largest recall), recall <= {MIN_RECALL} dropped, precision - "
                    f"{MIN_PRECISION} clipped at 0, divided by {1 - MIN_PRECISION:g}",
    "detection_mean": "mAP = mean over the classes present in the ground truth (pooled) and the 4 thresholds; "
                      "nuScenes averages its 10 fixed classes, an absent class counting AP 0",
    "tp_errors": f"at {TP_THRESHOLD_M} m, nuscenes-devkit accumulate / calc_tp as we understand them: cumulative "
                 "mean over the TPs in score order, interpolated at the recall points' confidences, mean from "
                 "recall 0.11 to the largest recall reached (1 if that is <= 0.1); mTP = mean over classes present",
    "mate": "BEV centre distance, m",
    "mase": "1 - IoU of the BEV rectangles (length x width) with centre and yaw aligned; nuScenes uses 3D volumes "
            "(w x l x h)",
    "maoe": "|yaw difference| wrapped to [0, pi], period 2 pi for every class (nuScenes: pi for barriers)",
    "mave": "velocity L2 (vx, vy), m/s, for every class (nuScenes leaves it out for cones and barriers)",
    "nds": NDS_NOTE,
    "tracking_classes": "vehicle, pedestrian, cyclist (static obstacles are not tracked)",
    "tracking_predictions": f"predictions with a track id != {UNTRACKED_ID} (0: not tracked), the detection score "
                            "as tracking score; an id repeated within a frame keeps its highest-scoring box; one "
                            "episode = one sequence (nuScenes scene), ids do not carry across episodes",
    "tracking_matching": f"CLEAR MOT as py-motmetrics' MOTAccumulator (used by nuscenes-devkit), as we understand "
                         f"it: an object keeps its last matched track while both are present and < "
                         f"{TRACKING_DISTANCE_M} m apart, the rest by the Hungarian method on centre distance "
                         f"(< {TRACKING_DISTANCE_M} m); a match to another track than the last is an ID switch",
    "amota": f"nuscenes-devkit TrackingEvaluation.accumulate / compute_thresholds and mot.motar: score thresholds "
             f"at {RECALL_THRESHOLDS} recall points linspace(0.1, 1) from the pooled match scores; MOTAR = max(0, "
             "1 - (IDS + FP + FN - (1 - r) GT) / (r GT)), r = matches / GT with motmetrics' matches, ID switches "
             "excluded (as we read it, the switches then cancel out of MOTAR and only cap the recall); AMOTA = "
             "mean MOTAR (0 where the recall is not reached), AMOTP = mean MOTP, m (2 m where not reached); mean "
             "over the classes present",
    "tracking_no_match": "a class with ground truth but no matched track scores AMOTA 0 and AMOTP 2 m (nuScenes' "
                         "code gives NaN, which its class mean then skips)",
    "id_switches": "at the threshold of the best MOTA (the first if tied), summed over classes",
    "map_classes": "divider, crossing, boundary (MapTR's three) and centerline (ours) (envs.scene.MapElementType)",
    "map_resample_points": f"{MAP_RESAMPLE_POINTS} points equally spaced in arclength, predictions and ground "
                           "truth (MapTR's fixed_ptsnum_per_line)",
    "map_distance": "Chamfer = (mean over A of the nearest distance to B + mean over B of the nearest to A) / 2, "
                    "m (MapTR custom_polyline_score 'chamfer', as we understand it)",
    "map_matching": "MapTR custom_tpfp_gen, as we understand it: predictions by decreasing score (ties: the earlier "
                    "first), each against its nearest ground truth of the class only; a TP when that Chamfer "
                    "distance is strictly below the threshold (METRICS.md; MapTR's code accepts equality) and that "
                    "ground truth is not yet taken, else FP",
    "map_ap": f"VOC 'area' AP (MapTR average_precision) over the pooled frames, thresholds {MAP_THRESHOLDS_M} m; "
              "mean AP = mean over the classes present in the ground truth and the thresholds",
    "pooling": "per episode, every prediction's score, TP flags and TP errors and the tracking sequence are stored "
               "with the open-loop record (column perception_accum) and pooled per policy by concatenation: "
               "pooled AP is the AP of all frames of all episodes; the record's columns hold the per-episode values",
}

__all__ = [
    "DETECTION_CLASSES", "DETECTION_COLUMNS", "DETECTION_THRESHOLDS_M", "MAP_CLASSES", "MAP_COLUMNS",
    "MAP_RESAMPLE_POINTS", "MAP_THRESHOLDS_M", "MIN_PRECISION", "MIN_RECALL", "NDS_NOTE", "PERCEPTION_CHOICES",
    "PERCEPTION_COLUMNS", "PERCEPTION_RANGE_M", "RECALL_POINTS", "RECALL_THRESHOLDS", "TP_ERRORS", "TP_THRESHOLD_M",
    "TRACKING_CLASSES", "TRACKING_COLUMNS", "TRACKING_DISTANCE_M", "UNTRACKED_ID",
    "DetectionAccumulation", "DetectionResult", "MapAccumulation", "MapResult", "PerceptionAccumulation",
    "TrackingResult", "TrackingSequence",
    "aligned_iou", "average_precision_area", "calc_ap", "calc_tp", "chamfer_distance", "compute_detection",
    "compute_map", "compute_tracking", "detection_frame", "map_frame", "perception_metrics", "recall_thresholds",
    "resample_polylines", "tracking_frame",
]
