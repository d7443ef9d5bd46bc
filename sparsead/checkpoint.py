"""Checkpoints: one safetensors file with every weight and buffer (anchors included) and the JSON
config in its metadata (key `sparsead_config`)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from sparsead.config import SparseADConfig

CONFIG_KEY = "sparsead_config"
FORMAT_KEY = "format"
FORMAT = "sparsead-safetensors/1"


class CheckpointMismatchError(ValueError):
    """A checkpoint does not fit the model it is loaded into."""


def write_state_dict(model: nn.Module, path: str | Path, reserved: dict[str, str],
                     extra_metadata: dict | None = None) -> None:
    """Write `model.state_dict()` to a safetensors file with `reserved` metadata (config, format)
    plus `extra_metadata` (non-strings as JSON), which may not override a reserved key."""
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    metadata = {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in (extra_metadata or {}).items()}
    if set(metadata) & set(reserved):
        raise ValueError(f"extra_metadata may not use the reserved keys {', '.join(repr(k) for k in reserved)}")
    metadata.update(reserved)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata=metadata)


def save_checkpoint(model: nn.Module, path: str | Path, extra_metadata: dict[str, str] | None = None) -> None:
    """Write `model.state_dict()` (weights and persistent buffers) and its config to `path`."""
    config: SparseADConfig = model.config  # type: ignore[assignment]
    write_state_dict(model, path, {CONFIG_KEY: config.to_json(), FORMAT_KEY: FORMAT}, extra_metadata)


def read_metadata(path: str | Path) -> dict[str, str]:
    with safe_open(str(path), framework="pt") as f:
        return dict(f.metadata() or {})


def read_config(path: str | Path) -> SparseADConfig:
    meta = read_metadata(path)
    if CONFIG_KEY not in meta:
        raise CheckpointMismatchError(f"{path}: no {CONFIG_KEY!r} in the safetensors metadata; not a SparseAD checkpoint")
    return SparseADConfig.from_json(meta[CONFIG_KEY])


def check_config(expected: SparseADConfig, found: SparseADConfig, source: str | Path,
                 ignore: frozenset[str] = frozenset()) -> None:
    """Raise `CheckpointMismatchError` naming every differing field not in `ignore`."""
    diff = {k: v for k, v in expected.diff(found).items() if k not in ignore}
    if diff:
        fields = ", ".join(f"{k} (model {a!r}, checkpoint {b!r})" for k, (a, b) in sorted(diff.items()))
        raise CheckpointMismatchError(f"{source}: checkpoint config differs from the model's in: {fields}")


def tensors_added_by(model: nn.Module, added) -> set[str]:
    """Names of the tensors `model` has only because the config fields `added` are switched on (the
    model built with those fields at their defaults lacks them)."""
    base = dataclasses.replace(model.config, **{k: SparseADConfig.__dataclass_fields__[k].default for k in added})
    return set(model.state_dict()) - set(type(model)(base).state_dict())


def load_into(model: nn.Module, path: str | Path, added: frozenset[str] = frozenset()) -> dict[str, str]:
    """Load a checkpoint into an existing model after checking the configs; returns the metadata.

    `added`: config fields (`sparsead.config.additive_fields`) the model switches on beyond the
    checkpoint's; the tensors they add keep their (zero) initialisation, and no other may be missing."""
    check_config(model.config, read_config(path), path, ignore=added)  # type: ignore[arg-type]
    state = load_file(str(path))
    missing, unexpected = set(model.state_dict()) - set(state), set(state) - set(model.state_dict())
    if added:
        missing -= tensors_added_by(model, added)
        state = {**model.state_dict(), **state}
    if missing or unexpected:
        raise CheckpointMismatchError(f"{path}: missing tensors {sorted(missing)[:10]}, unexpected {sorted(unexpected)[:10]}")
    own = model.state_dict()
    wrong = [k for k in state if tuple(state[k].shape) != tuple(own[k].shape)]
    if wrong:
        raise CheckpointMismatchError(f"{path}: tensor shapes differ for {wrong[:10]}")
    with torch.no_grad():
        model.load_state_dict(state, strict=True)
    return read_metadata(path)
