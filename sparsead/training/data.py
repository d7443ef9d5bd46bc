"""Training frames in memory, served as parallel episode streams.

Each of the B streams walks through one episode frame by frame, so the memory bank sees
consecutive frames as at inference time; a stream that reaches its episode's end takes the next
episode of a seeded shuffle (its memory is cleared there). One training step = one frame of every
stream. Episodes are concatenated into one array per key so a batch is a single fancy index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sparsead.dataset import EpisodeData

LABEL_KEYS = ("plan_target_xy_m", "plan_target_valid", "agent_futures_xy_m", "agent_futures_valid",
              "ego_future_xy_m", "ego_future_valid")


@dataclass(frozen=True, eq=False)
class FrameTable:
    """All frames of a set of episodes; episode e holds rows starts[e] .. starts[e] + lengths[e] - 1."""

    obs: dict[str, np.ndarray]  # key -> (N, ...) float32
    labels: dict[str, np.ndarray]  # LABEL_KEYS -> (N, ...)
    starts: np.ndarray  # (E,) int64
    lengths: np.ndarray  # (E,) int64
    episode_keys: tuple[str, ...]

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

    def batch(self, rows: np.ndarray) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        obs = {k: torch.from_numpy(v[rows]) for k, v in self.obs.items()}
        labels = {k: torch.from_numpy(np.ascontiguousarray(v[rows])) for k, v in self.labels.items()}
        return obs, labels


class EpisodeStreams:
    """B streams over the episodes of a `FrameTable`, in a seeded order, epoch after epoch."""

    def __init__(self, table: FrameTable, streams: int, seed: int):
        self.table = table
        self.streams = streams
        self._rng = np.random.default_rng(seed)
        self._queue: list[int] = []
        self.epochs_started = 0
        self._episode = np.array([self._next_episode() for _ in range(streams)], dtype=np.int64)
        self._frame = np.zeros(streams, dtype=np.int64)

    def _next_episode(self) -> int:
        if not self._queue:
            self._queue = self._rng.permutation(len(self.table.lengths)).tolist()
            self.epochs_started += 1
        return self._queue.pop()

    def next_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows of this step's frames (B,) and which streams started a new episode (B,) bool."""
        rows = self.table.starts[self._episode] + self._frame
        fresh = self._frame == 0
        self._frame += 1
        for s in np.flatnonzero(self._frame >= self.table.lengths[self._episode]):
            self._episode[s] = self._next_episode()
            self._frame[s] = 0
        return rows, fresh
