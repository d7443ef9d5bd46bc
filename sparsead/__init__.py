"""SparseAD (sparse query-centric end-to-end driving) in PyTorch, and its harness policy.

Modules, one job each:
- `config`: `SparseADConfig` and the named sizes `tiny`, `small` (default), `base`.
- `batch`: observation dicts -> tensors; the keys the model may read (never `ego_status`).
- `tokens`: the `TokenSource` protocol and the ground-truth token source (noise, drop-out, range).
- `perception`: the temporal decoder (obstacles; map), detection & tracking and Bezier map heads.
- `memory`: the end-to-end multi-task memory bank (scene FIFO, instances, ego), ego-frame moves.
- `anchors`: default trajectory anchors and K-means fitting.
- `motion_planner`: joint agent + ego motion prediction and the planning optimizer.
- `association`: observed agents <-> decoded instances for per-agent outputs.
- `losses`, `targets`: every loss, EAR labels (Algorithm 1), `SparseADLoss`, training targets.
- `model`: `SparseAD` and `SparseADOutput`.
- `checkpoint`, `policy`: safetensors checkpoints and `SparseADPolicy` (Policy protocol).

The names below are imported lazily so that `import sparsead.config` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "SparseADConfig": "sparsead.config",
    "get_config": "sparsead.config",
    "SparseAD": "sparsead.model",
    "SparseADOutput": "sparsead.model",
    "SparseADLoss": "sparsead.losses",
    "SparseADTargets": "sparsead.targets",
    "targets_from_observation": "sparsead.targets",
    "SparseADPolicy": "sparsead.policy",
    "save_checkpoint": "sparsead.checkpoint",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'sparsead' has no attribute {name!r}")
