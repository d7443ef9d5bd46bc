
import numpy as np
import torch

from envs.policy import Policy
from envs.trajectory import PLAN_STEPS, PREDICTION_MODES, PREDICTION_STEPS, PlannedTrajectory
from sparsead.config import get_config
from sparsead.policy import SparseADPolicy
from tests.sparsead.synth import random_observation, road_scene


def test_policy_protocol_and_outputs(rng):
    policy = SparseADPolicy.untrained("tiny", seed=0)
    assert isinstance(policy, Policy)
    assert policy.name == "sparsead" and policy.privileged is False
    policy.reset(0)
    obs = random_observation(rng, n_agents=5)
    traj = policy.act(obs)
    assert isinstance(traj, PlannedTrajectory)
    assert traj.waypoints_xy_m.shape == (PLAN_STEPS, 2) and traj.waypoints_xy_m.dtype == np.float64
    pred = traj.predictions
    assert pred.agent_ids.tolist() == obs["agent_ids"][:5].astype(np.int64).tolist()
    assert pred.trajectories_xy_m.shape == (5, PREDICTION_MODES, PREDICTION_STEPS, 2)
    np.testing.assert_allclose(pred.mode_scores.sum(-1), 1.0, atol=1e-6)
    for key in ("boxes", "box_scores", "track_ids", "map_polylines", "map_labels", "plans", "prediction_matched"):
        assert key in traj.extras
        assert isinstance(traj.extras[key], np.ndarray)
    assert traj.extras["prediction_matched"].shape == (5,)


def test_unmatched_agents_get_constant_velocity_predictions(rng):
    policy = SparseADPolicy.untrained("tiny", seed=0)  # untrained: scores below the association gate
    obs = random_observation(rng, n_agents=3)
    traj = policy.act(obs)
    assert not traj.extras["prediction_matched"].any()
    a = obs["agents"][0]
    np.testing.assert_allclose(traj.predictions.trajectories_xy_m[0, 0, 1], a[0:2] + 1.0 * a[5:7], atol=1e-5)


def test_never_nan(rng):
    policy = SparseADPolicy.untrained("tiny", seed=0)
    with torch.no_grad():
        policy.model.motion_planner.plan_head.net[-1].bias.fill_(float("nan"))
    traj = policy.act(random_observation(rng))
    assert np.isfinite(traj.waypoints_xy_m).all()
    assert np.isfinite(traj.predictions.trajectories_xy_m).all()


def test_waypoints_clamped(rng):
    policy = SparseADPolicy.untrained("tiny", seed=0)
    with torch.no_grad():
        policy.model.motion_planner.plan_head.net[-1].bias.fill_(1e4)
    traj = policy.act(random_observation(rng))
    assert np.abs(traj.waypoints_xy_m).max() <= 100.0


def test_reset_reseeds_noise_and_clears_memory(rng):
    cfg = get_config("tiny", noise_in_eval=True)
    policy = SparseADPolicy.untrained(cfg, seed=0)
    scene = road_scene(rng)
    frames = [scene.obs] * 3

    def episode(seed):
        policy.reset(seed)
        return np.stack([policy.act(o).waypoints_xy_m for o in frames])

    a, b, c = episode(5), episode(5), episode(6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert int(policy.memory.state.frames[0]) == 3
    policy.reset(5)
    assert policy.memory.state is None


def test_never_nan_even_if_perception_breaks(rng):
    policy = SparseADPolicy.untrained("tiny", seed=0)
    with torch.no_grad():
        policy.model.obstacles.reg_head.net[-1].bias.fill_(float("nan"))
        policy.model.map_perception.ctrl_head.net[-1].bias.fill_(float("nan"))
    for _ in range(2):
        traj = policy.act(random_observation(rng))
        assert np.isfinite(traj.waypoints_xy_m).all()
        assert np.isfinite(traj.predictions.trajectories_xy_m).all()
        assert np.isfinite(traj.predictions.mode_scores).all()


def test_the_birth_threshold_option_reaches_the_memory_update(rng):
    import pytest

    from sparsead.model import SparseAD

    assert SparseADPolicy.untrained("tiny", seed=0).model.config.track_birth_score == get_config("tiny").track_birth_score
    low = SparseADPolicy.untrained("tiny", seed=0, track_birth_score=0.001)
    high = SparseADPolicy.untrained("tiny", seed=0, track_birth_score=0.5)
    assert low.model.config.track_birth_score == 0.001 and low.config is low.model.config
    obs = random_observation(rng, n_agents=6)
    for policy in (low, high):
        policy.reset(0)
        policy.act(obs)
    # an untrained model's detections score about 0.01-0.04 (the classifier's prior): tracks are born at the
    # low threshold only
    assert int(low.memory.state.inst_valid.sum()) > 0 and int(high.memory.state.inst_valid.sum()) == 0
    with pytest.raises(ValueError, match="track_birth_score"):
        SparseADPolicy(SparseAD(get_config("tiny")), track_birth_score=1.5)
