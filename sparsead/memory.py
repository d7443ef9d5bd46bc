"""End-to-end multi-task memory bank (EMMB): scene-level FIFO memory and instance-level memory.

Scene level: the top-K_d obstacle queries and top-K_o map queries of each of the last M frames
(with their reference positions / sampled curve points), newest first, first in first out.
Instance level: one slot per tracked object (its track queries, boxes, motion queries and
predicted trajectories over the last M frames, newest first), alive while seen and dropped after
`max_missed_frames` consecutive misses. Ego level: the ego's motion queries and trajectories.

Every stored position is in the ego frame of the frame the state was last updated in;
`transform_state` moves it into the new ego frame given the previous frame's ego pose in the new
frame (the observation's `ego_history[-1]`). All functions are pure: they return a new state.
Stored tensors are detached (no gradient flows across frames).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor

from sparsead.config import SparseADConfig
from sparsead.geometry import rotate_vectors, transform_points, wrap_angle

BOX_DIM = 7  # x_m, y_m, yaw_rad, length_m, width_m, vx_mps, vy_mps (ego frame)


@dataclass(frozen=True, eq=False)
class MemoryState:
    """Batched memory; B batch, M frames (index 0 newest), I instance slots."""

    # scene level, obstacles
    det_queries: Tensor  # (B, M, Kd, C)
    det_xy: Tensor  # (B, M, Kd, 2) metres
    det_scores: Tensor  # (B, M, Kd)
    det_valid: Tensor  # (B, M, Kd) bool
    # scene level, map
    map_queries: Tensor  # (B, M, Ko, C)
    map_points: Tensor  # (B, M, Ko, S, 2) metres, points sampled on the curve
    map_classes: Tensor  # (B, M, Ko) long, the query's prior class
    map_scores: Tensor  # (B, M, Ko)
    map_valid: Tensor  # (B, M, Ko) bool
    # instance level
    inst_valid: Tensor  # (B, I) bool, slot holds a live track
    inst_track_id: Tensor  # (B, I) long, unique within a batch element (0 = none)
    inst_missed: Tensor  # (B, I) long, consecutive missed frames
    inst_queries: Tensor  # (B, I, M, C) track queries
    inst_boxes: Tensor  # (B, I, M, 7) position history
    inst_hist_valid: Tensor  # (B, I, M) bool, seen at that frame
    inst_motion_queries: Tensor  # (B, I, M, C) mode-pooled motion queries
    inst_motion_traj: Tensor  # (B, I, M, T, 2) best-mode predicted trajectory
    inst_motion_valid: Tensor  # (B, I, M) bool
    inst_next_xy: Tensor  # (B, I, 2) predicted position at the next frame
    inst_next_yaw: Tensor  # (B, I)
    # ego
    ego_motion_queries: Tensor  # (B, M, C)
    ego_motion_traj: Tensor  # (B, M, T, 2)
    ego_motion_valid: Tensor  # (B, M) bool
    next_track_id: Tensor  # (B,) long
    frames: Tensor  # (B,) long, frames since the last reset

    @property
    def batch_size(self) -> int:
        return self.inst_valid.shape[0]

    def replace(self, **changes: Tensor) -> "MemoryState":
        return dataclasses.replace(self, **changes)

    def to(self, device: torch.device | str) -> "MemoryState":
        return dataclasses.replace(self, **{f.name: getattr(self, f.name).to(device) for f in dataclasses.fields(self)})


@dataclass(frozen=True, eq=False)
class FrameInstances:
    """What one frame contributes to the instance memory, for a set of obstacle queries."""

    queries: Tensor  # (B, N, C) decoder outputs
    boxes: Tensor  # (B, N, 7)
    scores: Tensor  # (B, N)
    motion_queries: Tensor  # (B, N, C)
    motion_traj: Tensor  # (B, N, T, 2) best mode, ego frame
    next_xy: Tensor  # (B, N, 2) predicted position one frame ahead
    next_yaw: Tensor  # (B, N)


def empty_state(config: SparseADConfig, batch_size: int, device: torch.device | str = "cpu") -> MemoryState:
    b, m, c = batch_size, config.memory_frames, config.embed_dim
    kd, ko, i = config.det_memory_topk, config.map_memory_topk, config.max_instances
    s, t = config.map_sample_points, config.motion_steps

    def z(*shape: int) -> Tensor:
        return torch.zeros(shape, device=device)

    def f(*shape: int) -> Tensor:
        return torch.zeros(shape, dtype=torch.bool, device=device)

    def li(*shape: int) -> Tensor:
        return torch.zeros(shape, dtype=torch.long, device=device)

    return MemoryState(
        det_queries=z(b, m, kd, c), det_xy=z(b, m, kd, 2), det_scores=z(b, m, kd), det_valid=f(b, m, kd),
        map_queries=z(b, m, ko, c), map_points=z(b, m, ko, s, 2), map_classes=li(b, m, ko),
        map_scores=z(b, m, ko), map_valid=f(b, m, ko),
        inst_valid=f(b, i), inst_track_id=li(b, i), inst_missed=li(b, i),
        inst_queries=z(b, i, m, c), inst_boxes=z(b, i, m, 7), inst_hist_valid=f(b, i, m),
        inst_motion_queries=z(b, i, m, c), inst_motion_traj=z(b, i, m, t, 2), inst_motion_valid=f(b, i, m),
        inst_next_xy=z(b, i, 2), inst_next_yaw=z(b, i),
        ego_motion_queries=z(b, m, c), ego_motion_traj=z(b, m, t, 2), ego_motion_valid=f(b, m),
        next_track_id=torch.ones(b, dtype=torch.long, device=device), frames=li(b),
    )


def clear(state: MemoryState, which: Tensor) -> MemoryState:
    """Forget everything for the batch elements where `which` (B,) bool is True."""
    if not bool(which.any()):
        return state
    keep = ~which

    def k(x: Tensor) -> Tensor:
        return x & keep.view((-1,) + (1,) * (x.dim() - 1))

    return state.replace(
        det_valid=k(state.det_valid), map_valid=k(state.map_valid), inst_valid=k(state.inst_valid),
        inst_hist_valid=k(state.inst_hist_valid), inst_motion_valid=k(state.inst_motion_valid),
        ego_motion_valid=k(state.ego_motion_valid),
        inst_missed=state.inst_missed * keep.view(-1, 1).long(),
        frames=state.frames * keep.long(),
    )


def transform_state(state: MemoryState, prev_pose_in_current: Tensor, pose_valid: Tensor | None = None) -> MemoryState:
    """Move every stored position / heading / velocity into the new ego frame.

    prev_pose_in_current (B, 3): the previous frame's ego pose (x_m, y_m, yaw_rad) expressed in
    the current ego frame. A point p stored in the previous frame moves to R(yaw) p + (x, y).
    pose_valid (B,) bool: where False (no previous frame), that element's memory is cleared.
    """
    pose = prev_pose_in_current.to(state.det_xy.dtype)
    yaw = pose[:, 2]
    boxes = state.inst_boxes
    new_boxes = torch.cat(
        [
            transform_points(boxes[..., 0:2], pose),
            wrap_angle(boxes[..., 2:3] + yaw.view(-1, 1, 1, 1)),
            boxes[..., 3:5],
            rotate_vectors(boxes[..., 5:7], yaw),
        ],
        dim=-1,
    )
    out = state.replace(
        det_xy=transform_points(state.det_xy, pose),
        map_points=transform_points(state.map_points, pose),
        inst_boxes=new_boxes,
        inst_motion_traj=transform_points(state.inst_motion_traj, pose),
        inst_next_xy=transform_points(state.inst_next_xy, pose),
        inst_next_yaw=wrap_angle(state.inst_next_yaw + yaw.view(-1, 1)),
        ego_motion_traj=transform_points(state.ego_motion_traj, pose),
    )
    if pose_valid is not None:
        out = clear(out, ~pose_valid.bool())
    return out


def _push(history: Tensor, new: Tensor, dim: int) -> Tensor:
    """FIFO along `dim`: `new` (history without that dim) becomes index 0, the oldest drops."""
    n = history.shape[dim]
    kept = history.narrow(dim, 0, n - 1)
    return torch.cat([new.unsqueeze(dim), kept], dim=dim)


def push_scene(
    state: MemoryState,
    det_queries: Tensor,  # (B, Kd, C)
    det_xy: Tensor,  # (B, Kd, 2)
    det_scores: Tensor,  # (B, Kd)
    det_valid: Tensor,  # (B, Kd) bool
    map_queries: Tensor,  # (B, Ko, C)
    map_points: Tensor,  # (B, Ko, S, 2)
    map_classes: Tensor,  # (B, Ko) long
    map_scores: Tensor,  # (B, Ko)
    map_valid: Tensor,  # (B, Ko) bool
) -> MemoryState:
    """Append this frame's scene-level memory (FIFO over M frames)."""
    d = lambda x: x.detach()  # noqa: E731
    return state.replace(
        det_queries=_push(state.det_queries, d(det_queries), 1),
        det_xy=_push(state.det_xy, d(det_xy), 1),
        det_scores=_push(state.det_scores, d(det_scores), 1),
        det_valid=_push(state.det_valid, det_valid.bool(), 1),
        map_queries=_push(state.map_queries, d(map_queries), 1),
        map_points=_push(state.map_points, d(map_points), 1),
        map_classes=_push(state.map_classes, map_classes.long(), 1),
        map_scores=_push(state.map_scores, d(map_scores), 1),
        map_valid=_push(state.map_valid, map_valid.bool(), 1),
    )


def push_ego(state: MemoryState, ego_motion_query: Tensor, ego_traj: Tensor) -> MemoryState:
    """ego_motion_query (B, C), ego_traj (B, T, 2): this frame's ego motion memory."""
    b = ego_motion_query.shape[0]
    return state.replace(
        ego_motion_queries=_push(state.ego_motion_queries, ego_motion_query.detach(), 1),
        ego_motion_traj=_push(state.ego_motion_traj, ego_traj.detach(), 1),
        ego_motion_valid=_push(state.ego_motion_valid, torch.ones(b, dtype=torch.bool, device=ego_traj.device), 1),
        frames=state.frames + 1,
    )


def _greedy_keep(xy: Tensor, eligible: Tensor, radius_m: float) -> Tensor:
    """Greedy suppression in the given (score) order: xy (B, N, 2), eligible (B, N) bool -> kept (B, N)
    bool; a candidate is dropped when a kept one earlier in the order lies within `radius_m`."""
    keep = eligible.clone()
    n = xy.shape[1]
    if radius_m <= 0 or n < 2:
        return keep
    close = torch.cdist(xy, xy) < radius_m  # (B, N, N)
    later = torch.triu(torch.ones(n, n, dtype=torch.bool, device=xy.device), 1)
    suppresses = close & later[None]  # [b, j, i]: j comes before i and lies within the radius
    # The greedy result is the one fixed point of keep_i = eligible_i & no kept j suppresses i, each
    # candidate depending on earlier ones only: iterated from `eligible`, a candidate is final once the
    # rounds outnumber its chain of suppressions (a handful here), not after N sequential steps.
    for _ in range(n + 1):
        new = eligible & ~(keep[:, :, None] & suppresses).any(1)
        if torch.equal(new, keep):
            break
        keep = new
    return keep


def update_instances(
    state: MemoryState, tracks: FrameInstances, candidates: FrameInstances, config: SparseADConfig
) -> tuple[MemoryState, Tensor, Tensor, Tensor]:
    """Update the instance-level memory after a frame.

    tracks: the outputs of the I track-slot queries (slot i <-> memory slot i).
    candidates: the outputs of the other obstacle queries (memory top-k + proposals + learnable), Nc.
    A live track whose score exceeds `track_keep_score` is seen (missed := 0), otherwise its
    missed count grows; it is dropped after `max_missed_frames` consecutive misses. Candidates
    above `track_birth_score` that are not within `birth_suppress_dist_m` of a live track (nor of
    a stronger candidate) start new tracks in free slots, strongest first, with fresh ids.

    Returns (state, track_slot_ids (B, I) long, candidate_ids (B, Nc) long, born_from (B, I) long: the
    candidate each slot's track was born from this frame, -1 if none); ids 0 = none.
    """
    alive = state.inst_valid
    seen = alive & (tracks.scores > config.track_keep_score)
    missed = torch.where(seen, torch.zeros_like(state.inst_missed), state.inst_missed + alive.long())
    still = alive & (missed < config.max_missed_frames)
    d = lambda x: x.detach()  # noqa: E731
    a3 = alive[..., None]

    def push_alive(hist: Tensor, new: Tensor) -> Tensor:
        pushed = _push(hist, new, 2)
        shape = alive.shape + (1,) * (hist.dim() - 2)
        return torch.where(alive.view(shape), pushed, hist)

    queries = push_alive(state.inst_queries, d(tracks.queries))
    boxes = push_alive(state.inst_boxes, d(tracks.boxes))
    hist_valid = push_alive(state.inst_hist_valid, seen)
    motion_q = push_alive(state.inst_motion_queries, d(tracks.motion_queries))
    motion_traj = push_alive(state.inst_motion_traj, d(tracks.motion_traj))
    motion_valid = push_alive(state.inst_motion_valid, alive)
    next_xy = torch.where(a3, d(tracks.next_xy), state.inst_next_xy)
    next_yaw = torch.where(alive, d(tracks.next_yaw), state.inst_next_yaw)

    valid = still.clone()
    track_id = torch.where(still, state.inst_track_id, torch.zeros_like(state.inst_track_id))
    missed = torch.where(still, missed, torch.zeros_like(missed))
    slot_ids = torch.where(still, state.inst_track_id, torch.zeros_like(state.inst_track_id))
    b_size, nc = candidates.scores.shape
    n_slots = valid.shape[1]
    dev = valid.device

    # Births, strongest candidate first: above the birth score, away from live tracks and stronger births.
    scores = d(candidates.scores)
    order = torch.argsort(scores, dim=1, descending=True, stable=True)  # (B, Nc)
    xy = torch.gather(d(candidates.boxes[..., :2]), 1, order[..., None].expand(-1, -1, 2))
    eligible = torch.gather(scores, 1, order) > config.track_birth_score
    r = config.birth_suppress_dist_m
    if r > 0:
        near_live = (torch.cdist(xy, d(tracks.boxes[..., :2])) < r) & still[:, None, :]
        eligible &= ~near_live.any(-1)
    born = _greedy_keep(xy, eligible, r)  # (B, Nc) in score order
    rank = born.long().cumsum(1) - 1
    free = ~valid
    free_slots = torch.argsort((~free).to(torch.int8), dim=1, stable=True)  # free slots first, in order
    born &= rank < free.sum(1, keepdim=True)
    bb, jj = torch.nonzero(born, as_tuple=True)
    cand = order[bb, jj]
    slot = free_slots[bb, rank[bb, jj]]
    ids = state.next_track_id[bb] + rank[bb, jj]
    next_id = state.next_track_id + born.sum(1)
    cand_ids = torch.zeros(b_size, nc, dtype=torch.long, device=dev)
    cand_ids[bb, cand] = ids
    valid[bb, slot] = True
    track_id[bb, slot] = ids
    missed[bb, slot] = 0
    born_from = torch.full((b_size, n_slots), -1, dtype=torch.long, device=dev)
    born_from[bb, slot] = cand
    for hist, new in (
        (queries, candidates.queries),
        (boxes, candidates.boxes),
        (motion_q, candidates.motion_queries),
        (motion_traj, candidates.motion_traj),
    ):  # a fresh history: this frame first, nothing older
        hist[bb, slot] = 0
        hist[bb, slot, 0] = d(new[bb, cand]).to(hist.dtype)
    first = torch.zeros(hist_valid.shape[2], dtype=torch.bool, device=dev)
    first[0] = True
    hist_valid[bb, slot] = first
    motion_valid[bb, slot] = first
    next_xy[bb, slot] = d(candidates.next_xy[bb, cand])
    next_yaw[bb, slot] = d(candidates.next_yaw[bb, cand])

    new_state = state.replace(
        inst_valid=valid, inst_track_id=track_id, inst_missed=missed, inst_queries=queries, inst_boxes=boxes,
        inst_hist_valid=hist_valid, inst_motion_queries=motion_q, inst_motion_traj=motion_traj,
        inst_motion_valid=motion_valid, inst_next_xy=next_xy, inst_next_yaw=next_yaw, next_track_id=next_id,
    )
    return new_state, slot_ids, cand_ids, born_from


class MemoryBank:
    """Holder of one episode's `MemoryState` for a stateful caller (the policy)."""

    def __init__(self, config: SparseADConfig):
        self.config = config
        self.state: MemoryState | None = None

    def reset(self) -> None:
        self.state = None

    def get(self, batch_size: int, device: torch.device | str = "cpu") -> MemoryState:
        if self.state is None or self.state.batch_size != batch_size:
            self.state = empty_state(self.config, batch_size, device)
        return self.state

    def set(self, state: MemoryState) -> None:
        self.state = state
