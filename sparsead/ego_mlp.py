"""The ego-status-only MLP baseline ("ego status is all you need", AD-MLP): an honest foil.

It sees ONLY the ego's own state and the high-level command, nothing about agents or the map,
and outputs 6 ego-frame waypoints 0.5 s apart (x forward, y left, metres). On nuScenes such a
model matches perception-based planners in open-loop L2; the harness shows what it does in
closed loop.

Feature layout (`ego_features`, F = `EGO_FEATURE_DIM` = 33, float32, raw units):

| index   | content                                                                           |
|---------|-----------------------------------------------------------------------------------|
| 0..4    | `ego_status`: speed m/s, longitudinal accel m/s^2, yaw rate rad/s, length m, width m |
| 5..24   | `ego_history` (5, 4) flattened row-major, oldest frame first: x m, y m, yaw rad,    |
|         | speed m/s per frame, in the current ego frame; invalid frames zeroed               |
| 25..29  | `ego_history_mask` (5,), 1 valid / 0 missing                                       |
| 30..32  | `command` one-hot (left, straight, right)                                          |

`EGO_FEATURE_KEYS` are the only observation keys read. Normalisation is inside the model: the
buffers `feature_mean` / `feature_std` and `target_mean` / `target_std` (per waypoint and
coordinate) are fitted on the training set by `train_ego_mlp` and saved with the weights; an
unfitted model uses mean 0, std 1 (identity). `forward` takes the raw features and returns
metres: ``net((f - feature_mean) / feature_std) * target_std + target_mean``.

Checkpoints are one safetensors file with every weight and buffer and the JSON config in the
metadata (key `ego_mlp_config`, format `ego-mlp-safetensors/1`); loading into a different config
is refused naming every differing field.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file
from torch import nn

from envs.scene import HISTORY_FRAMES
from envs.trajectory import PLAN_DT_S, PLAN_STEPS, PlannedTrajectory
from sparsead.checkpoint import CheckpointMismatchError, read_metadata, write_state_dict

log = logging.getLogger(__name__)

EGO_FEATURE_KEYS = ("ego_status", "ego_history", "ego_history_mask", "command")
EGO_STATUS_DIM = 5
EGO_HISTORY_DIM = 4  # x, y, yaw, speed
NUM_COMMANDS = 3
EGO_FEATURE_DIM = EGO_STATUS_DIM + HISTORY_FRAMES * EGO_HISTORY_DIM + HISTORY_FRAMES + NUM_COMMANDS  # 33
FEATURE_LAYOUT = "ego_status5+ego_history5x4+ego_history_mask5+command3/v1"
FEATURE_SLICES = {
    "ego_status": slice(0, EGO_STATUS_DIM),
    "ego_history": slice(EGO_STATUS_DIM, EGO_STATUS_DIM + HISTORY_FRAMES * EGO_HISTORY_DIM),
    "ego_history_mask": slice(EGO_STATUS_DIM + HISTORY_FRAMES * EGO_HISTORY_DIM, EGO_FEATURE_DIM - NUM_COMMANDS),
    "command": slice(EGO_FEATURE_DIM - NUM_COMMANDS, EGO_FEATURE_DIM),
}
MIN_STD = 1e-3  # a fitted std below this (a constant feature) is replaced by 1
WAYPOINT_LIMIT_M = 100.0  # per coordinate, as SparseADPolicy: inside the harness's 150 m

CONFIG_KEY = "ego_mlp_config"
FORMAT_KEY = "format"
FORMAT = "ego-mlp-safetensors/1"


@dataclass(frozen=True)
class EgoMLPConfig:
    """Every EgoMLP architecture choice in one place (training knobs are `train_ego_mlp` args)."""

    name: str = "ego-mlp"
    hidden_dim: int = 256
    num_layers: int = 3  # hidden layers (Linear + ReLU [+ Dropout]); then one output Linear
    dropout: float = 0.0
    feature_dim: int = EGO_FEATURE_DIM
    feature_layout: str = FEATURE_LAYOUT
    plan_steps: int = PLAN_STEPS
    plan_dt_s: float = PLAN_DT_S

    def __post_init__(self) -> None:
        if self.hidden_dim < 1 or self.num_layers < 0 or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"invalid EgoMLPConfig: {self}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "EgoMLPConfig":
        d = json.loads(text)
        unknown = sorted(set(d) - {f.name for f in fields(cls)})
        if unknown:
            raise CheckpointMismatchError(f"unknown EgoMLPConfig field(s): {unknown}")
        return cls(**d)

    def diff(self, other: "EgoMLPConfig") -> dict[str, tuple[Any, Any]]:
        a, b = self.to_dict(), other.to_dict()
        return {k: (a[k], b[k]) for k in a if a[k] != b[k]}


# ---------------------------------------------------------------------------------- features
ObsBatch = Mapping[str, np.ndarray] | Sequence[Mapping[str, np.ndarray]]


def _stack_key(batch_of_obs: ObsBatch, key: str, shape: tuple[int, ...]) -> np.ndarray:
    if isinstance(batch_of_obs, Mapping):
        a = np.asarray(batch_of_obs[key], dtype=np.float32)
    elif len(batch_of_obs):
        a = np.stack([np.asarray(o[key], dtype=np.float32) for o in batch_of_obs])
    else:
        a = np.zeros((0, *shape), np.float32)
    if a.shape == shape:  # one unbatched observation
        a = a[None]
    if a.shape[1:] != shape:
        raise ValueError(f"observation key {key!r} must be {shape} or (B, *{shape}), got {a.shape}")
    return a


def ego_features(batch_of_obs: ObsBatch) -> np.ndarray:
    """Observations -> (B, EGO_FEATURE_DIM) float32 raw features (layout in the module docstring).

    Accepts one observation dict (arrays as in `envs.observation`), a dict of arrays with a
    leading batch axis, or a sequence of observation dicts. Reads only `EGO_FEATURE_KEYS`.
    """
    status = _stack_key(batch_of_obs, "ego_status", (EGO_STATUS_DIM,))
    hist = _stack_key(batch_of_obs, "ego_history", (HISTORY_FRAMES, EGO_HISTORY_DIM))
    mask = _stack_key(batch_of_obs, "ego_history_mask", (HISTORY_FRAMES,))
    command = _stack_key(batch_of_obs, "command", (NUM_COMMANDS,))
    b = len(status)
    if not len(hist) == len(mask) == len(command) == b:
        raise ValueError("observation keys disagree on the batch size")
    mask = (mask > 0.5).astype(np.float32)
    hist = hist * mask[..., None]
    feats = np.concatenate([status, hist.reshape(b, -1), mask, command], axis=1)
    return np.nan_to_num(feats, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)


# ---------------------------------------------------------------------------------- model
class EgoMLP(nn.Module):
    """raw ego features (B, F) -> ego-frame waypoints (B, plan_steps, 2) in metres."""

    ego_features = staticmethod(ego_features)

    def __init__(self, config: EgoMLPConfig | None = None):
        super().__init__()
        self.config = config = config or EgoMLPConfig()
        if config.feature_dim != EGO_FEATURE_DIM or config.feature_layout != FEATURE_LAYOUT:
            raise ValueError(
                f"config feature layout {config.feature_layout!r} ({config.feature_dim}) is not this code's "
                f"{FEATURE_LAYOUT!r} ({EGO_FEATURE_DIM})"
            )
        layers: list[nn.Module] = []
        width = config.feature_dim
        for _ in range(config.num_layers):
            layers += [nn.Linear(width, config.hidden_dim), nn.ReLU()]
            if config.dropout > 0:
                layers.append(nn.Dropout(config.dropout))
            width = config.hidden_dim
        layers.append(nn.Linear(width, config.plan_steps * 2))
        self.net = nn.Sequential(*layers)
        self.register_buffer("feature_mean", torch.zeros(config.feature_dim))
        self.register_buffer("feature_std", torch.ones(config.feature_dim))
        self.register_buffer("target_mean", torch.zeros(config.plan_steps, 2))
        self.register_buffer("target_std", torch.ones(config.plan_steps, 2))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        x = (features.to(self.feature_mean.dtype) - self.feature_mean) / self.feature_std
        y = self.net(x).view(-1, self.config.plan_steps, 2)
        return y * self.target_std + self.target_mean

    @torch.no_grad()
    def fit_normalisation(self, features: np.ndarray, targets: np.ndarray, target_valid: np.ndarray) -> None:
        """Set the normalisation buffers from training features (N, F) and valid targets (N, P, 2)."""
        f = np.asarray(features, dtype=np.float64)
        mean, std = f.mean(0), f.std(0)
        self.feature_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.feature_std.copy_(torch.as_tensor(np.where(std > MIN_STD, std, 1.0), dtype=torch.float32))
        t = np.asarray(targets, dtype=np.float64)
        v = np.asarray(target_valid, dtype=bool)[..., None] & np.isfinite(t)  # (N, P, 2)
        count = v.sum(0)
        tz = np.where(v, t, 0.0)
        tmean = np.where(count > 0, tz.sum(0) / np.maximum(count, 1), 0.0)
        tvar = np.where(count > 0, (np.where(v, t - tmean, 0.0) ** 2).sum(0) / np.maximum(count, 1), 1.0)
        tstd = np.sqrt(tvar)
        self.target_mean.copy_(torch.as_tensor(tmean, dtype=torch.float32))
        self.target_std.copy_(torch.as_tensor(np.where(tstd > MIN_STD, tstd, 1.0), dtype=torch.float32))

    @torch.no_grad()
    def predict(self, batch_of_obs: ObsBatch) -> np.ndarray:
        """Observations -> (B, plan_steps, 2) float64 waypoints (eval mode, no grad)."""
        was = self.training
        self.eval()
        try:
            feats = torch.as_tensor(ego_features(batch_of_obs), device=self.feature_mean.device)
            return self(feats).double().cpu().numpy()
        finally:
            self.train(was)


# ---------------------------------------------------------------------------------- training
def _l1(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    w = valid[..., None].to(pred.dtype).expand_as(pred)
    return (torch.abs(pred - target) * w).sum() / w.sum().clamp(min=1.0)


def _prepare(frames: Mapping[str, np.ndarray], targets: np.ndarray, target_valid: np.ndarray | None, plan_steps: int):
    feats = ego_features(frames)
    t = np.asarray(targets, dtype=np.float32)
    if t.shape != (len(feats), plan_steps, 2):
        raise ValueError(f"targets must be ({len(feats)}, {plan_steps}, 2), got {t.shape}")
    v = np.ones(t.shape[:2], bool) if target_valid is None else np.asarray(target_valid, dtype=bool)
    if v.shape != t.shape[:2]:
        raise ValueError(f"target_valid must be {t.shape[:2]}, got {v.shape}")
    v = v & np.isfinite(t).all(-1)
    t = np.where(v[..., None], t, 0.0).astype(np.float32)
    return feats, t, v


@torch.no_grad()
def evaluate_l2(model: EgoMLP, features: np.ndarray, targets: np.ndarray, target_valid: np.ndarray) -> float:
    """Mean L2 error (m) over the valid waypoints of every frame; NaN if none is valid."""
    was = model.training
    model.eval()
    try:
        pred = model(torch.as_tensor(features)).double().numpy()
    finally:
        model.train(was)
    err = np.linalg.norm(pred - targets, axis=-1)
    return float(err[target_valid].mean()) if target_valid.any() else math.nan


def train_ego_mlp(
    frames: Mapping[str, np.ndarray],
    targets: np.ndarray,
    target_valid: np.ndarray | None,
    config: EgoMLPConfig | None = None,
    epochs: int = 100,
    lr: float = 1e-3,
    seed: int = 0,
    val: tuple[Mapping[str, np.ndarray], np.ndarray, np.ndarray | None] | None = None,
    batch_size: int = 256,
    weight_decay: float = 1e-4,
) -> tuple[EgoMLP, dict[str, list[float]]]:
    """Train an EgoMLP on F frames; returns (model in eval mode, history).

    frames: observation arrays with a leading axis F (only `EGO_FEATURE_KEYS` are read).
    targets (F, 6, 2): the ego's logged future in the ego frame; target_valid (F, 6) bool (None:
    all valid). Loss: L1 over the valid waypoint coordinates. AdamW, cosine schedule over all
    steps from `lr` to 0, shuffled mini-batches. Deterministic given `seed` (the global torch RNG
    is forked, not touched). val: optional (frames, targets, target_valid), scored every epoch.
    history: {"epoch", "lr", "train_loss" (mean L1 per coordinate, m), "val_l2_m" (NaN without val)}.
    """
    config = config or EgoMLPConfig()
    if epochs < 1 or batch_size < 1:
        raise ValueError("epochs and batch_size must be >= 1")
    feats, t, v = _prepare(frames, targets, target_valid, config.plan_steps)
    vdata = _prepare(val[0], val[1], val[2], config.plan_steps) if val is not None else None
    n = len(feats)
    if n == 0:
        raise ValueError("no training frames")
    steps_per_epoch = math.ceil(n / batch_size)
    history: dict[str, list[float]] = {"epoch": [], "lr": [], "train_loss": [], "val_l2_m": []}
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = EgoMLP(config)
        model.fit_normalisation(feats, t, v)
        gen = torch.Generator().manual_seed(seed)
        opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs * steps_per_epoch)
        x_all, t_all, v_all = torch.as_tensor(feats), torch.as_tensor(t), torch.as_tensor(v)
        for epoch in range(epochs):
            model.train()
            perm = torch.randperm(n, generator=gen)
            total, weight = 0.0, 0.0
            epoch_lr = opt.param_groups[0]["lr"]
            for s in range(steps_per_epoch):
                idx = perm[s * batch_size : (s + 1) * batch_size]
                loss = _l1(model(x_all[idx]), t_all[idx], v_all[idx])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
                w = float(v_all[idx].sum())
                total += float(loss.detach()) * w
                weight += w
            history["epoch"].append(epoch)
            history["lr"].append(epoch_lr)
            history["train_loss"].append(total / weight if weight else math.nan)
            history["val_l2_m"].append(evaluate_l2(model, *vdata) if vdata is not None else math.nan)
            log.info("ego-mlp epoch %d lr %.2e train L1 %.4f m val L2 %.4f m", epoch, epoch_lr,
                     history["train_loss"][-1], history["val_l2_m"][-1])
    return model.eval(), history


# ---------------------------------------------------------------------------------- checkpoints
def save_ego_mlp(model: EgoMLP, path: str | Path, extra_metadata: Mapping[str, Any] | None = None) -> None:
    """Write every weight and buffer (normalisation included) and the config to `path`."""
    write_state_dict(model, path, {CONFIG_KEY: model.config.to_json(), FORMAT_KEY: FORMAT}, extra_metadata)


read_ego_mlp_metadata = read_metadata  # the same safetensors header read as SparseAD's


def read_ego_mlp_config(path: str | Path) -> EgoMLPConfig:
    meta = read_ego_mlp_metadata(path)
    if meta.get(FORMAT_KEY) != FORMAT or CONFIG_KEY not in meta:
        raise CheckpointMismatchError(
            f"{path}: not an ego-MLP checkpoint (format {meta.get(FORMAT_KEY)!r}, "
            f"expected {FORMAT!r} with {CONFIG_KEY!r})"
        )
    return EgoMLPConfig.from_json(meta[CONFIG_KEY])


def load_ego_mlp(path: str | Path, expected_config: EgoMLPConfig | None = None) -> EgoMLP:
    """Load a checkpoint (eval mode); with `expected_config`, refuse one whose config differs."""
    found = read_ego_mlp_config(path)
    if expected_config is not None:
        diff = expected_config.diff(found)
        if diff:
            fields_ = ", ".join(f"{k} (expected {a!r}, checkpoint {b!r})" for k, (a, b) in sorted(diff.items()))
            raise CheckpointMismatchError(f"{path}: ego-MLP checkpoint config differs in: {fields_}")
    model = EgoMLP(found)
    state = load_file(str(path))
    own = model.state_dict()
    missing, unexpected = set(own) - set(state), set(state) - set(own)
    if missing or unexpected:
        raise CheckpointMismatchError(f"{path}: missing tensors {sorted(missing)}, unexpected {sorted(unexpected)}")
    wrong = [k for k in state if tuple(state[k].shape) != tuple(own[k].shape)]
    if wrong:
        raise CheckpointMismatchError(f"{path}: tensor shapes differ for {wrong}")
    model.load_state_dict(state, strict=True)
    return model.eval()


# ---------------------------------------------------------------------------------- policy
class EgoMLPPolicy:
    """The harness Policy (`envs.policy.Policy`): ego status + command -> 6 waypoints. Stateless."""

    name = "ego-mlp"
    privileged = False

    def __init__(self, model: EgoMLP, device: torch.device | str = "cpu", num_threads: int | None = None):
        if (model.config.plan_steps, model.config.plan_dt_s) != (PLAN_STEPS, PLAN_DT_S):
            raise ValueError(
                f"config plans {model.config.plan_steps} steps at {model.config.plan_dt_s} s; "
                f"the harness needs {PLAN_STEPS} at {PLAN_DT_S} s"
            )
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.num_threads = num_threads

    @classmethod
    def from_checkpoint(cls, path: str | Path, expected_config: EgoMLPConfig | None = None, **kwargs) -> "EgoMLPPolicy":
        return cls(load_ego_mlp(path, expected_config), **kwargs)

    @classmethod
    def untrained(cls, config: EgoMLPConfig | None = None, seed: int = 0, **kwargs) -> "EgoMLPPolicy":
        """A randomly initialised model, built deterministically from `seed` (global RNG untouched)."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            model = EgoMLP(config)
        return cls(model, **kwargs)

    def save(self, path: str | Path, extra_metadata: Mapping[str, Any] | None = None) -> None:
        save_ego_mlp(self.model, path, extra_metadata)

    def reset(self, seed: int | None) -> None:
        """No state to clear and nothing random at inference (dropout is off in eval mode)."""

    def act(self, observation: dict[str, np.ndarray]) -> PlannedTrajectory:
        if self.num_threads is not None:
            torch.set_num_threads(self.num_threads)
        feats = torch.as_tensor(ego_features(observation), device=self.device)
        with torch.inference_mode():
            plan = self.model(feats)[0].double().cpu().numpy()
        return self._planned(plan)

    def spawn(self) -> "EgoMLPPolicy":
        """A policy for another episode in lockstep: itself (it keeps no state between frames)."""
        return self

    def act_batch(self, observations, peers) -> list[PlannedTrajectory]:
        """`act` for every observation in one forward pass (peers: one per observation, unused: stateless); the
        same plans up to float32 rounding (a GEMM of 1 row rounds otherwise than one of many)."""
        if len(observations) != len(peers) or not observations:
            raise ValueError(f"act_batch needs one peer per observation, got {len(observations)} and {len(peers)}")
        if self.num_threads is not None:
            torch.set_num_threads(self.num_threads)
        feats = torch.as_tensor(ego_features(list(observations)), device=self.device)
        with torch.inference_mode():
            plans = self.model(feats).double().cpu().numpy()
        return [self._planned(plan) for plan in plans]

    @staticmethod
    def _planned(plan: np.ndarray) -> PlannedTrajectory:
        if not np.isfinite(plan).all():  # never hand the harness a NaN
            plan = np.zeros((PLAN_STEPS, 2))
        plan = np.clip(plan, -WAYPOINT_LIMIT_M, WAYPOINT_LIMIT_M)
        return PlannedTrajectory(waypoints_xy_m=plan)
