"""Per-episode perception accumulation: what is stored with an episode record and pooled afterwards.

A `PerceptionAccumulation` holds an episode's detection and map matches (per prediction: score,
TP flags per threshold, TP errors) and its tracking sequence (the raw tracked boxes and ground
truth, since AMOTA's score thresholds are set by the pooled data). `encode` / `decode` turn it
into one ASCII string for the results store; `perception_metrics` of one accumulation gives the
per-episode values, of many the pooled ones (detection and map matches concatenated, every
episode its own tracking sequence).
"""

from __future__ import annotations

import base64
import io
import math
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from eval.metrics.perception.common import DETECTION_CLASSES, MAP_CLASSES, class_name
from eval.metrics.perception.detection import (
    DETECTION_THRESHOLDS_M,
    TP_ERRORS,
    DetectionAccumulation,
    compute_detection,
)
from eval.metrics.perception.map import MAP_THRESHOLDS_M, MapAccumulation, compute_map
from eval.metrics.perception.tracking import TrackingSequence, compute_tracking
from eval.metrics.spec import Column, MetricSpec

ENCODING_PREFIX = "perception-npz-b64-v1:"  # the stored string's format tag


def _threshold_tag(th: float) -> str:
    return f"{th:.1f}".replace(".", "p") + "m"  # 0.5 -> "0p5m": a column-safe name


# Per-episode columns (pooled per policy by `eval.compare`); the choices are PERCEPTION_CHOICES.
DETECTION_SPEC = MetricSpec(
    name="detection",
    tier="perception",
    columns=(
        Column("det_map", "mAP"), Column("det_nds", "NDS*"), Column("det_mate_m", "mATE", unit="m"),
        Column("det_mase", "mASE"), Column("det_maoe_rad", "mAOE", unit="rad"), Column("det_mave_mps", "mAVE", unit="m/s"),
        *(Column(f"det_ap_{class_name(c)}", f"AP {class_name(c)}") for c in DETECTION_CLASSES),
    ),
    depends_on=("extras.perception", "agents", "agents_mask"),
)
TRACKING_SPEC = MetricSpec(
    name="tracking",
    tier="perception",
    columns=(Column("trk_amota", "AMOTA"), Column("trk_amotp_m", "AMOTP", unit="m"),
             Column("trk_id_switches", "IDS", unit="count", aggregation="sum")),
    depends_on=("extras.perception", "agents", "agent_ids", "agents_mask"),
)
MAP_SPEC = MetricSpec(
    name="map",
    tier="perception",
    columns=(
        Column("map_mean_ap", "map AP"),
        *(Column(f"map_ap_{class_name(c)}", class_name(c)) for c in MAP_CLASSES),
        *(Column(f"map_ap_{_threshold_tag(th)}", f"AP {th:.1f} m") for th in MAP_THRESHOLDS_M),
    ),
    depends_on=("extras.perception", "map_points", "map_types", "map_mask"),
)
DETECTION_COLUMNS = tuple(c.key for c in DETECTION_SPEC.columns)
TRACKING_COLUMNS = tuple(c.key for c in TRACKING_SPEC.columns)
MAP_COLUMNS = tuple(c.key for c in MAP_SPEC.columns)
PERCEPTION_COLUMNS = DETECTION_COLUMNS + TRACKING_COLUMNS + MAP_COLUMNS


@dataclass(frozen=True, eq=False)
class PerceptionAccumulation:
    """Detection and map matches of some frames, and their tracking sequences (one per episode)."""

    detection: DetectionAccumulation
    map: MapAccumulation
    tracking: tuple[TrackingSequence, ...]
    frames: int = 0

    @classmethod
    def of_frames(cls, detection: Iterable[DetectionAccumulation], map_frames: Iterable[MapAccumulation],
                  tracking: Iterable[TrackingSequence]) -> "PerceptionAccumulation":
        """One episode from its frames (`detection_frame`, `map_frame`, `tracking_frame` of each, in order)."""
        det = DetectionAccumulation.concatenate(detection)
        seq = TrackingSequence.of(tracking)
        return cls(det, MapAccumulation.concatenate(map_frames), (seq,), max(det.frames, seq.frames))

    @classmethod
    def pool(cls, parts: Iterable["PerceptionAccumulation"]) -> "PerceptionAccumulation":
        parts = list(parts)
        return cls(DetectionAccumulation.concatenate(p.detection for p in parts),
                   MapAccumulation.concatenate(p.map for p in parts),
                   tuple(s for p in parts for s in p.tracking), int(sum(p.frames for p in parts)))

    # ---- storage -------------------------------------------------------------------------------
    def encode(self) -> str:
        """One ASCII string (a compressed npz, base64) holding everything `decode` needs."""
        d, m = self.detection, self.map
        err_rows = np.flatnonzero(~np.isnan(d.tp_errors).all(axis=1))
        arrays = {
            "frames": np.int64(self.frames),
            "det_labels": d.labels.astype(np.int8), "det_scores": d.scores, "det_tp": _pack(d.tp),
            "det_err_rows": err_rows.astype(np.int64), "det_err": d.tp_errors[err_rows], "det_num_gt": d.num_gt,
            "det_frames": np.int64(d.frames),
            "map_labels": m.labels.astype(np.int8), "map_scores": m.scores, "map_tp": _pack(m.tp),
            "map_num_gt": m.num_gt, "map_frames": np.int64(m.frames),
            "trk_frames": np.array([s.frames for s in self.tracking], np.int64),
        }
        for k in ("gt_frame", "gt_id", "gt_label", "gt_xy", "pred_frame", "pred_id", "pred_label", "pred_xy",
                  "pred_score"):
            arrays[f"trk_{k}"] = np.concatenate([getattr(s, k) for s in self.tracking]) if self.tracking else \
                getattr(TrackingSequence.empty(), k)
        arrays["trk_gt_count"] = np.array([len(s.gt_id) for s in self.tracking], np.int64)
        arrays["trk_pred_count"] = np.array([len(s.pred_id) for s in self.tracking], np.int64)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        return ENCODING_PREFIX + base64.b64encode(buf.getvalue()).decode("ascii")

    @classmethod
    def decode(cls, text: str) -> "PerceptionAccumulation":
        if not isinstance(text, str) or not text.startswith(ENCODING_PREFIX):
            raise ValueError(f"not an encoded perception accumulation (expected the prefix {ENCODING_PREFIX!r})")
        with np.load(io.BytesIO(base64.b64decode(text[len(ENCODING_PREFIX):])), allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        n_det = len(a["det_labels"])
        err = np.full((n_det, len(TP_ERRORS)), np.nan)
        err[a["det_err_rows"]] = a["det_err"]
        det = DetectionAccumulation(a["det_labels"].astype(np.int64), a["det_scores"],
                                    _unpack(a["det_tp"], len(DETECTION_THRESHOLDS_M)), err, a["det_num_gt"], int(a["det_frames"]))
        mp = MapAccumulation(a["map_labels"].astype(np.int64), a["map_scores"], _unpack(a["map_tp"], len(MAP_THRESHOLDS_M)),
                             a["map_num_gt"], int(a["map_frames"]))
        seqs = []
        g_end, p_end = np.cumsum(a["trk_gt_count"]), np.cumsum(a["trk_pred_count"])
        for i, frames in enumerate(a["trk_frames"]):
            g = slice(int(g_end[i] - a["trk_gt_count"][i]), int(g_end[i]))
            p = slice(int(p_end[i] - a["trk_pred_count"][i]), int(p_end[i]))
            seqs.append(TrackingSequence(a["trk_gt_frame"][g], a["trk_gt_id"][g], a["trk_gt_label"][g],
                                         a["trk_gt_xy"][g], a["trk_pred_frame"][p], a["trk_pred_id"][p],
                                         a["trk_pred_label"][p], a["trk_pred_xy"][p], a["trk_pred_score"][p],
                                         int(frames)))
        return cls(det, mp, tuple(seqs), int(a["frames"]))


def _pack(flags: np.ndarray) -> np.ndarray:
    """(n, k <= 8) bool -> (n,) uint8 bit masks."""
    return (flags.astype(np.uint8) << np.arange(flags.shape[1], dtype=np.uint8)).sum(axis=1, dtype=np.uint8)


def _unpack(bits: np.ndarray, k: int) -> np.ndarray:
    """(n,) uint8 bit masks -> (n, k) bool."""
    return ((bits[:, None] >> np.arange(k, dtype=np.uint8)) & 1).astype(bool)


def perception_metrics(accumulations: PerceptionAccumulation | Iterable[PerceptionAccumulation]) -> dict[str, float]:
    """The PERCEPTION_COLUMNS of one accumulation (per-episode values) or of several pooled."""
    acc = accumulations if isinstance(accumulations, PerceptionAccumulation) else \
        PerceptionAccumulation.pool(accumulations)
    out = {c: math.nan for c in PERCEPTION_COLUMNS}
    if acc.frames == 0:
        return out
    det = compute_detection(acc.detection)
    out.update(det_map=det.mean_ap, det_nds=det.nds, det_mate_m=det.mate_m, det_mase=det.mase,
               det_maoe_rad=det.maoe_rad, det_mave_mps=det.mave_mps)
    for name, v in det.ap_per_class.items():
        out[f"det_ap_{name}"] = v
    trk = compute_tracking(acc.tracking)
    out.update(trk_amota=trk.amota, trk_amotp_m=trk.amotp_m, trk_id_switches=trk.id_switches)
    mp = compute_map(acc.map)
    out["map_mean_ap"] = mp.mean_ap
    for name, v in mp.ap_per_class.items():
        out[f"map_ap_{name}"] = v
    for th, v in mp.ap_per_threshold.items():
        out[f"map_ap_{_threshold_tag(th)}"] = v
    return {k: float(v) for k, v in out.items()}
