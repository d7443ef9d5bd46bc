"""Training targets: the observation's ground truth plus logged futures, as batched tensors.

Detection and map targets come from the observation itself (the token source is ground truth);
futures must come from the log: agent futures (A, 12, 2) aligned with the observation's agent
slots and the ego future (6, 2), both in the current ego frame at t = 0.5 s, 1.0 s, ...
The ego status is used here, as a TARGET of the kinematic auxiliary loss only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import Tensor

from sparsead.config import NUM_AGENT_CLASSES, NUM_MAP_CLASSES, SparseADConfig
from sparsead.geometry import resample_polyline
from sparsead.losses import ear_labels


@dataclass(frozen=True, eq=False)
class SparseADTargets:
    agent_boxes: Tensor  # (B, A, 7) x, y, yaw, length, width, vx, vy
    agent_box_reg: Tensor  # (B, A, 8) x, y, sin, cos, log l, log w, vx, vy (regression space)
    agent_classes: Tensor  # (B, A) long
    agent_valid: Tensor  # (B, A) bool
    agent_futures: Tensor  # (B, A, T, 2) ego frame
    agent_future_valid: Tensor  # (B, A, T) bool
    ego_future: Tensor  # (B, P, 2) ego frame
    ego_future_valid: Tensor  # (B, P) bool
    ego_kinematics: Tensor  # (B, 3) speed m/s, accel m/s^2, yaw rate rad/s
    ego_kinematics_valid: Tensor  # (B,) bool
    map_points: Tensor  # (B, M, S, 2) resampled to the model's S points
    map_polylines: Tensor  # (B, M, V, 2) as observed
    map_types: Tensor  # (B, M) long
    map_valid: Tensor  # (B, M) bool
    command: Tensor  # (B,) long
    ear_labels: Tensor  # (B, A, 2) long, IGNORE where unknown
    track_gt: Tensor | None = None  # (B, I) long: the agent slot each track slot follows (-1: its object is
    # gone, a negative); None: track slots are matched like the other queries (no identities known)


def box_regression_targets(boxes: Tensor) -> Tensor:
    """(..., 7) boxes -> (..., 8) regression space of the detection head."""
    return torch.cat(
        [boxes[..., 0:2], torch.sin(boxes[..., 2:3]), torch.cos(boxes[..., 2:3]), torch.log(boxes[..., 3:5].clamp_min(0.1)), boxes[..., 5:7]],
        -1,
    )


def targets_from_observation(
    batch_obs: Mapping[str, Tensor],
    config: SparseADConfig,
    ego_future: Tensor,  # (B, P, 2)
    agent_futures: Tensor | None = None,  # (B, A, T, 2)
    ego_future_valid: Tensor | None = None,  # (B, P) bool
    agent_future_valid: Tensor | None = None,  # (B, A, T) bool
    ear: Tensor | None = None,  # (B, A, 2) long EAR labels, precomputed (`ear_targets`); else computed here
    track_gt: Tensor | None = None,  # (B, I) long, see `SparseADTargets.track_gt`
) -> SparseADTargets:
    agents = batch_obs["agents"].float()
    b, a, _ = agents.shape
    dev = agents.device
    t, p = config.motion_steps, config.plan_steps
    valid = batch_obs["agents_mask"] > 0.5
    boxes = agents[..., :7]
    classes = agents[..., 7].round().long().clamp(0, NUM_AGENT_CLASSES - 1)
    if agent_futures is None:
        agent_futures = torch.zeros(b, a, t, 2, device=dev)
        agent_future_valid = torch.zeros(b, a, t, dtype=torch.bool, device=dev)
    elif agent_future_valid is None:
        agent_future_valid = valid[..., None].expand(b, a, agent_futures.shape[2]).clone()
    agent_future_valid = agent_future_valid.bool() & valid[..., None]
    if ego_future_valid is None:
        ego_future_valid = torch.ones(b, ego_future.shape[1], dtype=torch.bool, device=dev)
    ego_future = ego_future.float()
    labels = ear if ear is not None else ear_targets(ego_future, agent_futures, agent_future_valid,
                                                     ego_future_valid, config)
    if "ego_status" in batch_obs:
        kin = batch_obs["ego_status"][:, :3].float()
        kin_valid = torch.ones(b, dtype=torch.bool, device=dev)
    else:
        kin = torch.zeros(b, 3, device=dev)
        kin_valid = torch.zeros(b, dtype=torch.bool, device=dev)
    polylines = batch_obs["map_points"].float()
    return SparseADTargets(
        agent_boxes=boxes,
        agent_box_reg=box_regression_targets(boxes),
        agent_classes=classes,
        agent_valid=valid,
        agent_futures=agent_futures.float(),
        agent_future_valid=agent_future_valid,
        ego_future=ego_future[:, :p],
        ego_future_valid=ego_future_valid.bool()[:, :p],
        ego_kinematics=kin,
        ego_kinematics_valid=kin_valid,
        map_points=resample_polyline(polylines, None, config.map_sample_points),
        map_polylines=polylines,
        map_types=batch_obs["map_types"].round().long().clamp(0, NUM_MAP_CLASSES - 1),
        map_valid=batch_obs["map_mask"] > 0.5,
        command=batch_obs["command"].argmax(-1),
        ear_labels=labels,
        track_gt=track_gt,
    )


def ear_targets(ego_future: Tensor, agent_futures: Tensor, agent_future_valid: Tensor, ego_future_valid: Tensor,
                config: SparseADConfig) -> Tensor:
    """EAR labels (B, A, 2) of a batch with the config's thresholds: (B, P, 2), (B, A, T, 2), (B, A, T), (B, P)."""
    return ear_labels(
        ego_future.float(), agent_futures.float(), agent_future_valid.bool(), ego_future_valid.bool(),
        dt_s=config.dt_s, lateral_thresh_m=config.ear_lateral_thresh_m, lateral_min_m=config.ear_lateral_min_m,
        longitudinal_thresh_m=config.ear_longitudinal_thresh_m, alongside_gate_m=config.ear_alongside_gate_m,
        lane_half_width_m=config.ear_lane_half_width_m, speed_factor=config.ear_speed_factor,
        accel_mps2=config.ear_accel_mps2,
    )


def detection_targets(batch_obs: Mapping[str, Tensor], track_gt: Tensor | None = None) -> SparseADTargets:
    """Only the detection fields filled (for matching without a loss); the others are empty."""
    agents = batch_obs["agents"].float()
    b, a, _ = agents.shape
    empty = agents.new_zeros(b, 0)
    boxes = agents[..., :7]
    return SparseADTargets(
        agent_boxes=boxes, agent_box_reg=box_regression_targets(boxes),
        agent_classes=agents[..., 7].round().long().clamp(0, NUM_AGENT_CLASSES - 1),
        agent_valid=batch_obs["agents_mask"] > 0.5, agent_futures=empty, agent_future_valid=empty.bool(),
        ego_future=empty, ego_future_valid=empty.bool(), ego_kinematics=empty, ego_kinematics_valid=empty.bool(),
        map_points=empty, map_polylines=empty, map_types=empty.long(), map_valid=empty.bool(),
        command=empty.long(), ear_labels=empty.long(), track_gt=track_gt,
    )
