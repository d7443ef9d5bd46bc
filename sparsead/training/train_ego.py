"""Training the ego-status MLP baseline on the same dataset shards and splits as SparseAD."""

from __future__ import annotations

import json
import time
from pathlib import Path

from envs.provenance import git_commit
from envs.shards import load_episodes, read_manifest
from sparsead.ego_mlp import EgoMLPConfig, save_ego_mlp, train_ego_mlp
from sparsead.training.data import FrameTable


def train_ego_mlp_on_dataset(data_root: str, checkpoint: str | Path, sources=("expert", "dart"), epochs: int = 60,
                             seed: int = 0, config: EgoMLPConfig | None = None) -> dict:
    """Train on the train split (plan targets, as SparseAD), validate on the val split's logged futures."""
    start = time.perf_counter()
    manifest = read_manifest(data_root)
    train = FrameTable.from_episodes(load_episodes(data_root, ["train"], sources))
    val = FrameTable.from_episodes(load_episodes(data_root, ["val"], ("expert",)))
    model, history = train_ego_mlp(
        train.obs, train.labels["plan_target_xy_m"], train.labels["plan_target_valid"], config, epochs=epochs,
        seed=seed, val=(val.obs, val.labels["ego_future_xy_m"], val.labels["ego_future_valid"]),
    )
    record = {"data_root": data_root, "sources": list(sources), "epochs": epochs, "seed": seed,
              "train_frames": train.num_frames, "frames_by_split": manifest["frames_by_split"],
              "final_val_l2_m": history["val_l2_m"][-1], "wall_time_s": time.perf_counter() - start,
              "code_commit": git_commit()}
    save_ego_mlp(model, checkpoint, {"training": json.dumps(record)})
    return {**record, "history": history}
