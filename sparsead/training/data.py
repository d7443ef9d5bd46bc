"""Training frames in memory, served as shuffled short clips.

A training step takes B clips, each from a random place in a random episode: `burn_in` frames run
without gradient to fill the memory bank (scene memory, tracks), then `train_frames` consecutive
frames are trained, the memory carried between them and detached. Consecutive steps so see unrelated
scenes (no correlated gradients from streaming the same episodes), while every trained frame sees a
memory built as at inference. A clip near an episode's start has fewer burn-in frames: its memory
starts empty at the episode's first frame, as at inference. Episodes are concatenated into one
array per key so a batch is a single fancy index.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sparsead.config import SparseADConfig
from envs.shards import EpisodeData

LABEL_KEYS = ("plan_target_xy_m", "plan_target_valid", "agent_futures_xy_m", "agent_futures_valid",
              "ego_future_xy_m", "ego_future_valid")
EAR_CHUNK_FRAMES = 2048  # EAR labels are computed this many frames at a time (bounded memory)
# A drive-off frame: the ego stands (its latest past speed below this) and its label's last waypoint
# lies farther than this from where it stands (it starts within the plan's horizon).
STANDING_SPEED_MPS = 0.3
DRIVE_OFF_M = 2.0


@dataclass(frozen=True, eq=False)
class FrameTable:
    """All frames of a set of episodes; episode e holds rows starts[e] .. starts[e] + lengths[e] - 1."""

    obs: dict[str, np.ndarray]  # key -> (N, ...) float32
    labels: dict[str, np.ndarray]  # LABEL_KEYS (and "ear" once `add_ear_labels` ran) -> (N, ...)
    starts: np.ndarray  # (E,) int64
    lengths: np.ndarray  # (E,) int64
    episode_keys: tuple[str, ...]
    # rows (B,) and their observations -> (B, C, S, S) uint8 `bev_raster`, for a model that reads it
    # (`sparsead.training.rasters.FrameRasterizer`); None: batches hold no raster
    rasterize: Callable[[np.ndarray, dict[str, np.ndarray]], np.ndarray] | None = None

    @staticmethod
    def from_episodes(episodes: list[EpisodeData]) -> "FrameTable":
        if not episodes:
            raise ValueError("no episodes to train on: the dataset split is empty")
        lengths = np.array([e.frames for e in episodes], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        obs = {k: np.concatenate([e.obs[k] for e in episodes]).astype(np.float32) for k in episodes[0].obs}
        labels = {k: np.concatenate([e.labels[k] for e in episodes]) for k in LABEL_KEYS}
        return FrameTable(obs, labels, starts, lengths, tuple(e.meta.key for e in episodes))

    @property
    def num_frames(self) -> int:
        return int(self.lengths.sum())

    @property
    def episode_of_row(self) -> np.ndarray:
        """(N,) the episode of every row."""
        return np.repeat(np.arange(len(self.lengths)), self.lengths)

    def batch(self, rows: np.ndarray) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        taken = {k: v[rows] for k, v in self.obs.items()}
        obs = {k: torch.from_numpy(v) for k, v in taken.items()}
        if self.rasterize is not None:
            obs["bev_raster"] = torch.from_numpy(self.rasterize(rows, taken))
        labels = {k: torch.from_numpy(np.ascontiguousarray(v[rows])) for k, v in self.labels.items()}
        return obs, labels


def add_ear_labels(table: FrameTable, config: SparseADConfig) -> None:
    """Compute every frame's ego-agent relationship labels once (they depend on the logged futures
    only): `table.labels["ear"]` (N, A, 2) int64."""
    from sparsead.targets import ear_targets

    out = []
    for lo in range(0, table.num_frames, EAR_CHUNK_FRAMES):
        rows = np.arange(lo, min(lo + EAR_CHUNK_FRAMES, table.num_frames))
        obs, labels = table.batch(rows)
        agent_valid = labels["agent_futures_valid"] & (obs["agents_mask"] > 0.5)[..., None]
        out.append(ear_targets(labels["plan_target_xy_m"], labels["agent_futures_xy_m"], agent_valid,
                               labels["plan_target_valid"], config).numpy())
    table.labels["ear"] = np.concatenate(out)


def drive_off_frames(table: FrameTable) -> np.ndarray:
    """(N,) bool: frames where the ego stood at the latest past frame the planner sees (0.5 s ago) and its
    label drives off (`STANDING_SPEED_MPS`, `DRIVE_OFF_M`).

    Behaviour cloning's inertia problem (Codevilla et al. 2019): in expert data a standing ego nearly
    always goes on standing (on the SUMO families of the merging-label dataset 8 % of the standing
    expert frames drive off), so a planner that reads its own standstill learns to stay put."""
    history, mask = table.obs["ego_history"], table.obs["ego_history_mask"]  # (N, H, 4), (N, H)
    latest_speed = history[:, -1, 3]
    standing = (mask[:, -1] > 0.5) & (np.abs(latest_speed) < STANDING_SPEED_MPS)
    last = table.labels["plan_target_xy_m"][:, -1]  # (N, 2) the 3 s waypoint, ego frame
    valid = table.labels["plan_target_valid"][:, -1]
    return standing & valid & (np.hypot(last[:, 0], last[:, 1]) > DRIVE_OFF_M)


@dataclass(frozen=True)
class Clips:
    """One step's clips: rows (B, F) of the table, F = burn-in + trained frames; `fresh` (B, F): the frame
    starts its episode (memory cleared before it); `active` (B, F): the frame belongs to the clip (a clip
    near its episode's start has fewer burn-in frames; inactive steps are run and forgotten);
    `drop_ego_past` (B, F): that frame's ego query sees no past (`SparseAD.forward`), all False without
    the dropout."""

    rows: np.ndarray
    fresh: np.ndarray
    active: np.ndarray
    drop_ego_past: np.ndarray


class ClipSampler:
    """Seeded clips of `burn_in` + `train_frames` frames; the trained frames are drawn uniformly over all
    frames that have `train_frames - 1` more frames after them in their episode.

    A `memoryless_fraction` of the clips (drawn per clip) skip their burn-in: the memory starts empty
    at their first trained frame, wherever it lies in the episode, while the observation keeps its full
    ego and agent past. That is an episode's first frame at inference when the env gives the ego a past
    (`ObservationConfig.ego_history_at_start="steady"`), which clips otherwise show only at episode
    starts (a few per cent of them): the planner learns to read its motion from the ego's past alone.

    Clips with a drive-off frame among their trained frames (`drive_off_frames`) are drawn
    `drive_off_weight` times as often as the others.

    Each trained frame's ego query loses its past (poses and motion memory) with probability
    `ego_past_dropout`: ChauffeurNet's past motion dropout (Bansal et al. 2018, their 50 %), against
    behaviour cloning's inertia (a standing past predicts standing). Drawn from a stream of its own, so
    the clips drawn are those of a run without it."""

    def __init__(self, table: FrameTable, batch: int, burn_in: int, train_frames: int, seed: int,
                 memoryless_fraction: float = 0.0, drive_off_weight: float = 1.0, ego_past_dropout: float = 0.0):
        if burn_in < 0 or train_frames < 1:
            raise ValueError("need burn_in >= 0 and train_frames >= 1")
        if not 0.0 <= memoryless_fraction <= 1.0:
            raise ValueError(f"memoryless_fraction must lie in [0, 1], got {memoryless_fraction}")
        if not (np.isfinite(drive_off_weight) and drive_off_weight > 0.0):
            raise ValueError(f"drive_off_weight must be a positive number, got {drive_off_weight}")
        if not 0.0 <= ego_past_dropout <= 1.0:
            raise ValueError(f"ego_past_dropout must lie in [0, 1], got {ego_past_dropout}")
        self.table, self.batch, self.burn_in, self.train_frames = table, batch, burn_in, train_frames
        self.memoryless_fraction, self.ego_past_dropout = memoryless_fraction, ego_past_dropout
        self._rng = np.random.default_rng(seed)
        self._dropout_rng = np.random.default_rng([seed, 1])
        episode = table.episode_of_row
        self._episode_start = table.starts[episode]
        last_row = table.starts[episode] + table.lengths[episode] - 1
        self._first_trained = np.flatnonzero(np.arange(table.num_frames) + train_frames - 1 <= last_row)
        if not len(self._first_trained):
            raise ValueError(f"no episode has {train_frames} frames to train on")
        self._p = None  # uniform: a run without the weight keeps its random stream
        self.drive_off_clip_share = 0.0  # expected share of drawn clips that hold a drive-off frame, if weighted
        if drive_off_weight != 1.0:
            trained = self._first_trained[:, None] + np.arange(train_frames)[None]  # (C, F) rows
            holds = drive_off_frames(table)[trained].any(axis=1)  # (C,)
            w = np.where(holds, drive_off_weight, 1.0)
            self._p = w / w.sum()
            self.drive_off_clip_share = float(self._p[holds].sum())

    def sample(self) -> Clips:
        first = self._rng.choice(self._first_trained, self.batch, p=self._p)  # (B,) first trained row
        offsets = np.arange(-self.burn_in, self.train_frames)  # (F,)
        rows = first[:, None] + offsets[None]
        start = self._episode_start[first][:, None]
        if self.memoryless_fraction > 0.0:  # drawn only then: a run without it keeps its random stream
            memoryless = self._rng.random(self.batch) < self.memoryless_fraction  # (B,)
            start = np.where(memoryless[:, None], first[:, None], start)
        active = rows >= start
        rows = np.maximum(rows, start)  # inactive burn-in steps repeat the clip's first active frame
        fresh = rows == start
        # Clear only before the clip's first active frame (later duplicates of an inactive start are not it).
        first_active = np.argmax(active, axis=1)
        fresh &= np.arange(len(offsets))[None] == first_active[:, None]
        drop = np.zeros(rows.shape, dtype=bool)
        if self.ego_past_dropout > 0.0:
            drop[:, self.burn_in:] = self._dropout_rng.random((self.batch, self.train_frames)) < self.ego_past_dropout
        return Clips(rows, fresh, active, drop)
