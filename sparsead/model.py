"""SparseAD: sensor tokens -> sparse perception -> motion planner, with the multi-task memory bank.

`forward(batch_obs, state)` runs one frame for a batch and returns a `SparseADOutput` that holds
the updated `MemoryState` (pass it back in at the next frame of the same episodes).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from sparsead.association import associate_agents
from sparsead.batch import MODEL_OWN_KEYS, ego_motion_from_history, model_inputs
from sparsead.config import SparseADConfig
from sparsead.layers import gather_rows
from sparsead.memory import FrameInstances, MemoryState, empty_state, push_ego, push_scene, transform_state, update_instances
from sparsead.motion_planner import MotionInputs, MotionPlanner, MotionPlannerOutput, most_likely_trajectories
from sparsead.perception import DetectionOutput, MapOutput, MapPerception, ObstaclePerception, augment_track_queries
from sparsead.tokens import TokenSource, make_token_source


MIN_MOTION_INSTANCES = 8  # the motion planner always gets at least this many instances (even unconfident)


@dataclass(frozen=True, eq=False)
class SparseADOutput:
    """One frame of SparseAD for a batch. A observed agent slots, N motion instances."""

    plan: Tensor  # (B, P, 2) chosen plan for the observation's command, ego frame, t = 0.5 .. 3 s
    plan_mode: Tensor  # (B,) long, chosen mode
    command: Tensor  # (B,) long Command read from the observation
    command_plans: Tensor  # (B, Kp, P, 2) the plans of that command
    command_plan_scores: Tensor  # (B, Kp) probabilities
    plans: Tensor  # (B, 3, Kp, P, 2) plans of every command (LEFT, STRAIGHT, RIGHT)
    plan_logits: Tensor  # (B, 3, Kp)
    ego_trajs: Tensor  # (B, K, T, 2) ego motion prior from the joint predictor
    ego_mode_logits: Tensor  # (B, K)
    ego_status: Tensor  # (B, 3) decoded speed, accel, yaw rate (auxiliary, never an input)
    motion_index: Tensor  # (B, N) long, obstacle query index of each motion instance
    instance_trajs: Tensor  # (B, N, K, T, 2)
    instance_mode_logits: Tensor  # (B, N, K)
    instance_ear_logits: Tensor  # (B, N, 2, 3)
    agent_trajs: Tensor  # (B, A, K, T, 2) per observed agent slot (zeros if unmatched)
    agent_mode_probs: Tensor  # (B, A, K) summing to 1 (uniform if unmatched)
    agent_ear_logits: Tensor  # (B, A, 2, 3)
    agent_instance: Tensor  # (B, A) long index into the N motion instances, -1 if none
    agent_matched: Tensor  # (B, A) bool
    detections: DetectionOutput
    track_ids: Tensor  # (B, Nq) long track id per obstacle query after this frame (0: none)
    track_born_from: Tensor  # (B, I) long obstacle query each track slot was born from this frame (-1: none)
    map: MapOutput
    token_positions: Tensor  # (B, T, 2) where the sensor tokens are (what proposals are scored against)
    token_padding: Tensor  # (B, T) bool
    state: MemoryState | None  # memory after this frame (None if not updated)


def _slice_instances(frame: FrameInstances, sl: slice) -> FrameInstances:
    """The rows `sl` (along dim 1) of every field."""
    return FrameInstances(**{f.name: getattr(frame, f.name)[:, sl] for f in dataclasses.fields(frame)})


class SparseAD(nn.Module):
    def __init__(self, config: SparseADConfig, token_source: TokenSource | None = None):
        super().__init__()
        self.config = config
        self.token_source = token_source if token_source is not None else make_token_source(config)
        source_keys = tuple(self.token_source.observation_keys)
        self._observation_keys = source_keys + tuple(k for k in MODEL_OWN_KEYS if k not in source_keys)
        self.obstacles = ObstaclePerception(config)
        self.map_perception = MapPerception(config)
        self.motion_planner = MotionPlanner(config)
        self.generator = torch.Generator()
        self.generator.manual_seed(0)

    def reseed(self, seed: int | None) -> None:
        """Reseed every random source (token noise, track-query augmentation)."""
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(int(seed) + 1)
        if hasattr(self.token_source, "reseed"):
            self.token_source.reseed(seed)

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The observation keys the model reads: its own and its token source's (never `ego_status`)."""
        return self._observation_keys

    def initial_state(self, batch_size: int, device: torch.device | str = "cpu") -> MemoryState:
        return empty_state(self.config, batch_size, device)

    def forward(
        self, batch_obs: Mapping[str, Tensor], state: MemoryState | None = None, update_memory: bool = True,
        drop_ego_past: Tensor | None = None,
    ) -> SparseADOutput:
        """`drop_ego_past` (B,) bool, a training augmentation (`TrainConfig.ego_past_dropout`): those
        elements' ego query sees neither its past poses nor its motion memory, as if the ego had no past;
        the memory transform still reads the past pose (the scene stays aligned)."""
        cfg = self.config
        obs = model_inputs(batch_obs, self.observation_keys)  # the model never reads ego_status
        b = obs["agents"].shape[0]
        dev = obs["agents"].device
        if state is None:
            state = empty_state(cfg, b, dev)
        elif state.batch_size != b:
            raise ValueError(f"memory state holds {state.batch_size} episodes but the batch has {b}")
        pose, pose_valid = ego_motion_from_history(obs)
        state = transform_state(state, pose, pose_valid)

        tokens = self.token_source(obs)
        track_valid, track_q, track_xy = state.inst_valid, state.inst_queries[:, :, 0], state.inst_next_xy
        if self.training and bool(track_valid.any()):
            track_valid, track_q, track_xy = augment_track_queries(track_valid, track_q, track_xy, cfg, self.generator)
        det = self.obstacles(tokens, state, track_valid, track_q, track_xy)
        mp = self.map_perception(tokens, state)

        motion_index = self._select_motion_instances(det)
        motion_in = self._motion_inputs(det, mp, state, motion_index, obs)
        if drop_ego_past is not None:
            keep = ~drop_ego_past.to(dev)[:, None]  # (B, 1)
            motion_in = dataclasses.replace(motion_in, ego_hist=motion_in.ego_hist * keep[..., None],
                                            ego_hist_valid=motion_in.ego_hist_valid & keep,
                                            ego_mem_valid=motion_in.ego_mem_valid & keep)
        motion = self.motion_planner(motion_in)

        # chosen plan for the observation's command
        ar = torch.arange(b, device=dev)
        command = obs["command"].argmax(-1)
        cmd_plans = motion.plans[ar, command]  # (B, Kp, P, 2)
        cmd_logits = motion.plan_logits[ar, command]
        plan_mode = cmd_logits.argmax(-1)
        plan = cmd_plans[ar, plan_mode]

        # per observed agent
        agents = obs["agents"]
        inst_boxes = gather_rows(det.boxes, motion_index)
        inst_scores = gather_rows(det.scores, motion_index)
        inst_pad = gather_rows(det.padding, motion_index)
        agent_inst, matched = associate_agents(
            agents[..., :2], obs["agents_mask"] > 0.5, inst_boxes[..., :2], inst_scores, ~inst_pad,
            cfg.association_gate_m, cfg.association_min_score, cfg.association_score_weight,
        )
        safe = agent_inst.clamp_min(0)
        mf = matched.to(plan.dtype)
        agent_trajs = gather_rows(motion.agent_trajs, safe) * mf[..., None, None, None]
        probs = torch.softmax(gather_rows(motion.agent_mode_logits, safe), -1)
        uniform = torch.full_like(probs, 1.0 / probs.shape[-1])
        agent_probs = torch.where(matched[..., None], probs, uniform)
        agent_ear = gather_rows(motion.ear_logits, safe) * mf[..., None, None]

        new_state, track_ids = None, torch.zeros_like(det.labels)
        born_from = torch.full(state.inst_valid.shape, -1, dtype=torch.long, device=dev)
        if update_memory:
            new_state, track_ids, born_from = self._update_memory(state, det, mp, motion, motion_index)

        return SparseADOutput(
            plan=plan, plan_mode=plan_mode, command=command, command_plans=cmd_plans,
            command_plan_scores=torch.softmax(cmd_logits, -1), plans=motion.plans, plan_logits=motion.plan_logits,
            ego_trajs=motion.ego_trajs, ego_mode_logits=motion.ego_mode_logits, ego_status=motion.ego_status,
            motion_index=motion_index, instance_trajs=motion.agent_trajs, instance_mode_logits=motion.agent_mode_logits,
            instance_ear_logits=motion.ear_logits, agent_trajs=agent_trajs, agent_mode_probs=agent_probs,
            agent_ear_logits=agent_ear, agent_instance=agent_inst, agent_matched=matched, detections=det,
            track_ids=track_ids, track_born_from=born_from, map=mp, token_positions=tokens.positions,
            token_padding=tokens.padding_mask, state=new_state,
        )

    # ------------------------------------------------------------------------------------------
    def _select_motion_instances(self, det: DetectionOutput) -> Tensor:
        """(B, N) obstacle query indices entering the motion planner: those scored above `motion_min_score`,
        nearest first (so the nearest agent is never the one left out), then the rest by score. N is the
        most confident ones any batch element has, at least `MIN_MOTION_INSTANCES`, at most
        `motion_max_instances`: padding rows would cost the planner as much as real ones."""
        cfg = self.config
        b, nq = det.scores.shape
        scores = det.scores.detach()
        distance = det.boxes[..., 0:2].detach().norm(dim=-1)
        confident = (scores > cfg.motion_min_score) & ~det.padding
        most = int(confident.sum(1).max()) if b else 0
        k = min(max(most, MIN_MOTION_INSTANCES), cfg.motion_max_instances, nq)
        # Confident: key in (1, 2], nearer higher; others: key = score - 1 in [-1, 0).
        key = torch.where(confident, 2.0 - distance / (distance.max() + 1.0), scores - 1.0)
        return key.topk(k, dim=1).indices

    def _motion_inputs(self, det: DetectionOutput, mp: MapOutput, state: MemoryState, index: Tensor,
                       obs: Mapping[str, Tensor]) -> MotionInputs:
        cfg = self.config
        b, nq, c = det.queries.shape
        s = det.track_slot_start

        def per_query(inst: Tensor) -> Tensor:
            """Instance memory (B, I, ...) -> per obstacle query (B, Nq, ...), zeros for non-track slots."""
            pad = inst.new_zeros((b, s) + inst.shape[2:])
            return gather_rows(torch.cat([pad, inst], 1), index)

        live = state.inst_valid[:, :, None]
        hist_valid = per_query(state.inst_hist_valid & live)
        ego_hist, ego_hist_valid = self._ego_history(obs)
        queries = det.queries
        map_q = mp.queries
        if cfg.detach_perception_for_motion:
            queries, map_q = queries.detach(), map_q.detach()
        return MotionInputs(
            inst_queries=gather_rows(queries, index),
            inst_boxes=gather_rows(det.boxes, index),
            inst_scores=gather_rows(det.scores, index),
            # Unconfident instances are predicted (and trained) but no row attends to them, so a plan does
            # not depend on how many the batch carries.
            inst_pad=gather_rows(det.padding | (det.scores.detach() <= cfg.motion_min_score), index),
            hist_boxes=per_query(state.inst_boxes),
            hist_valid=hist_valid,
            hist_queries=per_query(state.inst_queries),
            mem_motion_queries=per_query(state.inst_motion_queries),
            mem_motion_traj=per_query(state.inst_motion_traj),
            mem_motion_valid=per_query(state.inst_motion_valid & live),
            ego_mem_queries=state.ego_motion_queries,
            ego_mem_traj=state.ego_motion_traj,
            ego_mem_valid=state.ego_motion_valid,
            ego_hist=ego_hist,
            ego_hist_valid=ego_hist_valid,
            map_queries=map_q,
            map_points=mp.points,
            map_scores=mp.scores,
            map_pad=mp.padding,
            map_labels=mp.labels,
        )

    def _ego_history(self, obs: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The ego's past poses P_e^m, newest first, in the current ego frame: (B, M, 3) x_m, y_m, yaw_rad
        and valid (B, M) bool; all invalid with `ego_history_query` off (the zero-history ablation). The
        observation's history is oldest first; its speed column is never read."""
        m = self.config.memory_frames
        hist = obs["ego_history"][:, :, :3].flip(1)[:, :m].float()
        valid = (obs["ego_history_mask"].flip(1)[:, :m] > 0.5) & self.config.ego_history_query
        if hist.shape[1] < m:  # a shorter history than the memory: pad the old end
            pad = m - hist.shape[1]
            hist = torch.cat([hist, hist.new_zeros(hist.shape[0], pad, 3)], 1)
            valid = torch.cat([valid, valid.new_zeros(valid.shape[0], pad)], 1)
        return hist * valid[..., None].to(hist.dtype), valid

    @torch.no_grad()
    def _update_memory(
        self, state: MemoryState, det: DetectionOutput, mp: MapOutput, motion: MotionPlannerOutput, index: Tensor
    ) -> tuple[MemoryState, Tensor, Tensor]:
        cfg = self.config
        b, nq, c = det.queries.shape
        t, dt = cfg.motion_steps, cfg.dt_s
        dev = det.queries.device

        # scene level: top-K_d obstacle queries, top-K_o map queries per class
        scores = det.scores.masked_fill(det.padding, -1.0)
        top = scores.topk(cfg.det_memory_topk, dim=1).indices
        st = push_scene(
            state,
            gather_rows(det.queries, top), gather_rows(det.boxes[..., :2], top), gather_rows(det.scores, top),
            ~gather_rows(det.padding, top),
            *self._map_memory(mp),
        )

        # per obstacle query: motion query, best-mode trajectory, next position
        steps = torch.arange(1, t + 1, device=dev, dtype=det.boxes.dtype) * dt
        cv_traj = det.boxes[:, :, None, 0:2] + steps[None, None, :, None] * det.boxes[:, :, None, 5:7]  # (B, Nq, T, 2)
        best_traj = most_likely_trajectories(motion.agent_trajs, motion.agent_mode_logits)  # (B, N, T, 2)
        traj = cv_traj.scatter(1, index[:, :, None, None].expand(-1, -1, t, 2), best_traj)
        motion_q = det.queries.new_zeros(b, nq, c).scatter(1, index[:, :, None].expand(-1, -1, c), motion.agent_queries)
        # A track's reference in the next frame: its box moved at its decoded velocity (decoded from the
        # sensor tokens, it is reliable from the start of training; the motion prediction is not).
        frame = FrameInstances(
            queries=det.queries, boxes=det.boxes, scores=det.scores, motion_queries=motion_q, motion_traj=traj,
            next_xy=det.boxes[..., 0:2] + dt * det.boxes[..., 5:7], next_yaw=det.boxes[..., 2],
        )
        s = det.track_slot_start
        tracks = _slice_instances(frame, slice(s, None))
        cands = _slice_instances(frame, slice(0, s))
        cands = dataclasses.replace(cands, scores=cands.scores.masked_fill(det.padding[:, :s], 0.0))
        st, slot_ids, cand_ids, born_from = update_instances(st, tracks, cands, cfg)

        ego_best = motion.ego_mode_logits.argmax(-1)
        ego_traj = motion.ego_trajs[torch.arange(b, device=dev), ego_best]
        st = push_ego(st, motion.ego_query, ego_traj)
        return st, torch.cat([cand_ids, slot_ids], 1), born_from

    def _map_memory(self, mp: MapOutput) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Top-k map queries per prior class: queries, points, classes, scores, valid."""
        idx = []
        scores = mp.scores.masked_fill(mp.padding, -1.0)
        for cls, k in enumerate(self.config.map_memory_topk_per_class):
            if k == 0:
                continue
            sc = scores.masked_fill(mp.prior_class != cls, -2.0)
            idx.append(sc.topk(k, dim=1).indices)
        top = torch.cat(idx, 1)
        valid = gather_rows(scores, top) > -0.5
        valid = valid & (gather_rows(mp.prior_class, top) == torch.cat(
            [torch.full((k,), c, device=top.device) for c, k in enumerate(self.config.map_memory_topk_per_class)]
        )[None])
        return (
            gather_rows(mp.queries, top), gather_rows(mp.points, top), gather_rows(mp.prior_class, top),
            gather_rows(mp.scores, top), valid,
        )
