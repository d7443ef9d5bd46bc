"""Every SparseAD hyperparameter in one frozen dataclass, with the three named sizes.

`tiny` is for tests (a forward pass takes milliseconds), `small` is the default (trains on two
CPU cores in minutes, `act` well under 100 ms), `base` has the paper's widths and query counts
(256 channels, 644 + 256 detection queries, [25, 35, 15, 30] map queries, M = 5).

Per-map-class tuples are indexed by `envs.scene.MapElementType`:
(CENTERLINE, DIVIDER, BOUNDARY, CROSSING). The paper's classes map as Lane -> CENTERLINE,
Divider -> DIVIDER, Road Segment -> BOUNDARY, Cross -> CROSSING.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, fields
from typing import Any

NUM_AGENT_CLASSES = 4  # envs.scene.AgentClass
NUM_MAP_CLASSES = 4  # envs.scene.MapElementType
NUM_COMMANDS = 3  # envs.scene.Command
TOKEN_SOURCE_NAMES = ("ground_truth", "raster", "dense_bev")  # sparsead.tokens.token_source_classes() (kept in step by a test)
NUM_EGO_STATUS = 3  # decoded: speed m/s, longitudinal accel m/s^2, yaw rate rad/s


@dataclass(frozen=True)
class SparseADConfig:
    name: str = "custom"

    # --- widths -------------------------------------------------------------------------
    # The sensor front end (`sparsead.tokens.token_source_classes`): "ground_truth", tokens from the simulator's
    # objects and map points; "raster", a CNN over the `bev_raster` observation whose cells propose the queries
    # and which the decoders sample around their references (`sparsead.raster_tokens`); "dense_bev", the dense
    # variant for comparison (a grid of BEV queries over the range, attended to in full). The checkpoint records
    # it; `SparseAD(config)` builds it.
    token_source: str = "ground_truth"
    raster_resolution_m_per_px: float = 0.8  # the bev_raster observation's (envs.render.RasterConfig), over
    # +-perception_range_m
    raster_backbone_channels: tuple[int, ...] = (32, 64)  # stride-2 conv stages, then one more to embed_dim
    raster_sampling_points: int = 4  # locations sampled around each reference point, per decoder layer
    raster_sampling_max_offset_m: float = 6.0  # how far from its reference a location may lie
    dense_bev_layers: int = 1  # "dense_bev" (the dense variant, for comparison): BEV-query encoder layers
    embed_dim: int = 64  # C, channels of every query and token
    num_heads: int = 4
    ffn_dim: int = 256
    dropout: float = 0.0

    # --- geometry ----------------------------------------------------------------------
    perception_range_m: float = 51.2  # square range [-R, R] for x and y, as the paper
    dt_s: float = 0.5  # frame spacing of memory, predictions and plans
    pe_temperature: float = 10000.0

    # --- token source (ground truth -> sensor tokens) ----------------------------------
    map_point_stride: int = 1  # keep every n-th polyline point as a token
    noise_in_train: bool = True  # apply the noise below while the module is training
    noise_in_eval: bool = False  # ... and while evaluating (off by default)
    noise_position_std_m: float = 0.3
    noise_heading_std_rad: float = 0.05
    noise_size_rel_std: float = 0.05  # relative std of length / width
    noise_velocity_std_mps: float = 0.3
    noise_agent_drop_prob: float = 0.05
    noise_false_positive_slots: int = 2  # extra token slots that may hold a false positive
    noise_false_positive_prob: float = 0.1  # per slot and frame
    noise_map_position_std_m: float = 0.1
    noise_map_element_drop_prob: float = 0.02
    noise_map_point_drop_prob: float = 0.05
    token_range_m: float = 51.2  # tokens farther than this (per axis) are dropped

    # --- sparse perception ---------------------------------------------------------------
    det_decoder_layers: int = 2
    det_token_proposals: int = 40  # detection queries initialised from the best-scored sensor tokens
    det_num_queries: int = 8  # learnable detection queries N_d^i (beside the token proposals)
    det_memory_topk: int = 16  # K_d: scene-level queries stored per frame and propagated
    max_instances: int = 32  # instance-level memory capacity N_i^m (track slots)
    map_decoder_layers: int = 2
    map_token_proposals: int = 48  # map queries initialised from the best-scored sensor tokens (any class)
    map_queries_per_class: tuple[int, ...] = (2, 2, 2, 2)  # learnable map queries per class
    map_memory_topk_per_class: tuple[int, ...] = (4, 4, 4, 2)  # K_o per class stored per frame
    # <max pieces, max degree> (paper). With pieces * degree + 1 = map_sample_points, the curve is exactly
    # determined by the points it is supervised and refined on (more control points let it wiggle between them).
    bezier_pieces_per_class: tuple[int, ...] = (3, 3, 3, 1)
    bezier_degree_per_class: tuple[int, ...] = (3, 3, 3, 1)
    proposal_gate_m: float = 2.0  # training: a token this close to a GT object (element midpoint) may propose it
    map_refine_neighbours: int = 4  # each sampled curve point attends to this many nearest tokens (0: off)
    map_refine_max_offset_m: float = 4.0  # and moves by at most this per layer
    map_sample_points: int = 10  # S points sampled on each curve for downstream use

    # --- memory bank ---------------------------------------------------------------------
    memory_frames: int = 5  # M
    max_missed_frames: int = 8  # drop an instance after this many consecutive misses
    track_birth_score: float = 0.5  # a detection above this starts a new track
    track_keep_score: float = 0.35  # a track query above this counts as seen this frame
    birth_suppress_dist_m: float = 2.0  # no birth this close to a live track (0: off)
    track_query_drop_prob: float = 0.5  # training augmentation on track queries (paper)
    track_query_false_positive_prob: float = 0.2  # approximate negative track query (paper)
    track_query_false_positive_jitter_m: float = 3.0
    track_anchor_gate_m: float = 3.0  # a track's reference snaps to the nearest proposed token this close
    track_anchor_min_score: float = 0.3  # (one the proposal head scores above this as an object)

    # --- motion planner ------------------------------------------------------------------
    motion_modes: int = 6  # K for agents and ego
    motion_steps: int = 12  # 6 s at 0.5 s
    plan_steps: int = 6  # 3 s at 0.5 s
    plan_modes: int = 6  # modes per command
    motion_layers: int = 2
    motion_max_instances: int = 32  # obstacles entering the motion planner: scored > motion_min_score nearest
    motion_min_score: float = 0.3  # first (none is dropped while fewer than this many are), then by score
    ego_history_query: bool = True  # the ego query from its past poses (paper); False: zero history (ablation)
    planning_layers: int = 1
    # Plan queries also read where SparseAD's own decoded centerlines and road boundaries lie from each
    # anchor waypoint (offset and direction of the nearest curve point): VAD's ego-map interaction as
    # geometry. Attention alone left the plans' lateral offsets blind to the ego's place in its lane.
    # Zero-initialised, so a fine-tune that switches it on starts from the checkpoint's plans.
    plan_map_geometry: bool = False
    plan_map_min_score: float = 0.3  # decoded map elements scored above this are read
    plan_map_reach_m: float = 10.0  # a curve point farther than this from a waypoint is not read
    # Plan anchors moved across onto the nearest decoded centerline running their way before the
    # offsets are added (`sparsead.lane_snap`): the offsets then learn departures from the lane, not
    # the lane. No parameters: a fine-tune may switch it on.
    plan_lane_snap: bool = False
    plan_lane_snap_reach_m: float = 2.5  # a waypoint farther than this from such a centerline stays put
    plan_lane_snap_full_m: float = 10.0  # the snap rises from 0 at the ego to full at this path length
    detach_perception_for_motion: bool = False  # True: stage-3 style frozen perception
    association_gate_m: float = 4.0  # observed agent <-> decoded instance, centre distance
    association_min_score: float = 0.2
    association_score_weight: float = 2.0  # cost = distance + w * (1 - score)

    # --- losses --------------------------------------------------------------------------
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    match_cost_class: float = 2.0
    match_cost_box: float = 0.25
    match_cost_map_class: float = 2.0
    match_cost_map_points: float = 0.5
    box_code_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)
    w_det_proposal: float = 1.0  # focal loss of the token proposal heads (detection, map)
    w_map_proposal: float = 1.0
    w_aux_layers: float = 1.0  # each earlier decoder layer's detection / map loss, relative to the last's
    w_det_cls: float = 2.0
    w_det_box: float = 0.25
    w_map_cls: float = 2.0
    w_map_pts: float = 0.5
    w_motion_reg: float = 0.2
    w_motion_cls: float = 0.2
    w_plan_reg: float = 1.0
    w_plan_cls: float = 0.5
    plan_lateral_weight: float = 1.0  # the plan L1's lateral (ego-frame y) term relative to the longitudinal
    w_ear: float = 0.5
    ear_focal_alpha: float = 0.25  # the paper's alpha_i (same for every class here)
    w_kinematic: float = 0.2
    w_collision: float = 1.0
    w_map_boundary: float = 1.0
    w_map_direction: float = 0.5
    collision_lateral_thresh_m: float = 1.5  # VAD: x_dis_thresh
    collision_longitudinal_thresh_m: float = 3.0  # VAD: y_dis_thresh
    boundary_dist_thresh_m: float = 1.0  # VAD
    direction_dist_thresh_m: float = 2.0  # VAD
    ear_lateral_thresh_m: float = 4.0  # Algorithm 1 thresholds
    ear_lateral_min_m: float = 1.0  # closer laterally = in the ego's path: no lateral label
    ear_longitudinal_thresh_m: float = 5.0
    ear_alongside_gate_m: float = 5.0  # |longitudinal| gate for the lateral check
    ear_lane_half_width_m: float = 1.75  # |lateral| gate for the longitudinal check
    ear_speed_factor: float = 0.5  # speed-up: s * (1 + f) + a t^2 / 2; speed-down: s * (1 - f)
    ear_accel_mps2: float = 1.0

    # ------------------------------------------------------------------------------------
    def __post_init__(self) -> None:
        per_class = ("map_queries_per_class", "map_memory_topk_per_class", "bezier_pieces_per_class", "bezier_degree_per_class")
        for f in per_class:
            v = getattr(self, f)
            if len(v) != NUM_MAP_CLASSES:
                raise ValueError(f"SparseADConfig.{f} needs {NUM_MAP_CLASSES} entries, got {v}")
        if self.token_source not in TOKEN_SOURCE_NAMES:
            raise ValueError(f"SparseADConfig.token_source must be one of {list(TOKEN_SOURCE_NAMES)}, "
                             f"got {self.token_source!r}")
        raster_px = 2.0 * self.perception_range_m / self.raster_resolution_m_per_px
        stride = 2 ** (len(self.raster_backbone_channels) + 1)
        if self.token_source in ("raster", "dense_bev") and (abs(raster_px - round(raster_px)) > 1e-6 or round(raster_px) % stride):
            raise ValueError(f"SparseADConfig: the raster's {raster_px:g} pixels (2 x perception_range_m / "
                             f"raster_resolution_m_per_px) must be a whole multiple of the backbone's stride {stride}")
        if len(self.box_code_weights) != 8:
            raise ValueError("SparseADConfig.box_code_weights needs 8 entries")
        if self.embed_dim % self.num_heads:
            raise ValueError("embed_dim must be divisible by num_heads")
        if self.embed_dim % 4:
            raise ValueError("embed_dim must be divisible by 4 (sine positional encoding)")
        if self.memory_frames >= self.motion_steps:
            raise ValueError("memory_frames must be < motion_steps (temporal PE alignment)")
        if self.plan_steps > self.motion_steps:
            raise ValueError("plan_steps must be <= motion_steps")
        for f in ("motion_modes", "plan_modes", "memory_frames", "max_instances", "det_memory_topk",
                  "motion_max_instances", "det_token_proposals", "map_token_proposals"):
            if getattr(self, f) < 1:
                raise ValueError(f"SparseADConfig.{f} must be >= 1")

    # --- derived -------------------------------------------------------------------------
    @property
    def map_memory_topk(self) -> int:
        return sum(self.map_memory_topk_per_class)

    @property
    def max_control_points(self) -> int:
        return max(p * d + 1 for p, d in zip(self.bezier_pieces_per_class, self.bezier_degree_per_class))

    @property
    def map_num_queries(self) -> int:
        """Map queries beside the memory ones: token proposals + learnable."""
        return self.map_token_proposals + sum(self.map_queries_per_class)

    @property
    def num_obstacle_queries(self) -> int:
        """Queries of the obstacle decoder: memory top-k + token proposals + learnable + track slots."""
        return self.det_memory_topk + self.det_token_proposals + self.det_num_queries + self.max_instances

    @property
    def track_slot_start(self) -> int:
        """Obstacle queries [track_slot_start:] are the track slots."""
        return self.det_memory_topk + self.det_token_proposals + self.det_num_queries

    # --- serialisation -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SparseADConfig":
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise ValueError(f"unknown SparseADConfig field(s): {unknown}")
        kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kwargs)

    @classmethod
    def from_json(cls, text: str) -> "SparseADConfig":
        return cls.from_dict(json.loads(text))

    def diff(self, other: "SparseADConfig") -> dict[str, tuple[Any, Any]]:
        """Fields whose values differ: {name: (self value, other value)}."""
        a, b = self.to_dict(), other.to_dict()
        return {k: (a[k], b[k]) for k in a if a[k] != b[k]}


TINY = SparseADConfig(
    name="tiny",
    embed_dim=32,
    num_heads=2,
    ffn_dim=64,
    map_point_stride=4,
    det_decoder_layers=1,
    det_token_proposals=8,
    det_num_queries=4,
    det_memory_topk=4,
    max_instances=8,
    map_decoder_layers=1,
    map_token_proposals=8,
    map_queries_per_class=(1, 1, 1, 1),
    map_memory_topk_per_class=(1, 1, 1, 1),
    map_sample_points=6,
    motion_max_instances=8,
    motion_layers=1,
    planning_layers=1,
)

# Tokens at every 2nd lane point: on 2 CPU cores about half the cost of every point, for the same widths.
SMALL = SparseADConfig(name="small", map_point_stride=2)

BASE = SparseADConfig(
    name="base",
    embed_dim=256,
    num_heads=8,
    ffn_dim=1024,
    dropout=0.1,
    det_decoder_layers=6,
    det_token_proposals=300,
    det_num_queries=344,
    det_memory_topk=256,
    max_instances=128,
    map_decoder_layers=6,
    map_token_proposals=80,
    map_queries_per_class=(25, 35, 15, 30),
    map_memory_topk_per_class=(10, 14, 6, 12),
    map_sample_points=20,
    motion_max_instances=128,
    motion_layers=3,
    planning_layers=2,
)

CONFIGS: dict[str, SparseADConfig] = {c.name: c for c in (TINY, SMALL, BASE)}


def additive_fields() -> frozenset[str]:
    """Structural fields a fine-tune may switch on (and set): they add no parameters or only
    zero-initialised ones, so every checkpoint tensor loads; all but the lane snap also leave the
    checkpoint's outputs as they were."""
    return frozenset({"plan_map_geometry", "plan_map_min_score", "plan_map_reach_m",
                      "plan_lane_snap", "plan_lane_snap_reach_m", "plan_lane_snap_full_m"})


def loss_fields() -> frozenset[str]:
    """Config fields that only weight the training loss (`w_*`, `plan_lateral_weight`): a fine-tune may
    change them, as they leave the architecture and the checkpoint's weights as they are."""
    return frozenset(f.name for f in fields(SparseADConfig) if f.name.startswith("w_")) | {"plan_lateral_weight"}


def get_config(name: str, **overrides: Any) -> SparseADConfig:
    """A named config (`tiny`, `small`, `base`), optionally with fields replaced."""
    if name not in CONFIGS:
        raise KeyError(f"unknown SparseAD config {name!r}; known: {sorted(CONFIGS)}")
    cfg = CONFIGS[name]
    return dataclasses.replace(cfg, **overrides) if overrides else cfg
