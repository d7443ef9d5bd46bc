"""SparseAD from rendered views (`sparsead.raster_tokens`, `token_source = "raster"`): the cells sit where the
raster's pixels say, the decoders sample the feature map around their references (bilinearly, exactly at a
cell centre), a raster model plans from a real env's `bev_raster`, its checkpoint round-trips into a raster
model, the harness gives it the raster, and a tiny one overfits a few rendered frames."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs.render import RASTER_CHANNELS, BevRenderer, RasterConfig, pixel_centres_ego_m
from sparsead.batch import stack_observations
from sparsead.layers import DeformableSampling
from sparsead.raster_tokens import RasterTokenSource, cell_centres_m
from tests.sparsead.conftest import build_model


def test_cell_centres_are_the_rasters_pixel_centres():
    config = RasterConfig()
    rows_x, cols_y = pixel_centres_ego_m(config)
    centres = cell_centres_m(config.size_px, config.size_px, config.range_m).numpy()
    n = config.size_px
    np.testing.assert_allclose(centres[:, 0], np.repeat(rows_x, n), atol=1e-5)  # row-major: x by row
    np.testing.assert_allclose(centres[:, 1], np.tile(cols_y, n), atol=1e-5)


def test_sampling_reads_the_cell_at_a_centre_interpolates_between_and_zero_outside():
    # an 8 x 8 map over +-4 m: 1 m cells; cell (row 2, column 5) is centred at x = 1.5, y = -1.5
    torch.manual_seed(0)
    features = torch.randn(1, 3, 8, 8)
    sampler = DeformableSampling(3, refs=1, points=2, range_m=4.0, max_offset_m=1.0)
    at = torch.tensor([[[[1.5, -1.5], [1.0, -1.5], [9.0, 0.0]]]])  # (B, Q, N, 2)
    got = sampler.sample(features, at)[0, 0]
    torch.testing.assert_close(got[0], features[0, :, 2, 5])
    torch.testing.assert_close(got[1], 0.5 * (features[0, :, 2, 5] + features[0, :, 3, 5]))  # between rows 2 and 3
    assert torch.equal(got[2], torch.zeros(3))  # off the map
    # untrained: every location at its reference, weighted alike
    query = torch.randn(1, 4, 3)
    refs = torch.randn(1, 4, 1, 2)
    loc = sampler.locations(query, refs)
    assert torch.equal(loc, refs[:, :, :, None].expand(-1, -1, -1, 2, -1))


def _raster_env_observation():
    from envs.env import ClosedLoopEnv, EnvConfig
    from envs.observation import ObservationConfig

    env = ClosedLoopEnv("merge", EnvConfig(observation=ObservationConfig(bev_raster=True)))
    obs, _ = env.reset(seed=0)
    env.close()
    return obs


def test_a_raster_model_plans_from_the_envs_raster_and_round_trips(tmp_path):
    from sparsead.policy import SparseADPolicy

    model = build_model("tiny", token_source="raster")
    assert isinstance(model.token_source, RasterTokenSource)
    assert "bev_raster" in model.observation_keys and "map_points" not in model.observation_keys
    for decoder in (model.obstacles.decoder, model.map_perception.decoder):
        assert all(hasattr(layer, "token_sampling") and not hasattr(layer, "token_attn") for layer in decoder.layers)
    obs = _raster_env_observation()
    policy = SparseADPolicy(model)
    assert "bev_raster" in policy.observation_keys
    policy.reset(0)
    plan = policy.act(obs).waypoints_xy_m
    assert plan.shape == (6, 2) and np.isfinite(plan).all()
    path = tmp_path / "raster_tiny.safetensors"
    policy.save(path)
    loaded = SparseADPolicy.from_checkpoint(path)
    assert loaded.config.token_source == "raster" and isinstance(loaded.model.token_source, RasterTokenSource)
    loaded.reset(0)
    assert np.array_equal(loaded.act(obs).waypoints_xy_m, plan)
    # a raster model needs the raster, of its size
    without = {k: v for k, v in obs.items() if k != "bev_raster"}
    with pytest.raises(KeyError, match="bev_raster"):
        model(stack_observations([without]))
    small = dict(obs, bev_raster=obs["bev_raster"][:, :64, :64])
    with pytest.raises(ValueError, match="bev_raster"):
        model(stack_observations([small]))
    with pytest.raises(NotImplementedError):
        model.token_source.set_noise(model.token_source.noise)


def test_the_runner_gives_a_raster_policy_the_raster():
    from eval.policies import register_object, unregister_object
    from eval.runner import EpisodeTask, run_episode
    from sparsead.policy import SparseADPolicy

    register_object("raster-tiny-untrained", SparseADPolicy(build_model("tiny", token_source="raster")))
    try:
        record = run_episode(EpisodeTask("merge", 0, "raster-tiny-untrained"))
    finally:
        unregister_object("raster-tiny-untrained")
    assert record["status"] == "ok", record["error"]
    assert record["steps"] > 0


def _raster_of(obs: dict[str, np.ndarray]) -> np.ndarray:
    """The raster of a synthetic observation: its agents and map drawn with the ego at the origin, heading +x."""
    from sparsead.training.rasters import scene_of_observation

    return BevRenderer(None).raster(scene_of_observation(obs, np.zeros(3)))


def test_a_tiny_raster_model_overfits_a_few_rendered_frames():
    from sparsead.losses import SparseADLoss, plan_l2
    from tests.sparsead.synth import road_scene, sample_targets

    rng = np.random.default_rng(7)
    samples = [road_scene(rng, n_agents=4) for _ in range(4)]
    for s in samples:
        s.obs["bev_raster"] = _raster_of(s.obs)
        assert s.obs["bev_raster"].any()
    model = build_model("tiny", seed=0, token_source="raster")
    batch = stack_observations([s.obs for s in samples])
    tgt = sample_targets(samples, batch, model.config)
    loss_fn = SparseADLoss(model.config)

    def l2() -> float:
        model.eval()
        with torch.no_grad():
            return float(plan_l2(model(batch, update_memory=False), tgt))

    before = l2()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    model.train()
    first = None
    for _ in range(150):
        terms = loss_fn(model(batch, update_memory=False), tgt)
        first = first if first is not None else float(terms["total"].detach())
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
    after = l2()
    print(f"raster tiny: plan L2 {before:.3f} -> {after:.3f} m, loss {first:.2f} -> {float(terms['total'].detach()):.2f}")
    assert after < before / 5.0, (before, after)
    assert float(terms["total"].detach()) < first / 3.0


def test_the_dense_variant_attends_to_a_bev_grid_over_the_whole_range():
    from sparsead.raster_tokens import DenseBevTokenSource
    from sparsead.policy import SparseADPolicy

    model = build_model("tiny", token_source="dense_bev")
    source = model.token_source
    assert isinstance(source, DenseBevTokenSource) and source.bev_queries.shape[0] == 16 * 16  # 128 px / 8
    for decoder in (model.obstacles.decoder, model.map_perception.decoder):
        assert all(hasattr(layer, "token_attn") and not hasattr(layer, "token_sampling") for layer in decoder.layers)
    obs = _raster_env_observation()
    tokens = source(stack_observations([obs]))
    assert tokens.tokens.shape == (1, 256, model.config.embed_dim) and tokens.feature_map is None
    policy = SparseADPolicy(model)
    policy.reset(0)
    assert np.isfinite(policy.act(obs).waypoints_xy_m).all()
    wide = build_model("tiny", token_source="dense_bev", perception_range_m=102.4, token_range_m=102.4)
    assert wide.token_source.bev_queries.shape[0] == 32 * 32  # twice the range, four times the grid


@pytest.mark.parametrize("scenario", ["merge", "sumo-merge-light"])
def test_a_raster_drawn_from_the_stored_observation_is_the_envs(scenario):
    """What training draws (`sparsead.training.rasters`) from an observation and the ego's pose is what the env
    drew for it, pixel for pixel, where the observation holds every agent and element in range (the caps are
    not reached)."""
    from envs.env import ClosedLoopEnv, EnvConfig
    from envs.observation import ObservationConfig
    from sparsead.training.rasters import scene_of_observation

    env = ClosedLoopEnv(scenario, EnvConfig(observation=ObservationConfig(bev_raster=True)))
    obs, _ = env.reset(seed=0)
    renderer = BevRenderer(env.unwrapped.backend.static_map())
    for _ in range(3):
        ego = env.unwrapped.scene.ego
        assert len(env.unwrapped.scene.agents.ids) <= obs["agents_mask"].size
        drawn = renderer.raster(scene_of_observation(obs, np.array([ego.x_m, ego.y_m, ego.yaw_rad])))
        assert np.array_equal(drawn, obs["bev_raster"]), (scenario, int((drawn != obs["bev_raster"]).any(0).sum()))
        obs, *_ = env.step(np.stack([float(obs["ego_status"][0]) * 0.5 * np.arange(1, 7), np.zeros(6)], 1))
    env.close()


def test_a_raster_policy_is_scored_open_loop_on_rasters_drawn_from_the_log(tmp_path):
    from envs.shards import load_episode, shard_path, shard_key
    from eval.collect import CollectTask, collect_episode
    from eval.open_loop import open_loop_record
    from sparsead.policy import SparseADPolicy

    assert collect_episode(CollectTask("merge", 0, "test", "expert", str(tmp_path)))["status"] == "ok"
    episode = load_episode(shard_path(tmp_path, shard_key("merge", 0, "expert")))
    assert "bev_raster" not in episode.obs
    record = open_loop_record(episode, "raster-tiny", SparseADPolicy(build_model("tiny", token_source="raster")))
    assert record["status"] == "ok", record.get("error")
    assert np.isfinite(record["l2_avg__running_mean"])


def test_the_raster_policies_load_raster_checkpoints_and_the_occluded_one_is_given_occluded_rasters(tmp_path):
    from envs.policy import raster_config_of
    from envs.shards import load_episode, shard_key, shard_path
    from eval.collect import CollectTask, collect_episode
    from eval.open_loop import _raster_drawer
    from eval.policies import make_policy
    from eval.runner import _env_config
    from sparsead.policy import SparseADPolicy

    raster_path, token_path = tmp_path / "raster.safetensors", tmp_path / "token.safetensors"
    SparseADPolicy(build_model("tiny", token_source="raster")).save(raster_path)
    SparseADPolicy(build_model("tiny")).save(token_path)
    plain = make_policy("sparsead-raster", checkpoint=raster_path)
    occluded = make_policy("sparsead-raster-occluded", checkpoint=raster_path)
    assert (plain.name, occluded.name) == ("sparsead-raster", "sparsead-raster-occluded")
    assert raster_config_of(plain) == RasterConfig() and raster_config_of(occluded) == RasterConfig(visibility=True)
    assert raster_config_of(make_policy("sparsead", checkpoint=token_path)) is None
    assert _env_config(raster_config_of(occluded)).observation.raster.visibility
    with pytest.raises(ValueError, match="token_source 'raster'.*'ground_truth'"):
        make_policy("sparsead-raster", checkpoint=token_path)
    with pytest.raises(ValueError, match="raster_visibility needs a model that reads bev_raster"):
        make_policy("sparsead", checkpoint=token_path, raster_visibility=True)
    # open loop: the occluded policy's rasters are drawn from the log with the hidden vehicles left out
    assert collect_episode(CollectTask("highway-dense", 0, "test", "expert", str(tmp_path)))["status"] == "ok"
    episode = load_episode(shard_path(tmp_path, shard_key("highway-dense", 0, "expert")))
    frames = range(0, episode.frames, 4)
    obs = [episode.observation(f) for f in frames]
    full = np.stack([_raster_drawer(episode, plain)(f, o) for f, o in zip(frames, obs)])
    seen = np.stack([_raster_drawer(episode, occluded)(f, o) for f, o in zip(frames, obs)])
    vehicles = RASTER_CHANNELS.index("vehicle")
    assert (seen[:, vehicles] <= full[:, vehicles]).all() and seen[:, vehicles].sum() < full[:, vehicles].sum()
