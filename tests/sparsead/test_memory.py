"""Memory bank: FIFO order, instance drop after 8 missed frames, ego-frame transform."""

import math

import torch

from sparsead.batch import stack_observations
from sparsead.config import get_config
from sparsead.memory import FrameInstances, MemoryBank, empty_state, push_scene, transform_state, update_instances
from tests.sparsead.synth import random_observation

CFG = get_config("tiny")


def _push_frame(state, value: float):
    b, kd, ko, c, s = 1, CFG.det_memory_topk, CFG.map_memory_topk, CFG.embed_dim, CFG.map_sample_points
    return push_scene(
        state,
        torch.full((b, kd, c), value), torch.full((b, kd, 2), value), torch.full((b, kd), value),
        torch.ones(b, kd, dtype=torch.bool),
        torch.full((b, ko, c), value), torch.full((b, ko, s, 2), value), torch.zeros(b, ko, dtype=torch.long),
        torch.full((b, ko), value), torch.ones(b, ko, dtype=torch.bool),
    )


def test_scene_memory_is_fifo_of_last_m_frames():
    state = empty_state(CFG, 1)
    for frame in range(1, 8):
        state = _push_frame(state, float(frame))
    m = CFG.memory_frames
    assert state.det_queries.shape[1] == m
    newest_first = state.det_queries[0, :, 0, 0].tolist()
    assert newest_first == [7.0, 6.0, 5.0, 4.0, 3.0]
    assert state.map_points[0, :, 0, 0, 0].tolist() == [7.0, 6.0, 5.0, 4.0, 3.0]
    assert state.det_valid.all()


def _instances(n: int, score: float, x: float = 10.0) -> FrameInstances:
    c, t = CFG.embed_dim, CFG.motion_steps
    boxes = torch.zeros(1, n, 7)
    boxes[..., 0] = x + torch.arange(n) * 10.0
    boxes[..., 3:5] = torch.tensor([4.5, 1.9])
    return FrameInstances(
        queries=torch.randn(1, n, c), boxes=boxes, scores=torch.full((1, n), score),
        motion_queries=torch.randn(1, n, c), motion_traj=torch.zeros(1, n, t, 2),
        next_xy=boxes[..., :2].clone(), next_yaw=torch.zeros(1, n),
    )


def test_instance_dropped_after_8_missed_frames():
    i = CFG.max_instances
    nc = CFG.track_slot_start
    state = empty_state(CFG, 1)
    # frame 0: two confident candidates are born as tracks
    cands = _instances(nc, 0.0)
    cands = FrameInstances(**{**cands.__dict__, "scores": torch.tensor([[0.9, 0.8] + [0.0] * (nc - 2)])})
    state, slot_ids, cand_ids, born_from = update_instances(state, _instances(i, 0.0), cands, CFG)
    assert int(state.inst_valid.sum()) == 2
    # each new track knows the candidate it was born from: the stronger one in the first free slot
    assert born_from[0, :2].tolist() == [0, 1] and (born_from[0, 2:] == -1).all()
    ids = cand_ids[0, :2].tolist()
    assert ids == [1, 2] and len(set(ids)) == 2
    slot = torch.nonzero(state.inst_track_id[0] == 1).item()
    # the track of id 1 keeps being seen, the other is missed from now on
    for missed in range(1, 9):
        scores = torch.zeros(1, i)
        scores[0, slot] = 0.9
        tracks = _instances(i, 0.0)
        tracks = FrameInstances(**{**tracks.__dict__, "scores": scores})
        state, slot_ids, _, born_from = update_instances(state, tracks, _instances(nc, 0.0), CFG)
        assert (born_from == -1).all()
        alive_ids = sorted(state.inst_track_id[0, state.inst_valid[0]].tolist())
        if missed < 8:
            assert alive_ids == [1, 2], missed
            other = torch.nonzero(state.inst_track_id[0] == 2).item()
            assert int(state.inst_missed[0, other]) == missed
        else:
            assert alive_ids == [1]
    assert int(state.inst_missed[0, slot]) == 0
    # position history of the seen track: newest first, all seen
    assert state.inst_hist_valid[0, slot].all()


def test_birth_suppressed_next_to_live_track():
    i = CFG.max_instances
    nc = CFG.track_slot_start
    state = empty_state(CFG, 1)
    cands = _instances(nc, 0.0)
    cands = FrameInstances(**{**cands.__dict__, "scores": torch.tensor([[0.9] + [0.0] * (nc - 1)])})
    state, _, _, _ = update_instances(state, _instances(i, 0.0), cands, CFG)
    # next frame: the track is seen at x=10 and a duplicate candidate sits 0.5 m away
    tracks = _instances(i, 0.9)
    slot = torch.nonzero(state.inst_valid[0]).item()
    tracks.boxes[0, slot, 0] = 10.0
    dup = _instances(nc, 0.0, x=10.5)
    dup = FrameInstances(**{**dup.__dict__, "scores": torch.tensor([[0.95] + [0.0] * (nc - 1)])})
    state, _, cand_ids, _ = update_instances(state, tracks, dup, CFG)
    assert int(state.inst_valid.sum()) == 1 and int(cand_ids.sum()) == 0


def test_ego_frame_transform_hand_computed():
    """Ego drives 10 m forward and turns 90 deg left. A point stored 20 m ahead (20, 0) is then
    10 m beyond the new ego position along the old x axis, i.e. 10 m to the new ego's right:
    (0, -10). The previous ego pose in the new frame is (0, 10, -90 deg)."""
    state = empty_state(CFG, 1)
    state = _push_frame(state, 0.0)
    state = state.replace(
        det_xy=torch.tensor([20.0, 0.0]).expand_as(state.det_xy).clone(),
        inst_boxes=torch.tensor([20.0, 0.0, 0.0, 4.5, 1.9, 5.0, 0.0]).expand_as(state.inst_boxes).clone(),
        inst_next_xy=torch.tensor([20.0, 0.0]).expand_as(state.inst_next_xy).clone(),
    )
    prev_pose_in_current = torch.tensor([[0.0, 10.0, -math.pi / 2]])
    moved = transform_state(state, prev_pose_in_current, torch.tensor([True]))
    torch.testing.assert_close(moved.det_xy[0, 0, 0], torch.tensor([0.0, -10.0]), atol=1e-5, rtol=0)
    torch.testing.assert_close(moved.inst_next_xy[0, 0], torch.tensor([0.0, -10.0]), atol=1e-5, rtol=0)
    box = moved.inst_boxes[0, 0, 0]
    torch.testing.assert_close(box[:2], torch.tensor([0.0, -10.0]), atol=1e-5, rtol=0)
    assert abs(float(box[2]) + math.pi / 2) < 1e-5  # heading now points to the ego's right
    torch.testing.assert_close(box[5:7], torch.tensor([0.0, -5.0]), atol=1e-5, rtol=0)  # velocity rotated
    assert moved.det_valid[0, 0].all()
    # no previous frame (first frame of an episode): memory cleared
    cleared = transform_state(state, prev_pose_in_current, torch.tensor([False]))
    assert not cleared.det_valid.any()


def test_model_reads_ego_motion_from_history_last_entry(tiny_model, rng):
    """The model moves its memory with ego_history[-1] (previous pose in the current frame)."""
    obs = random_observation(rng)
    with torch.inference_mode():
        out = tiny_model(stack_observations([obs]))
        nxt = {k: v.copy() for k, v in obs.items()}
        nxt["ego_history"][-1, :3] = [0.0, 10.0, -math.pi / 2]
        state = out.state
        expected = transform_state(state, torch.tensor([[0.0, 10.0, -math.pi / 2]]), torch.tensor([True]))
        captured = {}
        orig = tiny_model.obstacles.forward

        def spy(tokens, st, *args):
            captured["state"] = st
            return orig(tokens, st, *args)

        tiny_model.obstacles.forward = spy
        tiny_model(stack_observations([nxt]), state)
    torch.testing.assert_close(captured["state"].det_xy, expected.det_xy)


def test_memory_bank_reset():
    bank = MemoryBank(CFG)
    s = bank.get(1)
    bank.set(_push_frame(s, 1.0))
    assert bank.get(1).det_valid.any()
    bank.reset()
    assert not bank.get(1).det_valid.any()


def test_tracks_persist_through_the_model(rng):
    """With birth/keep thresholds at 0 the untrained model's tracks keep their ids over frames."""
    from tests.sparsead.conftest import build_model

    model = build_model("tiny", track_birth_score=0.0, track_keep_score=0.0)
    obs = random_observation(rng)
    state = None
    ids = []
    with torch.inference_mode():
        for _ in range(3):
            out = model(stack_observations([obs]), state)
            state = out.state
            ids.append(set(state.inst_track_id[0, state.inst_valid[0]].tolist()))
    assert ids[0] and ids[0] <= ids[1] <= ids[2]
    s = out.detections.track_slot_start
    slot_ids = out.track_ids[0, s:]
    assert set(slot_ids[slot_ids > 0].tolist()) >= ids[0]


def test_tracks_are_anchored_on_the_nearest_object_like_token_within_the_gate():
    from sparsead.perception import anchor_tracks

    tracks = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [30.0, 0.0], [1.0, 0.0]]])
    live = torch.tensor([[True, True, True, False]])
    tokens = torch.tensor([[[1.0, 1.0], [10.5, 0.0], [2.0, 0.0], [31.0, 0.0]]])
    ok = torch.tensor([[True, True, False, False]])  # the last two are not scored as objects
    index, anchored = anchor_tracks(tracks, live, tokens, ok, gate_m=3.0)
    # track 0 -> token 0 at (1, 1) (the nearer token 2 is no object); track 1 -> token 1; track 2 has no
    # object within 3 m; slot 3 holds no live track
    assert anchored.tolist() == [[True, True, False, False]]
    assert index[0, :2].tolist() == [0, 1]


def _greedy_reference(xy, eligible, radius):
    """The definition, one candidate after another: kept when eligible and no kept earlier one is near."""
    keep = torch.zeros_like(eligible)
    for b in range(xy.shape[0]):
        for i in range(xy.shape[1]):
            near_kept = [j for j in range(i) if keep[b, j] and float((xy[b, i] - xy[b, j]).norm()) < radius]
            keep[b, i] = bool(eligible[b, i]) and not near_kept
    return keep


def test_birth_suppression_follows_a_chain_and_matches_the_sequential_definition():
    from sparsead.memory import _greedy_keep

    # in score order at x = 0, 1.5, 3 m, radius 2 m: the second is suppressed by the first; the third is
    # near only the suppressed second, so it is kept
    xy = torch.tensor([[[0.0, 0.0], [1.5, 0.0], [3.0, 0.0]]])
    assert _greedy_keep(xy, torch.ones(1, 3, dtype=torch.bool), 2.0).tolist() == [[True, False, True]]
    # an ineligible first candidate suppresses nothing
    assert _greedy_keep(xy, torch.tensor([[False, True, True]]), 2.0).tolist() == [[False, True, False]]
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        xy = torch.rand(3, 30, 2, generator=gen) * 12.0  # crowded: long chains
        eligible = torch.rand(3, 30, generator=gen) < 0.8
        assert torch.equal(_greedy_keep(xy, eligible, 2.0), _greedy_reference(xy, eligible, 2.0))
