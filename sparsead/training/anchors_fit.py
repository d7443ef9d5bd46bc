"""K-means motion and planning anchors from the training split (stored in the model's buffers).

Agent anchors: future trajectories of observed agents in each agent's own frame (origin its box
centre, x along its heading), over every agent with a fully valid 12-step future. The model keeps
one set for all classes because both simulators here produce vehicles only; the fit says which
classes it saw. Planning anchors: the plan targets (ego frame), one K-means per command.
"""

from __future__ import annotations

import numpy as np
import torch

from sparsead.anchors import kmeans_trajectories
from sparsead.training.data import FrameTable

MAX_FIT_SAMPLES = 20000  # K-means cost grows with N; a seeded subsample is plenty for 6 centres


def _subsample(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return x if len(x) <= MAX_FIT_SAMPLES else x[rng.choice(len(x), MAX_FIT_SAMPLES, replace=False)]


def agent_frame_futures(table: FrameTable) -> tuple[np.ndarray, np.ndarray]:
    """(N, T, 2) futures of fully observed agents in their own frame, and their classes (N,)."""
    agents = table.obs["agents"]  # (F, A, 8)
    fut = table.labels["agent_futures_xy_m"]  # (F, A, T, 2)
    ok = (table.obs["agents_mask"] > 0.5) & table.labels["agent_futures_valid"].all(-1)
    a, f = agents[ok], fut[ok]
    rel = f - a[:, None, 0:2]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    local = np.stack([c[:, None] * rel[..., 0] + s[:, None] * rel[..., 1],
                      -s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]], -1)
    return local, a[:, 7].round().astype(np.int64)


def fit_anchors(table: FrameTable, agent_modes: int, plan_modes: int, seed: int) -> dict:
    """{'agent_anchors': (K, T, 2), 'plan_anchors': (3, Kp, P, 2), 'classes_seen': {...}, 'counts': ...}."""
    rng = np.random.default_rng(seed)
    local, classes = agent_frame_futures(table)
    agent = kmeans_trajectories(torch.from_numpy(_subsample(local, rng)), agent_modes, seed=seed)
    target = table.labels["plan_target_xy_m"]
    valid = table.labels["plan_target_valid"].all(-1)
    command = table.obs["command"].argmax(-1)
    plans, counts = [], {}
    for cmd in range(3):
        sel = target[valid & (command == cmd)]
        counts[cmd] = int(len(sel))
        if len(sel) < plan_modes:  # a command the data never asks for keeps mirrored straight modes
            sel = target[valid]
            if cmd != 1 and len(sel):
                sel = sel.copy()
                sel[..., 1] += (2.0 if cmd == 0 else -2.0) * np.linspace(0, 1, sel.shape[1])
        plans.append(kmeans_trajectories(torch.from_numpy(_subsample(sel, rng)), plan_modes, seed=seed + cmd + 1))
    return {
        "agent_anchors": agent,
        "plan_anchors": torch.stack(plans),
        "classes_seen": {int(k): int(v) for k, v in zip(*np.unique(classes, return_counts=True))},
        "plan_frames_per_command": counts,
    }
