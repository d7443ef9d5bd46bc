"""`sparsead train`: imitation training of SparseAD on collected expert episodes.

Schedule ("merged", the default): every loss from the start, so the two-level memory is trained with
perception (the paper's stages 1 and 2 in one), then the last `planner_fraction` of the steps trains
the motion planner with perception frozen (stage 3). A step trains shuffled short clips
(`sparsead.training.data.ClipSampler`): a no-gradient burn-in fills the memory bank, then a few
consecutive frames are trained with the memory carried and detached between them (streaming
training, as Sparse4D / StreamPETR, without streaming's correlated batches). Track slots follow the
ground-truth agent they were born on (MOTR-style supervision, `track_identity`). AdamW with linear
warm-up and a cosine decay. Everything random is seeded from `TrainConfig.seed` and the thread count
is fixed, so a rebuild gives the same numbers.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from safetensors.torch import load_file

from envs.provenance import git_commit, peak_rss_mb
from sparsead.checkpoint import load_into, read_config, read_metadata, tensors_added_by
from sparsead.config import SparseADConfig, additive_fields, get_config, loss_fields
from envs.shards import load_episodes, read_manifest
from sparsead.losses import SparseADLoss
from sparsead.memory import MemoryState, clear
from sparsead.model import SparseAD
from sparsead.targets import detection_targets, targets_from_observation
from sparsead.training.anchors_fit import fit_anchors
from sparsead.training.data import ClipSampler, FrameTable, add_ear_labels
from sparsead.training.track_identity import empty_identities, next_identities, track_gt_index

PERCEPTION_MODULES = ("token_source", "obstacles", "map_perception")  # the sensor encoder too (paper, stage 3)


@dataclass(frozen=True)
class TrainConfig:
    """Every hyperparameter of a training run, in one place (saved with the checkpoint)."""

    model: str = "small"
    model_overrides: dict = field(default_factory=dict)
    data_root: str = "data/expert"
    sources: tuple[str, ...] = ("expert", "dart")
    seed: int = 0
    clips: int = 24  # clips per step (batch size)
    burn_in_frames: int = 2  # per clip, run without gradient to fill the memory
    train_frames: int = 3  # per clip, trained (frames per step = clips x train_frames)
    # Clips whose memory starts empty at their first trained frame (`ClipSampler`): the first frame of
    # an episode that starts with an ego past. 0 keeps the sampler's random stream as before.
    memoryless_clip_fraction: float = 0.0
    # Clips with a frame where the ego stands and its label drives off are drawn this many times as
    # often (`sparsead.training.data.drive_off_frames`: behaviour cloning's inertia problem). 1: uniform.
    drive_off_clip_weight: float = 1.0
    # Probability that a trained frame's ego query sees no past (ChauffeurNet's past motion dropout,
    # `ClipSampler`). 0: off, the random streams as before.
    ego_past_dropout: float = 0.0
    steps: int = 1400  # 63 min on 2 cores for `small` on 38k frames (measured; validation still falling at the end)
    lr: float = 1.5e-3
    weight_decay: float = 0.01
    warmup_steps: int = 50
    min_lr_ratio: float = 0.05  # cosine decays to lr * this
    grad_clip_norm: float = 5.0
    planner_fraction: float = 0.2  # last part of the steps: planner only, perception frozen (stage 3)
    val_every_steps: int = 350  # open-loop L2 on the validation split (and at the end)
    val_max_episodes: int = 40
    threads: int = 2
    log_every_steps: int = 10
    stop_after_steps: int | None = None  # end early on the full run's schedule (a partial rebuild, to check it)
    # Fine-tuning (a DAgger round on a trained model): start from these weights, their config and anchors.
    init_checkpoint: str | None = None
    # A fine-tune that switches on an additive field (`sparsead.config.additive_fields`) trains the
    # zero-initialised tensors it adds at this multiple of the schedule's rate: they grow from nothing
    # in a few hundred steps (measured: at 1x the plan map cue learnt nothing in 700).
    added_lr_scale: float = 10.0
    # Warm start (a model of another architecture, e.g. a raster token source, from a trained token
    # model): the checkpoint's config with `model_overrides` applied (any field), and every tensor whose
    # name and shape the new model shares loaded from it, with its anchors; the rest starts fresh.
    warm_start_checkpoint: str | None = None
    # The loaded tensors train at this multiple of the schedule's rate, the fresh ones at 1: the
    # loaded planner and decoders adapt to the fresh front end without forgetting what they learnt.
    warm_lr_scale: float = 0.25

    @property
    def planner_start_step(self) -> int:
        return int(round(self.steps * (1.0 - self.planner_fraction)))


@dataclass
class TrainResult:
    model: SparseAD
    history: list[dict]  # one row per logged step: step, lr, loss terms
    validation: list[dict]  # one row per validation: step, L2 in both conventions
    anchors: dict
    wall_time_s: float
    peak_rss_mb: float
    train_frames: int
    train_episodes: int
    drive_off_clip_share: float = 0.0  # of the drawn clips, expected: those with a drive-off frame (0 uniform)
    warm_start_fresh: tuple[str, ...] = ()  # on a warm start: the tensors that started fresh


def cosine_lr(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(1.0, t))))


def detach_state(state: MemoryState) -> MemoryState:
    return dataclasses.replace(state, **{f.name: getattr(state, f.name).detach() for f in dataclasses.fields(state)})


def _targets(obs, labels, config, track_gt=None):
    return targets_from_observation(
        obs, config, ego_future=labels["plan_target_xy_m"], agent_futures=labels["agent_futures_xy_m"],
        ego_future_valid=labels["plan_target_valid"], agent_future_valid=labels["agent_futures_valid"],
        ear=labels.get("ear"), track_gt=track_gt,
    )


def _param_groups(model: SparseAD, cfg: TrainConfig, added: dict, warm: frozenset[str] = frozenset()) -> list[dict]:
    """The optimiser's parameter groups: the tensors an additive field adds over the checkpoint's
    architecture at `added_lr_scale`; on a warm start the loaded tensors (`warm`) at `warm_lr_scale`
    and the fresh ones at 1; the rest at 1."""
    if warm:
        return [{"params": [p for n, p in model.named_parameters() if n in warm], "lr_scale": cfg.warm_lr_scale},
                {"params": [p for n, p in model.named_parameters() if n not in warm], "lr_scale": 1.0}]
    new = tensors_added_by(model, added) if added else set()
    groups = [{"params": [p for n, p in model.named_parameters() if n not in new], "lr_scale": 1.0}]
    if new:
        groups.append({"params": [p for n, p in model.named_parameters() if n in new], "lr_scale": cfg.added_lr_scale})
    return groups


def _clip_step(model: SparseAD, loss_fn: SparseADLoss, table: FrameTable, sampler: ClipSampler,
               cfg: TrainConfig) -> dict:
    """One optimiser step's forward and backward passes over a batch of clips; returns the mean terms of
    the trained frames (gradients accumulated, not applied)."""
    clips = sampler.sample()
    model_cfg = model.config
    b = clips.rows.shape[0]
    state = model.initial_state(b)
    identities = empty_identities(b, model_cfg.max_instances)
    sums: dict[str, float] = {}
    for k in range(clips.rows.shape[1]):
        trained = k >= cfg.burn_in_frames
        obs, labels = table.batch(clips.rows[:, k])
        state = clear(state, torch.from_numpy(clips.fresh[:, k]))
        agents_valid = obs["agents_mask"] > 0.5
        track_gt = track_gt_index(identities, obs["agent_ids"], agents_valid)
        if trained:
            drop = torch.from_numpy(clips.drop_ego_past[:, k]) if cfg.ego_past_dropout > 0.0 else None
            out = model(obs, state, drop_ego_past=drop)
            terms, matches = loss_fn.compute(out, _targets(obs, labels, model_cfg, track_gt))
            (terms["total"] / cfg.train_frames).backward()
            for name, value in terms.items():
                sums[name] = sums.get(name, 0.0) + float(value.detach()) / cfg.train_frames
        else:  # burn-in: the memory and the tracks' identities only
            with torch.no_grad():
                out = model(obs, state)
                matches = loss_fn.detection_matches(out, detection_targets(obs, track_gt))
        inactive = torch.from_numpy(~clips.active[:, k])
        state = clear(detach_state(out.state), inactive)
        identities = next_identities(identities, state.inst_valid, out.track_born_from, matches, obs["agent_ids"],
                                     out.detections.padding.shape[1])
        identities = torch.where(inactive[:, None], torch.full_like(identities, -1), identities)
    return sums


# What validation scores plans with: (plans (F, P, 2), logged futures (F, P, 2), valid (F, P)) -> {convention:
# {metric: value}}; the caller passes the harness's open-loop L2 (`eval.metrics.open_loop.l2_errors`), so the
# model package does not import the evaluation layer above it.
PlanMetric = Callable[[np.ndarray, np.ndarray, np.ndarray], dict]


@torch.no_grad()
def validate(model: SparseAD, table: FrameTable, max_episodes: int, plan_metric: PlanMetric) -> dict:
    """`plan_metric` (open-loop L2, both conventions, see METRICS.md) of the chosen plan against the logged
    ego future, memory running along each episode (episodes of equal length are batched together)."""
    was_training = model.training
    model.eval()
    plans, gts, valids = [], [], []
    order = np.arange(min(max_episodes, len(table.lengths)))
    for length in np.unique(table.lengths[order]):
        group = order[table.lengths[order] == length]
        state = model.initial_state(len(group))
        for f in range(int(length)):
            obs, labels = table.batch(table.starts[group] + f)
            out = model(obs, state)
            state = out.state
            plans.append(out.plan.double().numpy())
            gts.append(labels["ego_future_xy_m"].double().numpy())
            valids.append(labels["ego_future_valid"].numpy())
    model.train(was_training)
    res = plan_metric(np.concatenate(plans), np.concatenate(gts), np.concatenate(valids))
    flat = {f"{k}__{conv}": float(v) for conv, d in res.items() if isinstance(d, dict) for k, v in d.items()}
    flat["frames"] = int(sum(len(p) for p in plans))
    return flat


RASTER_SOURCES = ("raster", "dense_bev")  # token sources that read the bev_raster observation


def _model_config(cfg: TrainConfig) -> tuple[SparseADConfig, dict]:
    """The config of the model to train and, for a fine-tune, the additive fields it switches on (checked:
    a fine-tune keeps the checkpoint's config but for loss weights and additive fields)."""
    if cfg.init_checkpoint is not None and cfg.warm_start_checkpoint is not None:
        raise ValueError("TrainConfig: give init_checkpoint (a fine-tune) or warm_start_checkpoint, not both")
    if cfg.init_checkpoint is not None:
        model_cfg = read_config(cfg.init_checkpoint)
        structural = sorted(set(cfg.model_overrides) - loss_fields() - additive_fields())
        if structural or model_cfg.name != cfg.model:
            raise ValueError(f"{cfg.init_checkpoint}: a fine-tune keeps the checkpoint's config "
                             f"({model_cfg.name!r}); give no model of its own and model options only "
                             f"for loss weights or for {sorted(additive_fields())} (not {structural})")
        added = {k: v for k, v in cfg.model_overrides.items() if k in additive_fields()}
        return dataclasses.replace(model_cfg, **added), added
    if cfg.warm_start_checkpoint is not None:
        return dataclasses.replace(read_config(cfg.warm_start_checkpoint), **cfg.model_overrides), {}
    return get_config(cfg.model, **cfg.model_overrides), {}


def _checkpoint_anchors(model: SparseAD, path: str | Path) -> dict:
    """The anchors record of a model loaded from `path`: its training metadata's, with the loaded tensors."""
    return {**json.loads(read_metadata(path).get("training", "{}")).get("anchors", {}),
            "agent_anchors": model.motion_planner.agent_anchors.detach().clone(),
            "plan_anchors": model.motion_planner.plan_anchors.detach().clone()}


def warm_start(model: SparseAD, path: str | Path) -> tuple[frozenset[str], tuple[str, ...]]:
    """Load every tensor of `path` whose name and shape `model` shares; returns the names loaded and
    the model's tensors left fresh (sorted)."""
    state = load_file(str(path))
    own = model.state_dict()
    loaded = {k: v for k, v in state.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    with torch.no_grad():
        model.load_state_dict({**own, **loaded}, strict=True)
    return frozenset(loaded), tuple(sorted(set(own) - set(loaded)))


def train(cfg: TrainConfig, progress: Callable[[int, dict], None] | None = None, *,
          plan_metric: PlanMetric) -> TrainResult:
    """Train as `cfg` says; `plan_metric` scores the validation plans (see `PlanMetric`)."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    start = time.perf_counter()
    read_manifest(cfg.data_root)  # a clear error when the dataset is missing
    model_cfg, added = _model_config(cfg)
    raster_model = model_cfg.token_source in RASTER_SOURCES
    train_episodes = load_episodes(cfg.data_root, ["train"], cfg.sources, with_log=raster_model)
    val_episodes = load_episodes(cfg.data_root, ["val"], ("expert",), with_log=raster_model)
    train_table = FrameTable.from_episodes(train_episodes)
    val_table = FrameTable.from_episodes(val_episodes)
    add_ear_labels(train_table, model_cfg)
    if raster_model:  # shards store no raster: drawn on the fly, as the env draws it
        from sparsead.training.rasters import rasterizer_for

        train_table = dataclasses.replace(train_table, rasterize=rasterizer_for(train_episodes))
        val_table = dataclasses.replace(val_table, rasterize=rasterizer_for(val_episodes))
    del train_episodes, val_episodes  # the tables hold what training reads (and the logs are large)
    model = SparseAD(model_cfg)
    model.reseed(cfg.seed)
    warm, fresh = frozenset(), ()
    if cfg.warm_start_checkpoint is not None:
        warm, fresh = warm_start(model, cfg.warm_start_checkpoint)  # the anchors among them
        anchors = _checkpoint_anchors(model, cfg.warm_start_checkpoint)
    elif cfg.init_checkpoint is not None:
        load_into(model, cfg.init_checkpoint, frozenset(added))  # its anchors too: the modes it was trained with
        # loss weights changed for the fine-tune only now, so the loaded config matched the checkpoint's;
        # the saved checkpoint records them
        model_cfg = model.config = dataclasses.replace(model_cfg, **cfg.model_overrides)
        anchors = _checkpoint_anchors(model, cfg.init_checkpoint)
    else:
        anchors = fit_anchors(train_table, model_cfg.motion_modes, model_cfg.plan_modes, cfg.seed)
        model.motion_planner.agent_anchors.copy_(anchors["agent_anchors"])
        model.motion_planner.plan_anchors.copy_(anchors["plan_anchors"])
    loss_fn = SparseADLoss(model_cfg)
    opt = torch.optim.AdamW(_param_groups(model, cfg, added, warm), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sampler = ClipSampler(train_table, cfg.clips, cfg.burn_in_frames, cfg.train_frames, cfg.seed,
                          cfg.memoryless_clip_fraction, cfg.drive_off_clip_weight, cfg.ego_past_dropout)
    history, validation = [], []
    model.train()
    last = cfg.steps if cfg.stop_after_steps is None else min(cfg.steps, cfg.stop_after_steps)
    for step in range(last):
        if step == cfg.planner_start_step:  # stage 3: perception frozen, the planner goes on
            for name in PERCEPTION_MODULES:
                getattr(model, name).requires_grad_(False)
        for group in opt.param_groups:
            group["lr"] = cosine_lr(step, cfg) * group["lr_scale"]
        opt.zero_grad(set_to_none=True)
        terms = _clip_step(model, loss_fn, train_table, sampler, cfg)
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip_norm)
        opt.step()
        if step % cfg.log_every_steps == 0 or step == last - 1:
            frames_seen = (step + 1) * cfg.clips * cfg.train_frames
            row = {"step": step, "lr": opt.param_groups[0]["lr"], "epoch": frames_seen / train_table.num_frames,
                   **terms}
            history.append(row)
            if progress:
                progress(step, row)
        if (step + 1) % cfg.val_every_steps == 0 or step == last - 1:
            v = {"step": step + 1, **validate(model, val_table, cfg.val_max_episodes, plan_metric)}
            validation.append(v)
            if progress:
                progress(step, {"validation": v})
    for name in PERCEPTION_MODULES:
        getattr(model, name).requires_grad_(True)
    model.eval()
    return TrainResult(model, history, validation, anchors, time.perf_counter() - start, peak_rss_mb(),
                       train_table.num_frames, len(train_table.lengths), sampler.drive_off_clip_share, fresh)


def save_training_outputs(result: TrainResult, cfg: TrainConfig, out_dir: str | Path, checkpoint: str | Path) -> dict:
    """Checkpoint (safetensors, with the training record in its metadata), history JSON, curve PNG."""
    from sparsead.checkpoint import save_checkpoint
    from sparsead.training.curves import plot_training_curves

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = read_manifest(cfg.data_root)
    record = {
        "train_config": {**asdict(cfg), "sources": list(cfg.sources)},
        "data": {"root": cfg.data_root, "format": manifest["format"], "frames_by_split": manifest["frames_by_split"],
                 "episodes_by_split": manifest["episodes_by_split"],
                 "train_episodes": sorted(e["file"] for e in manifest["episodes"]
                                          if e["split"] == "train" and e["source"] in cfg.sources),
                 "collected_at_commit": sorted({e["code_commit"] for e in manifest["episodes"]}),
                 # which expert labelled the dart / dagger frames ({} for the defaults, and older shards)
                 "labeller_options": [json.loads(o) for o in sorted({json.dumps(e.get("labeller_options", {}), sort_keys=True)
                                                                     for e in manifest["episodes"]})]},
        "anchors": {"classes_seen": result.anchors.get("classes_seen"),
                    "plan_frames_per_command": result.anchors.get("plan_frames_per_command")},
        "validation": result.validation,
        "wall_time_s": result.wall_time_s,
        "peak_rss_mb": result.peak_rss_mb,
        "train_frames": result.train_frames,
        "drive_off_clip_share": result.drive_off_clip_share,
    }
    record["code_commit"] = git_commit()
    if cfg.init_checkpoint is not None:  # which weights it started from, by content
        record["init_checkpoint_sha256"] = hashlib.sha256(Path(cfg.init_checkpoint).read_bytes()).hexdigest()
    if cfg.warm_start_checkpoint is not None:
        record["warm_start"] = {"checkpoint_sha256": hashlib.sha256(Path(cfg.warm_start_checkpoint).read_bytes()).hexdigest(),
                                "fresh_tensors": list(result.warm_start_fresh)}
    save_checkpoint(result.model, checkpoint, {"training": json.dumps(record)})
    (out_dir / "history.json").write_text(json.dumps({"history": result.history, **record}, indent=1))
    plot_training_curves(result.history, result.validation, out_dir / "training_curve.png")
    return record
