import pytest
import torch

from sparsead.batch import stack_observations
from tests.sparsead.conftest import build_model
from tests.sparsead.synth import random_observation


def _check_shapes(model, out, b, a):
    cfg = model.config
    k, t, p, kp = cfg.motion_modes, cfg.motion_steps, cfg.plan_steps, cfg.plan_modes
    nq = cfg.num_obstacle_queries
    no = cfg.map_memory_topk + cfg.map_num_queries
    n = out.motion_index.shape[1]  # adaptive: the confident instances, within [8, motion_max_instances]
    assert min(8, cfg.motion_max_instances) <= n <= cfg.motion_max_instances
    assert out.plan.shape == (b, p, 2)
    assert out.plans.shape == (b, 3, kp, p, 2)
    assert out.command_plans.shape == (b, kp, p, 2)
    assert out.command_plan_scores.shape == (b, kp)
    assert out.ego_trajs.shape == (b, k, t, 2)
    assert out.ego_status.shape == (b, 3)
    assert out.instance_trajs.shape == (b, n, k, t, 2)
    assert out.instance_ear_logits.shape == (b, n, 2, 3)
    assert out.agent_trajs.shape == (b, a, k, t, 2)
    assert out.agent_mode_probs.shape == (b, a, k)
    assert out.agent_ear_logits.shape == (b, a, 2, 3)
    assert out.detections.boxes.shape == (b, nq, 7)
    assert out.detections.class_logits.shape == (b, nq, 4)
    assert out.map.points.shape == (b, no, cfg.map_sample_points, 2)
    assert out.map.control_points.shape == (b, no, cfg.max_control_points, 2)
    assert out.track_ids.shape == (b, nq)
    for x in (out.plan, out.plans, out.agent_trajs, out.detections.boxes, out.map.points, out.ego_status):
        assert torch.isfinite(x).all()
    torch.testing.assert_close(out.agent_mode_probs.sum(-1), torch.ones(b, a))


@pytest.mark.parametrize("name", ["tiny", "small"])
def test_output_shapes(name, rng):
    model = build_model(name)
    obs = [random_observation(rng), random_observation(rng, n_agents=0, n_map=0)]
    batch = stack_observations(obs)
    with torch.inference_mode():
        out = model(batch)
        out2 = model(batch, out.state)  # second frame with memory
    _check_shapes(model, out, 2, obs[0]["agents"].shape[0])
    _check_shapes(model, out2, 2, obs[0]["agents"].shape[0])
    assert int(out2.state.frames[0]) == 2


def test_base_shapes_one_forward(rng):
    model = build_model("base")
    batch = stack_observations([random_observation(rng)])
    with torch.inference_mode():
        out = model(batch)
    _check_shapes(model, out, 1, 32)


def test_batch_elements_independent(tiny_model, rng):
    """A batch gives each element the same outputs it gets alone (no cross-talk over B)."""
    obs = [random_observation(rng, n_agents=n) for n in (3, 7, 1)]
    with torch.inference_mode():
        together = tiny_model(stack_observations(obs))
        for i, o in enumerate(obs):
            alone = tiny_model(stack_observations([o]))
            torch.testing.assert_close(together.plans[i], alone.plans[0], atol=1e-5, rtol=0)
            torch.testing.assert_close(together.detections.boxes[i], alone.detections.boxes[0], atol=1e-5, rtol=0)
