"""`SparseADPolicy`: the harness's Policy protocol around the SparseAD model.

`reset(seed)` clears the memory bank and reseeds the token noise; `act(observation)` runs one
frame on a batch of one under `torch.inference_mode()` and returns a `PlannedTrajectory` with
the plan for the observation's command, per-agent predictions and decoded perception extras.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from envs.trajectory import (
    PLAN_DT_S,
    PLAN_STEPS,
    PREDICTION_MODES,
    PREDICTION_STEPS,
    AgentPredictions,
    PlannedTrajectory,
)
from sparsead.batch import observation_to_batch, stack_observations
from sparsead.batched_act import batch_element, concat_states
from sparsead.checkpoint import CheckpointMismatchError, check_config, load_into, read_config, save_checkpoint
from sparsead.config import SparseADConfig, additive_fields, get_config, loss_fields
from sparsead.memory import MemoryBank
from sparsead.model import SparseAD, SparseADOutput
from sparsead.plan_selection import PLAN_SELECTIONS, LaneAwareConfig, RescoreConfig, rescore_output

__all__ = ["SparseADPolicy", "save_checkpoint", "CheckpointMismatchError"]

WAYPOINT_LIMIT_M = 100.0  # per coordinate: |w| <= 141 m, inside the harness's 150 m
MAP_OUTPUT_POINTS = 20  # points sampled on each decoded map curve for the perception outputs (as observed)


class SparseADPolicy:
    name = "sparsead"
    privileged = False

    def __init__(
        self,
        model: SparseAD,
        device: torch.device | str = "cpu",
        num_threads: int | None = None,
        detection_score_threshold: float = 0.3,
        map_score_threshold: float = 0.3,
        plan_selection: Literal["learned", "collision-aware", "lane-aware"] = "collision-aware",
        track_birth_score: float | None = None,
        lane_snap_reach_m: float | None = None,
        lane_weight_per_m: float = LaneAwareConfig.lane_weight_per_m,
        lane_tolerance_m: float = LaneAwareConfig.lane_tolerance_m,
        all_collide_tie_break: Literal["shortest-path", "learned"] = RescoreConfig.all_collide_tie_break,
        stop_before_unavoidable_collision: bool = RescoreConfig.stop_before_unavoidable_collision,
        stop_or_go_by_mass: bool = RescoreConfig.stop_or_go_by_mass,
        min_go_share: float = RescoreConfig.min_go_share,
        low_ttc_penalty: float = RescoreConfig.low_ttc_penalty,
        raster_visibility: bool = False,
    ):
        """`plan_selection`: execute the command's best-scored mode (`learned`) or rescore the modes
        against SparseAD's own detections and predictions first (`collision-aware`, SparseDrive's
        rescore; see `sparsead.plan_selection`), or after that rescore also penalise modes that leave
        SparseAD's own decoded centerlines (`lane-aware`). `track_birth_score`: the detection score above which a
        new track is born, in (0, 1) (None: the checkpoint config's), an inference threshold to
        calibrate on validation seeds. `lane_snap_reach_m`: how far across (m) a plan anchor's waypoint may
        lie from a decoded centerline and still be snapped onto it (`sparsead.lane_snap`; None: the
        checkpoint config's `plan_lane_snap_reach_m`); it does nothing where the planner does not snap
        (`plan_lane_snap` false). `lane_weight_per_m`, `lane_tolerance_m`: the `lane-aware` cost
        (`sparsead.plan_selection.LaneAwareConfig`). `all_collide_tie_break`: where every mode collides,
        which of the latest-colliding modes the rescore takes, and `stop_before_unavoidable_collision`:
        whether it then holds short of the collision; `stop_or_go_by_mass`: whether the rescore first
        decides to stay or go, going where the modes that go hold more than `min_go_share` of the
        probability, and `low_ttc_penalty`: how much of its logit a mode loses that would bring the ego
        within the TTC bound of a predicted agent (0: not tested; `sparsead.plan_selection.RescoreConfig`).
        `raster_visibility`: a raster model is given
        rasters that leave out what vehicles hide from the ego (`envs.render.RasterConfig.visibility`)."""
        if track_birth_score is not None:
            if not 0.0 < track_birth_score < 1.0:
                raise ValueError(f"track_birth_score must be in (0, 1), got {track_birth_score}")
            model.config = dataclasses.replace(model.config, track_birth_score=float(track_birth_score))
        if lane_snap_reach_m is not None and not lane_snap_reach_m > 0.0:
            raise ValueError(f"lane_snap_reach_m must be > 0 m, got {lane_snap_reach_m}")
        if lane_snap_reach_m is not None and model.config.plan_lane_snap:
            model.config = dataclasses.replace(model.config, plan_lane_snap_reach_m=float(lane_snap_reach_m))
            model.motion_planner.config = model.config  # the planner reads its snap from its own config
        cfg = model.config
        if (cfg.plan_steps, cfg.dt_s) != (PLAN_STEPS, PLAN_DT_S):
            raise ValueError(f"config plans {cfg.plan_steps} steps at {cfg.dt_s} s; the harness needs {PLAN_STEPS} at {PLAN_DT_S} s")
        if (cfg.motion_modes, cfg.motion_steps) != (PREDICTION_MODES, PREDICTION_STEPS):
            raise ValueError(f"config predicts {cfg.motion_modes} x {cfg.motion_steps}; the harness needs {PREDICTION_MODES} x {PREDICTION_STEPS}")
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.config = cfg
        self.num_threads = num_threads
        self.detection_score_threshold = detection_score_threshold
        self.map_score_threshold = map_score_threshold
        if plan_selection not in PLAN_SELECTIONS:
            raise ValueError(f"plan_selection must be one of {PLAN_SELECTIONS}, not {plan_selection!r}")
        self.plan_selection = plan_selection
        self.rescore_config = RescoreConfig(all_collide_tie_break=all_collide_tie_break,
                                            stop_before_unavoidable_collision=bool(stop_before_unavoidable_collision),
                                            stop_or_go_by_mass=bool(stop_or_go_by_mass),
                                            min_go_share=float(min_go_share),
                                            low_ttc_penalty=float(low_ttc_penalty))
        costs = dict(lane_weight_per_m=lane_weight_per_m, lane_tolerance_m=lane_tolerance_m)
        negative = {k: v for k, v in costs.items() if not v >= 0.0}
        if negative:
            raise ValueError(f"lane-aware costs must be >= 0, got {negative}")
        self.lane_aware_config = LaneAwareConfig(**{k: float(v) for k, v in costs.items()})
        self.memory = MemoryBank(cfg)
        self.last_output: SparseADOutput | None = None
        if raster_visibility and "bev_raster" not in model.observation_keys:
            raise ValueError(f"raster_visibility needs a model that reads bev_raster (token_source {cfg.token_source!r})")
        self.raster_visibility = bool(raster_visibility)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def untrained(cls, config_name: str | SparseADConfig = "small", seed: int = 0, **kwargs) -> "SparseADPolicy":
        """A randomly initialised model, built deterministically from `seed` (global RNG untouched)."""
        cfg = get_config(config_name) if isinstance(config_name, str) else config_name
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            model = SparseAD(cfg)
        return cls(model, **kwargs)

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, expected_config: str | SparseADConfig | None = None, **kwargs
    ) -> "SparseADPolicy":
        """Load a safetensors checkpoint; with `expected_config`, refuse one whose config differs (in
        anything but what a fine-tune may change: the training loss's weights and the additive fields,
        `sparsead.config.additive_fields`)."""
        found = read_config(path)
        if expected_config is not None:
            exp = get_config(expected_config) if isinstance(expected_config, str) else expected_config
            check_config(exp, found, path, ignore=loss_fields() | additive_fields())
        model = SparseAD(found)
        load_into(model, path)
        return cls(model, **kwargs)

    def save(self, path: str | Path, extra_metadata: dict[str, str] | None = None) -> None:
        save_checkpoint(self.model, path, extra_metadata)

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The observation keys it reads (the harness turns the `bev_raster` key on for a raster model)."""
        return self.model.observation_keys

    @property
    def raster_config(self):
        """The `bev_raster` it reads (`envs.render.RasterConfig`: the model's range and resolution), None
        for a model that reads none."""
        if "bev_raster" not in self.observation_keys:
            return None
        from envs.render import RasterConfig

        return RasterConfig(range_m=self.config.perception_range_m,
                            resolution_m_per_px=self.config.raster_resolution_m_per_px,
                            visibility=self.raster_visibility)

    # ------------------------------------------------------------------ protocol
    def reset(self, seed: int | None) -> None:
        self.memory.reset()
        self.model.reseed(seed)
        self.last_output = None

    def act(self, observation: dict[str, np.ndarray]) -> PlannedTrajectory:
        if self.num_threads is not None:
            torch.set_num_threads(self.num_threads)
        batch = observation_to_batch(observation, self.device)
        with torch.inference_mode():
            out = self._select(batch, self.model(batch, self.memory.get(1, self.device)))
        return self._finish(observation, out)

    # ------------------------------------------------------------------ lockstep (several episodes at once)
    @property
    def lockstep_exact(self) -> bool:
        """Whether `act_batch` gives every episode the plan `act` would: no random token noise at evaluation
        (the peers share the model's random stream, so noisy frames would draw each other's noise)."""
        return not self.model.token_source.noise.in_eval

    def spawn(self) -> "SparseADPolicy":
        """A policy for another episode run in lockstep with this one: the same model and options, its own
        memory (`reset` it before its episode)."""
        twin = copy.copy(self)
        twin.memory = MemoryBank(self.config)
        twin.last_output = None
        return twin

    def act_batch(self, observations: Sequence[dict[str, np.ndarray]],
                  peers: Sequence["SparseADPolicy"]) -> list[PlannedTrajectory]:
        """`peers[i].act(observations[i])` for every i in one forward pass (peers: this policy and its
        `spawn`s, each in its own episode): the same plans and outputs up to float32 rounding
        (`sparsead.batched_act.LOCKSTEP_PLAN_TOLERANCE_M`, and why)."""
        if len(observations) != len(peers) or not peers:
            raise ValueError(f"act_batch needs one peer per observation, got {len(observations)} and {len(peers)}")
        if any(p.model is not self.model for p in peers):
            raise ValueError("act_batch's peers must share this policy's model (its spawns)")
        if self.num_threads is not None:
            torch.set_num_threads(self.num_threads)
        size = len(peers)
        batch = stack_observations(observations, self.device)
        state = concat_states([p.memory.get(1, self.device) for p in peers])
        with torch.inference_mode():
            out = self._select(batch, self.model(batch, state))
        return [peer._finish(obs, batch_element(out, i, size)) for i, (obs, peer) in enumerate(zip(observations, peers))]

    def _select(self, batch: dict[str, torch.Tensor], out: SparseADOutput) -> SparseADOutput:
        """The executed plan: the learned one, or rescored (`plan_selection`)."""
        if self.plan_selection == "learned":
            return out
        # the ego's footprint only: its speed, acceleration and yaw rate are never read
        ego_size = batch["ego_status"][:, 3:5].float()
        lanes = self.lane_aware_config if self.plan_selection == "lane-aware" else None
        plan_t, mode, _ = rescore_output(out, ego_size, self.rescore_config, lanes, self.config.dt_s)
        return dataclasses.replace(out, plan=plan_t, plan_mode=mode)

    def _finish(self, observation: dict[str, np.ndarray], out: SparseADOutput) -> PlannedTrajectory:
        """A batch-of-one output -> the planned trajectory; the memory kept (or forgotten if poisoned)."""
        plan = out.plan[0].double().cpu().numpy()
        if not np.isfinite(plan).all():  # never hand the harness a NaN; forget a poisoned memory
            plan = np.zeros((PLAN_STEPS, 2))
            self.memory.reset()
        else:
            self.memory.set(out.state)
        self.last_output = out
        plan = np.clip(plan, -WAYPOINT_LIMIT_M, WAYPOINT_LIMIT_M)
        return PlannedTrajectory(
            waypoints_xy_m=plan, predictions=self._predictions(observation, out), extras=self._extras(observation, out)
        )

    # ------------------------------------------------------------------ outputs
    def _predictions(self, obs: dict[str, np.ndarray], out: SparseADOutput) -> AgentPredictions:
        real = np.flatnonzero(np.asarray(obs["agents_mask"]) > 0.5)
        trajs = out.agent_trajs[0].double().cpu().numpy()[real]  # (N, K, T, 2)
        probs = out.agent_mode_probs[0].double().cpu().numpy()[real]
        matched = out.agent_matched[0].cpu().numpy()[real]
        # Agents SparseAD did not associate with a decoded instance: constant-velocity fallback.
        agents = np.asarray(obs["agents"], dtype=np.float64)[real]
        t = np.arange(1, PREDICTION_STEPS + 1) * PLAN_DT_S
        cv = agents[:, None, None, 0:2] + t[None, None, :, None] * agents[:, None, None, 5:7]
        trajs = np.where(matched[:, None, None, None], trajs, np.broadcast_to(cv, trajs.shape))
        trajs = np.clip(np.nan_to_num(trajs), -1e3, 1e3)
        probs = np.where(np.isfinite(probs), probs, 0.0)
        probs = np.where(probs.sum(-1, keepdims=True) > 0, probs, 1.0)
        probs = probs / probs.sum(-1, keepdims=True)
        return AgentPredictions(
            agent_ids=np.asarray(obs["agent_ids"])[real].astype(np.int64),
            trajectories_xy_m=trajs,
            mode_scores=probs,
        )

    def _extras(self, obs: dict[str, np.ndarray], out: SparseADOutput) -> dict:
        det, mp = out.detections, out.map
        real = np.flatnonzero(np.asarray(obs["agents_mask"]) > 0.5)
        keep = ((det.scores[0] > self.detection_score_threshold) & ~det.padding[0]).cpu().numpy()
        mkeep = ((mp.scores[0] > self.map_score_threshold) & ~mp.padding[0]).cpu().numpy()
        np_ = lambda x: x[0].float().cpu().numpy()  # noqa: E731
        every = (~det.padding[0]).cpu().numpy()
        map_every = (~mp.padding[0]).cpu().numpy()
        return {
            # Every decoded (non-padding) query, unthresholded: what the perception metrics score
            # (AP sweeps the score). Ego frame; see `eval.metrics.perception`.
            "perception": {
                "boxes": np_(det.boxes)[every],  # (n, 7) x, y, yaw, length, width, vx, vy
                "box_scores": np_(det.scores)[every],
                "box_labels": det.labels[0].cpu().numpy()[every],  # AgentClass
                "track_ids": out.track_ids[0].cpu().numpy()[every],  # 0: not tracked
                "map_polylines": self.model.map_perception.sample_curves(  # (m, MAP_OUTPUT_POINTS, 2)
                    mp.control_points, mp.prior_class, MAP_OUTPUT_POINTS)[0].float().cpu().numpy()[map_every],
                "map_scores": np_(mp.scores)[map_every],
                "map_labels": mp.labels[0].cpu().numpy()[map_every],  # MapElementType
            },
            "boxes": np_(det.boxes)[keep],  # (n, 7) x, y, yaw, length, width, vx, vy
            "box_scores": np_(det.scores)[keep],
            "box_labels": det.labels[0].cpu().numpy()[keep],
            "track_ids": out.track_ids[0].cpu().numpy()[keep],
            "map_polylines": np_(mp.points)[mkeep],  # (m, S, 2)
            "map_control_points": np_(mp.control_points)[mkeep],
            "map_labels": mp.labels[0].cpu().numpy()[mkeep],
            "map_scores": np_(mp.scores)[mkeep],
            "plans": np_(out.plans),  # (3, Kp, P, 2)
            "plan_mode": int(out.plan_mode[0]),  # executed mode of the command's plans
            "plan_mode_learned": int(out.command_plan_scores[0].argmax()),  # the learned score's own choice
            "plan_scores": np_(out.command_plan_scores),
            "ego_trajs": np_(out.ego_trajs),
            "ego_status_decoded": np_(out.ego_status),  # auxiliary head, never an input
            # per real agent, in the order of `predictions.agent_ids`
            "prediction_matched": out.agent_matched[0].cpu().numpy()[real],
            "ear_probs": torch.softmax(out.agent_ear_logits[0], -1).float().cpu().numpy()[real],  # (N, 2, 3)
        }
