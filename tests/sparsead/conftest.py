"""Shared fixtures for the SparseAD model tests (tiny config, one thread)."""

from __future__ import annotations


import numpy as np
import pytest
import torch

from sparsead.config import get_config
from sparsead.model import SparseAD



@pytest.fixture(autouse=True)
def _one_thread():
    """The CI machine has 2 cores shared with others: the model tests use one, then restore."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def build_model(name: str = "tiny", seed: int = 0, **overrides) -> SparseAD:
    cfg = get_config(name, **overrides)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = SparseAD(cfg)
    return model.eval()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture
def tiny_model() -> SparseAD:
    return build_model("tiny")


@pytest.fixture
def tiny_model_all_matched() -> SparseAD:
    """Tiny model whose association accepts any instance (every real agent gets one) and whose
    memory starts tracks from any detection (so the instance memory is exercised untrained)."""
    return build_model(
        "tiny", association_gate_m=1e4, association_min_score=0.0, track_birth_score=0.0, track_keep_score=0.0
    )
