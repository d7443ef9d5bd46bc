import dataclasses

import pytest

from sparsead.config import CONFIGS, SparseADConfig, get_config


def test_named_configs():
    assert set(CONFIGS) == {"tiny", "small", "base"}
    base = get_config("base")
    assert base.embed_dim == 256
    # the paper's 644 detection queries: token proposals + learnable
    assert base.det_token_proposals + base.det_num_queries == 644 and base.det_memory_topk == 256
    assert base.memory_frames == 5 and base.max_missed_frames == 8
    assert base.motion_modes == 6
    assert get_config("small").name == "small"
    with pytest.raises(KeyError):
        get_config("huge")


def test_round_trip_and_diff():
    for cfg in CONFIGS.values():
        assert SparseADConfig.from_dict(cfg.to_dict()) == cfg
        assert SparseADConfig.from_json(cfg.to_json()) == cfg
    a = get_config("tiny")
    b = dataclasses.replace(a, embed_dim=64, motion_layers=3)
    assert set(a.diff(b)) == {"embed_dim", "motion_layers"}
    with pytest.raises(ValueError, match="unknown"):
        SparseADConfig.from_dict({**a.to_dict(), "nonsense": 1})


def test_frozen_and_validated():
    cfg = get_config("tiny")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.embed_dim = 8  # type: ignore[misc]
    with pytest.raises(ValueError):
        dataclasses.replace(cfg, map_queries_per_class=(1, 2))
