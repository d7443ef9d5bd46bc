"""Padding invariance, permutation equivariance and the no-ego-status rule (eval mode, noise off)."""

import dataclasses

import numpy as np
import torch

from envs.observation import ObservationConfig
from sparsead.batch import MODEL_INPUT_KEYS, stack_observations
from tests.sparsead.conftest import build_model
from tests.sparsead.synth import random_observation

ATOL = 1e-5
AGENT_KEYS = ("agents", "agent_ids", "agents_mask", "agent_history", "agent_history_mask")
MAP_KEYS = ("map_points", "map_types", "map_traffic_lights", "map_mask")


def _pad_to(obs, config: ObservationConfig, rng):
    """Copy obs into bigger arrays; fill the padding with garbage that the masks must hide."""
    big = random_observation(rng, n_agents=config.max_agents, n_map=config.max_map_elements, config=config)
    out = {}
    for k, v in obs.items():
        b = big[k].copy() * 7.0 + 3.0  # garbage everywhere
        if k in AGENT_KEYS or k in MAP_KEYS:
            b[: v.shape[0]] = v
            if k.endswith("mask"):
                b[v.shape[0]:] = 0.0
        else:
            b = v.copy()
        out[k] = b
    return out


def _run(model, obs_list):
    outs, state = [], None
    with torch.inference_mode():
        for o in obs_list:
            out = model(stack_observations([o]), state)
            state = out.state
            outs.append(out)
    return outs


def _assert_same_scene(a, b, n_agents):
    close = lambda x, y: torch.testing.assert_close(x, y, atol=ATOL, rtol=0)  # noqa: E731
    close(a.plans, b.plans)
    close(a.plan_logits, b.plan_logits)
    close(a.plan, b.plan)
    close(a.ego_trajs, b.ego_trajs)
    close(a.ego_status, b.ego_status)
    close(a.detections.boxes, b.detections.boxes)
    close(a.detections.class_logits, b.detections.class_logits)
    close(a.map.points, b.map.points)
    close(a.map.class_logits, b.map.class_logits)
    close(a.instance_trajs, b.instance_trajs)
    close(a.instance_ear_logits, b.instance_ear_logits)
    close(a.agent_trajs[:, :n_agents], b.agent_trajs[:, :n_agents])
    close(a.agent_mode_probs[:, :n_agents], b.agent_mode_probs[:, :n_agents])
    close(a.agent_ear_logits[:, :n_agents], b.agent_ear_logits[:, :n_agents])
    assert torch.equal(a.agent_matched[:, :n_agents], b.agent_matched[:, :n_agents])


def test_padding_invariance(tiny_model_all_matched, rng):
    small = ObservationConfig(max_agents=8, max_map_elements=10)
    big = ObservationConfig(max_agents=20, max_map_elements=25)
    frames = [random_observation(rng, n_agents=5, n_map=6, config=small) for _ in range(3)]
    padded = [_pad_to(o, big, rng) for o in frames]
    a = _run(tiny_model_all_matched, frames)
    b = _run(tiny_model_all_matched, padded)
    assert a[0].agent_matched[0, :5].all()
    assert a[1].state.inst_valid.any()  # tracks were born: the instance memory takes part
    for x, y in zip(a, b):
        _assert_same_scene(x, y, 5)
        assert not y.agent_matched[0, 5:].any()


def test_agent_permutation_equivariance(tiny_model_all_matched, rng):
    obs = random_observation(rng, n_agents=6, n_map=6)
    perm = np.array([3, 0, 5, 1, 4, 2])
    permuted = {k: v.copy() for k, v in obs.items()}
    for k in AGENT_KEYS:
        permuted[k][:6] = obs[k][perm]
    (a,) = _run(tiny_model_all_matched, [obs])
    (b,) = _run(tiny_model_all_matched, [permuted])
    close = lambda x, y: torch.testing.assert_close(x, y, atol=ATOL, rtol=0)  # noqa: E731
    close(a.plans, b.plans)
    close(a.detections.boxes, b.detections.boxes)
    assert a.agent_matched[0, :6].all()
    close(a.agent_trajs[0, perm], b.agent_trajs[0, :6])
    close(a.agent_mode_probs[0, perm], b.agent_mode_probs[0, :6])
    close(a.agent_ear_logits[0, perm], b.agent_ear_logits[0, :6])


def test_map_permutation_invariance(tiny_model, rng):
    obs = random_observation(rng, n_agents=4, n_map=7)
    perm = np.array([6, 2, 0, 5, 1, 3, 4])
    permuted = {k: v.copy() for k, v in obs.items()}
    for k in MAP_KEYS:
        permuted[k][:7] = obs[k][perm]
    (a,) = _run(tiny_model, [obs])
    (b,) = _run(tiny_model, [permuted])
    _assert_same_scene(a, b, 4)


def test_no_ego_status(tiny_model, rng):
    """The planner never reads ego_status: changing it (or removing it) leaves the plan unchanged."""
    assert "ego_status" not in MODEL_INPUT_KEYS
    obs = random_observation(rng)
    other = {k: v.copy() for k, v in obs.items()}
    other["ego_status"][:] = [33.0, -4.0, 0.5, 6.0, 2.5]
    no_status = {k: v for k, v in obs.items() if k != "ego_status"}
    a, b, c = (_run(tiny_model, [o])[0] for o in (obs, other, no_status))
    assert torch.equal(a.plans, b.plans) and torch.equal(a.plans, c.plans)
    assert torch.equal(a.ego_status, b.ego_status)


def test_ego_history_speed_column_is_never_read(tiny_model, rng):
    """The history's speed column (ego status) changes nothing; its past poses are the ego query's input."""
    obs = random_observation(rng)
    other = {k: v.copy() for k, v in obs.items()}
    other["ego_history"][:, 3] *= 3.0
    a, b = (_run(tiny_model, [o])[0] for o in (obs, other))
    assert torch.equal(a.plans, b.plans)


def test_ego_query_reads_past_poses_unless_ablated(rng):
    """On a first frame (empty memory) the past poses reach the plan through the ego query only; with
    `ego_history_query=False` (the zero-history ablation) they change nothing."""
    obs = random_observation(rng)
    other = {k: v.copy() for k, v in obs.items()}
    other["ego_history"][:-1, 0] *= 3.0  # all but the previous frame's pose: the memory transform is unmoved
    for with_history in (True, False):
        model = build_model("tiny", ego_history_query=with_history)
        a, b = (_run(model, [o])[0] for o in (obs, other))
        assert torch.equal(a.plans, b.plans) != with_history


def test_dropping_the_ego_past_hides_poses_and_motion_memory_from_those_rows_only(tiny_model, rng):
    """`drop_ego_past` (ChauffeurNet's past motion dropout, training only): a dropped row's plan depends
    on neither its past poses nor its ego motion memory, and equals the zero-history ablation's with the
    same weights; the row beside it keeps both."""
    obs = random_observation(rng)
    other = {k: v.copy() for k, v in obs.items()}
    other["ego_history"][:-1, 0] *= 3.0  # all but the previous frame's pose: the memory transform is unmoved
    drop = torch.tensor([True, False])
    with torch.inference_mode():
        a, b = (tiny_model(stack_observations([o, o]), drop_ego_past=drop) for o in (obs, other))
        assert torch.equal(a.plans[0], b.plans[0]) and not torch.equal(a.plans[1], b.plans[1])
        ablation = build_model("tiny", ego_history_query=False)
        torch.testing.assert_close(a.plans[0], ablation(stack_observations([obs]), drop_ego_past=None).plans[0],
                                   atol=ATOL, rtol=0)
        # a second frame: the state carries an ego motion memory, which only the kept row reads
        state = tiny_model(stack_observations([obs, obs])).state
        forgotten = dataclasses.replace(state, ego_motion_valid=torch.zeros_like(state.ego_motion_valid))
        assert state.ego_motion_valid.any()
        c, d = (tiny_model(stack_observations([obs, obs]), s, drop_ego_past=drop) for s in (state, forgotten))
        assert torch.equal(c.plans[0], d.plans[0]) and not torch.equal(c.plans[1], d.plans[1])
