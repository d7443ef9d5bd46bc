"""Token source (noise, range, reproducibility) and the geometry helpers."""

import math

import numpy as np
import torch

from sparsead.anchors import default_agent_anchors, default_plan_anchors, kmeans_trajectories
from sparsead.batch import stack_observations
from sparsead.config import get_config
from sparsead.geometry import piecewise_bezier_basis, resample_polyline, transform_points
from sparsead.tokens import GroundTruthTokenSource, SensorTokens, TokenNoise, TokenSource
from tests.sparsead.synth import random_observation


def _source(**overrides) -> GroundTruthTokenSource:
    torch.manual_seed(0)
    return GroundTruthTokenSource(get_config("tiny", **overrides))


def test_token_source_protocol_shapes_and_range(rng):
    src = _source().eval()
    assert isinstance(src, TokenSource)
    obs = random_observation(rng, n_agents=4, n_map=3)
    obs["agents"][3, 0] = 80.0  # beyond the 51.2 m range: dropped
    t = src(stack_observations([obs]))
    assert isinstance(t, SensorTokens)
    cfg = src.config
    kept_points = len(range(0, obs["map_points"].shape[1], cfg.map_point_stride))
    in_range = (np.abs(obs["map_points"][:3, ::cfg.map_point_stride]) <= cfg.token_range_m).all(-1).sum()
    # compacted: the real tokens only (a batch of one has no padding), agents first in their order
    n = 3 + int(in_range)
    assert kept_points > 0 and t.tokens.shape == (1, n, cfg.embed_dim) and t.pos_embed.shape == t.tokens.shape
    assert t.padding_mask.shape == (1, n) and not t.padding_mask.any()
    torch.testing.assert_close(t.positions[0, :3], torch.as_tensor(obs["agents"][:3, :2]))


def test_noise_is_seeded_and_off_in_eval(rng):
    obs = stack_observations([random_observation(rng)])
    src = _source(noise_false_positive_prob=0.5)
    clean = src.eval()(obs).tokens
    src.train()
    src.reseed(3)
    a = src(obs)
    src.reseed(3)
    b = src(obs)
    src.reseed(4)
    c = src(obs)
    assert torch.equal(a.tokens, b.tokens) and torch.equal(a.padding_mask, b.padding_mask)
    assert not torch.equal(a.tokens, c.tokens)
    assert not torch.equal(a.tokens, clean)
    src.eval()
    assert torch.equal(src(obs).tokens, clean)
    on_in_eval = _source(noise_in_eval=True).eval()
    assert not torch.equal(on_in_eval(obs).tokens, clean)


def test_noise_set_through_the_api_is_the_configs_noise(rng):
    import dataclasses

    import pytest

    obs = stack_observations([random_observation(rng)])
    by_config = _source(noise_in_eval=True, noise_position_std_m=1.0, noise_agent_drop_prob=0.25).eval()
    by_api = _source().eval()
    assert by_api.noise == TokenNoise.from_config(get_config("tiny")) and not by_api.noise.in_eval
    clean = by_api(obs).tokens
    by_api.set_noise(dataclasses.replace(by_api.noise, in_eval=True, position_std_m=1.0, agent_drop_prob=0.25))
    assert by_api.noise == by_config.noise
    by_config.reseed(5)
    by_api.reseed(5)
    a, b = by_config(obs), by_api(obs)
    assert torch.equal(a.tokens, b.tokens) and torch.equal(a.padding_mask, b.padding_mask)  # the same draws
    assert not torch.equal(b.tokens, clean)
    with pytest.raises(TypeError, match="TokenNoise"):
        by_api.set_noise({"in_eval": True})
    with pytest.raises(ValueError, match="agent_drop_prob"):
        TokenNoise(agent_drop_prob=1.5)
    with pytest.raises(ValueError, match="position_std_m"):
        TokenNoise(position_std_m=-0.1)


def test_the_degraded_policy_sets_its_noise_through_the_api():
    from eval.policies import DEGRADED_TOKEN_NOISE, make_policy

    source = make_policy("sparsead-degraded").model.token_source
    clean = make_policy("sparsead").model.token_source
    assert source.config == clean.config  # the checkpoint's config is left as it is
    assert source.noise.in_eval and not clean.noise.in_eval
    for name, value in DEGRADED_TOKEN_NOISE.items():
        assert getattr(source.noise, name) == value
    assert source.noise.size_rel_std == clean.noise.size_rel_std  # the rest as the checkpoint has it


def test_resample_polyline_uniform():
    line = torch.tensor([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0]])
    out = resample_polyline(line[None], None, 11)[0]
    torch.testing.assert_close(out[:, 0], torch.linspace(0, 10, 11))
    # an invalid point in the middle is skipped
    bent = torch.tensor([[0.0, 0.0], [50.0, 50.0], [10.0, 0.0]])
    out = resample_polyline(bent[None], torch.tensor([[True, False, True]]), 3)[0]
    torch.testing.assert_close(out, torch.tensor([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]]))


def test_piecewise_bezier_basis():
    basis = piecewise_bezier_basis(pieces=3, degree=2, num_samples=9, max_ctrl=22)
    torch.testing.assert_close(basis.sum(1), torch.ones(9))
    assert basis[0, 0] == 1.0 and basis[-1, 6] == 1.0  # curve starts / ends at its end points
    assert (basis[:, 7:] == 0).all()
    ctrl = torch.stack([torch.arange(22.0), torch.zeros(22)], -1)  # collinear control points
    pts = basis @ ctrl
    torch.testing.assert_close(pts[:, 0], torch.linspace(0, 6, 9))  # uniform in u on a line


def test_transform_points_rotation():
    p = torch.tensor([[[1.0, 0.0]]])
    out = transform_points(p, torch.tensor([[2.0, 3.0, math.pi / 2]]))
    torch.testing.assert_close(out, torch.tensor([[[2.0, 4.0]]]))


def test_anchors():
    a = default_agent_anchors(6, 12, 0.5)
    assert a.shape == (6, 12, 2) and torch.isfinite(a).all()
    assert (a[0] == 0).all() and a[4, -1, 1] > 0 > a[5, -1, 1]  # parked, left and right curves
    p = default_plan_anchors(6, 6, 0.5)
    assert p.shape == (3, 6, 6, 2)
    assert (p[0, :, -1, 1] >= 0).all() and (p[2, :, -1, 1] <= 0).all()  # LEFT turns left, RIGHT right
    trajs = torch.cat([a + 0.01 * torch.randn(6, 12, 2) for _ in range(10)])
    c1, c2 = kmeans_trajectories(trajs, 6, seed=1), kmeans_trajectories(trajs, 6, seed=1)
    assert torch.equal(c1, c2) and c1.shape == (6, 12, 2)
    d = torch.cdist(c1.flatten(1), a.flatten(1)).min(0).values
    assert (d < 1.0).all()  # recovers the six clusters


def test_map_curves_are_exactly_determined_by_their_sampled_points():
    """Each class's piecewise Bezier has as many control points as the points it is supervised on, so the
    least-squares refinement moves the curve exactly through the refined points and it cannot wiggle."""
    from sparsead.model import SparseAD

    for name in ("small", "base"):
        cfg = get_config(name)
        mp = SparseAD(cfg).map_perception
        for cls, (pieces, degree) in enumerate(zip(cfg.bezier_pieces_per_class, cfg.bezier_degree_per_class)):
            n_ctrl = pieces * degree + 1
            assert n_ctrl <= cfg.map_sample_points
            basis = mp.bezier_basis[cls][:, :n_ctrl]
            moved = torch.randn(cfg.map_sample_points, 2)  # offsets of the sampled points
            ctrl = torch.einsum("ks,sd->kd", mp.basis_pinv[cls], moved)
            if n_ctrl == cfg.map_sample_points:  # square: the points move exactly as asked
                torch.testing.assert_close(basis @ ctrl[:n_ctrl], moved, atol=1e-4, rtol=1e-4)
            assert torch.all(ctrl[n_ctrl:] == 0)  # unused control points stay unused


def test_apply_basis_is_each_rows_weighted_sum_of_its_own_points():
    from sparsead.perception import apply_basis

    # hand case: two rows, the first halfway between its two points, the second at its second point
    basis = torch.tensor([[[[0.5, 0.5]], [[0.0, 1.0]]]])  # (B=1, N=2, S=1, K=2)
    points = torch.tensor([[[[0.0, 0.0], [2.0, 4.0]], [[1.0, 1.0], [-3.0, 5.0]]]])  # (1, 2, K=2, 2)
    torch.testing.assert_close(apply_basis(basis, points), torch.tensor([[[[1.0, 2.0]], [[-3.0, 5.0]]]]))
    g = torch.Generator().manual_seed(0)
    basis, points = torch.rand(3, 5, 10, 7, generator=g), torch.randn(3, 5, 7, 2, generator=g)
    torch.testing.assert_close(apply_basis(basis, points), basis @ points)  # the batched matmul it replaces


def test_the_config_picks_the_token_source_and_the_model_reads_its_keys_and_its_own():
    import pytest

    from sparsead.batch import MODEL_INPUT_KEYS, MODEL_OWN_KEYS
    from sparsead.config import TOKEN_SOURCE_NAMES
    from sparsead.model import SparseAD
    from sparsead.tokens import token_source_classes

    assert set(TOKEN_SOURCE_NAMES) == set(token_source_classes())
    cfg = get_config("tiny")
    assert cfg.token_source == "ground_truth"
    model = SparseAD(cfg)
    assert isinstance(model.token_source, GroundTruthTokenSource)
    assert set(model.observation_keys) == set(GroundTruthTokenSource.observation_keys) | set(MODEL_OWN_KEYS)
    assert set(model.observation_keys) == set(MODEL_INPUT_KEYS) and "ego_status" not in model.observation_keys
    with pytest.raises(ValueError, match="token_source"):
        get_config("tiny", token_source="lidar")
    # the checkpoint's config names it; one from before the field existed reads as the ground-truth source
    from sparsead.config import SparseADConfig

    legacy = {k: v for k, v in cfg.to_dict().items() if k != "token_source"}
    assert SparseADConfig.from_dict(legacy).token_source == "ground_truth"
    assert SparseADConfig.from_json(cfg.to_json()).token_source == "ground_truth"
