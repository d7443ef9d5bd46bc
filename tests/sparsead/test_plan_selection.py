"""Collision-aware plan selection: collisions of plans with predicted agents by hand-computed cases
(the box test itself is `envs.geometry.boxes_overlap`, tests/envs/test_geometry.py), the rescore's
rules, and the policy option that switches it."""

import numpy as np
import pytest
import torch

from sparsead.plan_selection import (
    RescoreConfig,
    collision_aware_scores,
    lane_departures,
    path_lengths_m,
    path_points_at,
    plan_collisions,
    plan_low_ttc,
    stop_before_collision,
    stop_or_go_mode,
)


def straight_plans(speeds_mps, steps=6, dt=0.5):
    t = torch.arange(1, steps + 1, dtype=torch.float64) * dt
    plans = torch.zeros(1, len(speeds_mps), steps, 2, dtype=torch.float64)
    plans[0, :, :, 0] = torch.tensor(speeds_mps, dtype=torch.float64)[:, None] * t
    return plans


def test_only_the_plans_that_reach_a_stopped_car_collide():
    plans = straight_plans([10.0, 2.0, 0.0])  # 30 m, 6 m, 0 m in 3 s
    stopped = torch.tensor([[[20.0, 0.0, 0.0, 4.0, 2.0, 0.0, 0.0]]], dtype=torch.float64)
    futures = stopped[:, :, None, 0:2].expand(1, 1, 12, 2)
    hit = plan_collisions(plans, torch.tensor([[4.0, 2.0]], dtype=torch.float64), stopped, futures,
                          torch.tensor([[True]]))
    # 10 m/s, ego box 4.4 m long (scaled 1.1): at step 4 (x = 20 m) it spans [17.8, 22.2] m, over the
    # car's [18, 22]; at step 3 its front is at 17.2 m, and from step 5 on it is past (steps are discrete)
    assert hit[0, 0].tolist() == [False, False, False, True, False, False]
    assert not hit[0, 1:].any()
    # not counted (below the score threshold, padding): no collision
    none = plan_collisions(plans, torch.tensor([[4.0, 2.0]], dtype=torch.float64), stopped, futures,
                           torch.tensor([[False]]))
    assert not none.any()


def test_a_car_in_the_next_lane_does_not_collide_with_a_straight_plan():
    plans = straight_plans([10.0])
    beside = torch.tensor([[[10.0, 3.5, 0.0, 4.0, 2.0, 10.0, 0.0]]], dtype=torch.float64)
    t = torch.arange(1, 13, dtype=torch.float64) * 0.5
    futures = torch.stack([10.0 + 10.0 * t, torch.full_like(t, 3.5)], -1)[None, None]
    hit = plan_collisions(plans, torch.tensor([[4.0, 2.0]], dtype=torch.float64), beside, futures, torch.tensor([[True]]))
    assert not hit.any()


def test_an_empty_scene_has_no_collisions():
    plans = straight_plans([10.0, 5.0])
    hit = plan_collisions(plans, torch.tensor([[4.0, 2.0]], dtype=torch.float64), torch.zeros(1, 0, 7, dtype=torch.float64),
                          torch.zeros(1, 0, 12, 2, dtype=torch.float64), torch.zeros(1, 0, dtype=torch.bool))
    assert hit.shape == (1, 2, 6) and not hit.any()


def test_rescore_drops_colliding_modes_and_keeps_the_learned_order_otherwise():
    logits = torch.tensor([[3.0, 1.0, 2.0]])
    plans = straight_plans([3.0, 1.0, 2.0])
    hit = torch.zeros(1, 3, 6, dtype=torch.bool)
    assert collision_aware_scores(logits, hit, plans=plans).argmax(-1).item() == 0  # nothing collides: learned choice
    hit[0, 0, 4] = True
    scores = collision_aware_scores(logits, hit, plans=plans)
    assert scores.argmax(-1).item() == 2  # the best learned mode collides: the next best safe one
    assert scores[0, 0] == 3.0 - RescoreConfig().collision_penalty and scores[0, 1:].tolist() == [1.0, 2.0]


def test_when_every_mode_collides_the_latest_collision_wins_then_the_learned_score():
    learned = RescoreConfig(all_collide_tie_break="learned")
    logits = torch.tensor([[3.0, 1.0, 2.0, 0.5]])
    hit = torch.zeros(1, 4, 6, dtype=torch.bool)
    hit[0, 0, 1] = True  # first collision at step 1
    hit[0, 1, 4] = True  # at step 4
    hit[0, 2, 2:] = True  # at step 2
    hit[0, 3, 4:] = True  # at step 4, lower learned score than mode 1
    assert collision_aware_scores(logits, hit, learned).argmax(-1).item() == 1
    logits[0, 3] = 1.5
    assert collision_aware_scores(logits, hit, learned).argmax(-1).item() == 3


def test_path_length_runs_from_the_ego_through_every_waypoint():
    plans = torch.tensor([[[[3.0, 4.0], [3.0, 8.0]], [[0.0, 0.0], [-1.0, 0.0]]]], dtype=torch.float64)
    assert path_lengths_m(plans).tolist() == [[9.0, 1.0]]  # 5 + 4 m; 0 + 1 m (backwards counts too)


def test_when_every_mode_collides_the_latest_collision_wins_then_the_shortest_path():
    plans = straight_plans([8.0, 2.0, 4.0, 6.0])  # 24, 6, 12, 18 m in 3 s
    logits = torch.tensor([[3.0, 1.0, 2.0, 0.5]])
    hit = torch.zeros(1, 4, 6, dtype=torch.bool)
    hit[0, 0, 1] = True  # first collision at step 1
    hit[0, 1, 2] = True  # at step 2, the shortest path
    hit[0, 2, 4] = True  # at step 4, 12 m
    hit[0, 3, 4:] = True  # at step 4, 18 m, and the higher learned score of the two: the learned tie break's
    assert RescoreConfig().all_collide_tie_break == "shortest-path"
    assert collision_aware_scores(logits, hit, plans=plans).argmax(-1).item() == 2
    logits[0, 3] = 5.0
    assert collision_aware_scores(logits, hit, plans=plans).argmax(-1).item() == 2
    assert collision_aware_scores(logits, hit, RescoreConfig(all_collide_tie_break="learned")).argmax(-1).item() == 3
    hit[0, 2, 1:] = True  # now at step 1, as mode 0: mode 3 is the only one colliding at step 4
    assert collision_aware_scores(logits, hit, plans=plans).argmax(-1).item() == 3
    # where some mode is free, the tie break plays no part: the best learned free mode
    hit[0, 3] = False
    assert collision_aware_scores(logits, hit, plans=plans).argmax(-1).item() == 3
    logits[0, 3] = -9.0
    scores = collision_aware_scores(logits, hit, plans=plans)
    assert scores.argmax(-1).item() == 3 and scores[0, 3].item() == -9.0
    with pytest.raises(ValueError, match="needs the plans"):
        collision_aware_scores(logits, hit)
    with pytest.raises(ValueError, match="all_collide_tie_break"):
        RescoreConfig(all_collide_tie_break="slowest")


def test_an_unavoidable_collision_is_stopped_short_of_at_the_last_safe_waypoint():
    plan = straight_plans([2.0, 2.0, 2.0])[0]  # (3, 6, 2): 1, 2, .. 6 m along x
    collisions = torch.zeros(3, 6, dtype=torch.bool)
    collisions[0, 3:] = True  # from step 3 (x = 4 m) on: hold at step 2's 3 m
    collisions[1, 0] = True  # at once: hold at the ego, the origin
    held = stop_before_collision(plan, collisions, torch.tensor([True, True, True]))
    assert held[0, :, 0].tolist() == [1.0, 2.0, 3.0, 3.0, 3.0, 3.0]
    assert held[1].abs().max().item() == 0.0
    assert torch.equal(held[2], plan[2])  # nothing collides: unchanged
    assert torch.equal(stop_before_collision(plan, collisions, torch.tensor([False, False, True])), plan)


def test_a_plan_held_short_of_a_stopped_car_is_tracked_to_a_stop_before_it():
    """The held plan is what the tracker receives. The ego at 2 m/s, its front at 2 m; a stopped car's
    back at 7 m. The plan at 2 m/s first collides at step 4 (x = 5 m: the ego box scaled 1.1 has its
    front at x + 2.2 m), so it is held at step 3's 4 m, and the tracker stops the ego short of the car."""
    from envs.controller import TrajectoryController
    from envs.scene import EgoState

    plan = straight_plans([2.0])[0]
    ego_box = torch.tensor([[4.0, 2.0]], dtype=torch.float64)
    car = torch.tensor([[[9.0, 0.0, 0.0, 4.0, 2.0, 0.0, 0.0]]], dtype=torch.float64)  # x, y, yaw, l, w, vx, vy
    hit = plan_collisions(plan[None], ego_box, car, car[:, :, None, 0:2].expand(1, 1, 12, 2), torch.tensor([[True]]))
    first = int(hit[0, 0].nonzero()[0])
    held = stop_before_collision(plan, hit[0], torch.tensor([True]))[0].numpy()
    assert first == 4 and held[3:, 0].tolist() == [4.0, 4.0, 4.0]
    controller = TrajectoryController(wheelbase_m=2.5)
    ego = EgoState(0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 4.0, 2.0)
    controller.set_plan(held, ego, 0.0)
    x, v = 0.0, 2.0
    for tick in range(60):  # 6 s at 10 Hz, a point-mass ego
        accel, _ = controller.control(EgoState(x, 0.0, 0.0, v, 0.0, 0.0, 4.0, 2.0), tick * 0.1, 0.1)
        v = max(0.0, v + accel * 0.1)
        x += v * 0.1
    assert v == 0.0 and x + 2.0 < 7.0  # at rest, its front short of the car's back


def _logits(probs):
    return torch.log(torch.tensor([probs], dtype=torch.float64))


def test_stop_or_go_goes_when_the_go_modes_hold_more_probability_than_the_staying_ones():
    # 3 s ends at 0, 2.0 (stays: within 2 m, inclusive), 2.01, 6 and 15 m
    plans = straight_plans([0.0, 2.0 / 3.0, 2.01 / 3.0, 2.0, 5.0])
    no = torch.tensor([False])
    # the argmax stands (0.35); the go modes share 0.55 -> the best go mode, the 2.01 m one
    assert int(stop_or_go_mode(_logits([0.35, 0.1, 0.25, 0.2, 0.1]), plans, no, 2.0)) == 2
    # the argmax goes (0.35), but staying holds 0.3 + 0.25 = 0.55: stay, by the best staying mode
    assert int(stop_or_go_mode(_logits([0.3, 0.25, 0.35, 0.05, 0.05]), plans, no, 2.0)) == 0
    assert int(stop_or_go_mode(_logits([0.25, 0.3, 0.35, 0.05, 0.05]), plans, no, 2.0)) == 1  # 2.0 m stays
    # a higher bar: 0.55 is not more than 0.6, so it stays
    assert int(stop_or_go_mode(_logits([0.35, 0.1, 0.25, 0.2, 0.1]), plans, no, 2.0, min_go_share=0.6)) == 0
    # every mode colliding: the rescore's own argmax, whatever the masses say
    assert int(stop_or_go_mode(_logits([0.35, 0.1, 0.25, 0.2, 0.1]), plans, torch.tensor([True]), 2.0)) == 0
    # moving: no mode stays, so the argmax is kept
    moving = straight_plans([8.0, 10.0, 12.0])
    assert int(stop_or_go_mode(_logits([0.2, 0.5, 0.3]), moving, no, 2.0)) == 1


def test_stop_or_go_is_off_by_default_and_switched_by_the_policy_option():
    from eval.policies import make_policy

    assert RescoreConfig().stop_or_go_by_mass is False
    assert make_policy("sparsead", stop_or_go_by_mass=True).rescore_config.stop_or_go_by_mass is True
    with pytest.raises(ValueError, match="min_go_share"):
        make_policy("sparsead", stop_or_go_by_mass=True, min_go_share=1.0)


EGO_SIZE = torch.tensor([[4.0, 2.0]], dtype=torch.float64)  # 4.4 x 2.2 m once scaled by 1.1


def _stopped_car(x_m, y_m=0.0):
    box = torch.tensor([[[x_m, y_m, 0.0, 4.0, 2.0, 0.0, 0.0]]], dtype=torch.float64)
    return box, box[:, :, None, 0:2].expand(1, 1, 12, 2)


def _one_step_then_stop(x_m=5.0):
    plans = torch.zeros(1, 1, 6, 2, dtype=torch.float64)
    plans[0, 0, :, 0] = x_m  # 5 m in the first 0.5 s (10 m/s), then it stands
    return plans


def test_low_ttc_where_the_gap_closes_within_the_bound_and_a_centimetre_more_misses():
    # The first step ends at x = 5 m at 10 m/s: the ego box's front at 7.2 m, carried on to t = 0.9 s
    # (the last t below 0.95 s) reaches 16.2 m. A stopped car whose rear is at 16.2 m is touched there
    # (touching counts); with its rear at 16.21 m it is not, and from step 2 on the ego stands.
    touching_box, touching_future = _stopped_car(18.2)
    assert plan_low_ttc(_one_step_then_stop(), EGO_SIZE, touching_box, touching_future, torch.tensor([[True]]), 0.5).tolist() == [[True]]
    missed_box, missed_future = _stopped_car(18.21)
    assert plan_low_ttc(_one_step_then_stop(), EGO_SIZE, missed_box, missed_future, torch.tensor([[True]]), 0.5).tolist() == [[False]]
    # not counted (below the score threshold, padding): no low TTC
    assert not plan_low_ttc(_one_step_then_stop(), EGO_SIZE, touching_box, touching_future, torch.tensor([[False]]), 0.5).any()


def test_low_ttc_at_a_later_step_of_the_faster_mode_only():
    # a stopped car at 40 m (rear at 38 m): at 10 m/s the last step (x = 30 m, front 32.2 m) closes the
    # 5.8 m in 0.58 s; at 5 m/s the last step (front 17.2 m) is 20.8 m away: 4.2 s
    box, future = _stopped_car(40.0)
    low = plan_low_ttc(straight_plans([10.0, 5.0]), EGO_SIZE, box, future, torch.tensor([[True]]), 0.5)
    assert low.tolist() == [[True, False]]


def test_no_low_ttc_for_an_overlap_a_standing_ego_or_an_agent_behind():
    valid = torch.tensor([[True]])
    # the first step already overlaps the car: that is a collision (plan_collisions), not a TTC
    box, future = _stopped_car(6.0)
    assert not plan_low_ttc(_one_step_then_stop(), EGO_SIZE, box, future, valid, 0.5).any()
    # the ego stands (every waypoint at the origin) while a car drives at it from the front
    oncoming = torch.tensor([[[8.0, 0.0, np.pi, 4.0, 2.0, -10.0, 0.0]]], dtype=torch.float64)
    t = torch.arange(1, 13, dtype=torch.float64) * 0.5
    oncoming_future = torch.stack([8.0 - 10.0 * t, torch.zeros_like(t)], -1)[None, None]
    standing = torch.zeros(1, 1, 6, 2, dtype=torch.float64)
    assert not plan_low_ttc(standing, EGO_SIZE, oncoming, oncoming_future, valid, 0.5).any()
    # a faster car closing in from behind (more than 150 degrees off the heading, from the rear axle)
    behind = torch.tensor([[[-6.0, 0.0, 0.0, 4.0, 2.0, 15.0, 0.0]]], dtype=torch.float64)
    behind_future = torch.stack([-6.0 + 15.0 * t, torch.zeros_like(t)], -1)[None, None]
    slow = straight_plans([5.0])
    assert not plan_low_ttc(slow, EGO_SIZE, behind, behind_future, valid, 0.5).any()
    # the same car ahead of the ego, driving at it head on, is a low TTC
    ahead = torch.tensor([[[20.0, 0.0, np.pi, 4.0, 2.0, -10.0, 0.0]]], dtype=torch.float64)
    ahead_future = torch.stack([20.0 - 10.0 * t, torch.zeros_like(t)], -1)[None, None]
    assert plan_low_ttc(slow, EGO_SIZE, ahead, ahead_future, valid, 0.5).all()


def test_the_low_ttc_penalty_is_off_by_default_refused_below_zero_and_switched_by_the_policy_option():
    from eval.policies import make_policy

    assert RescoreConfig().low_ttc_penalty == 0.0
    assert make_policy("sparsead", low_ttc_penalty=10.0).rescore_config.low_ttc_penalty == 10.0
    with pytest.raises(ValueError, match="low_ttc_penalty"):
        make_policy("sparsead", low_ttc_penalty=-1.0)


def test_lane_departure_is_the_mean_excess_beyond_the_tolerance_from_the_nearest_valid_centerline():
    # two centerlines along x at y = 0 and y = 3.5 m; the second is invalid in the first case
    lines = torch.zeros(1, 2, 3, 2, dtype=torch.float64)
    lines[0, :, :, 0] = torch.tensor([0.0, 20.0, 40.0])
    lines[0, 1, :, 1] = 3.5
    points = torch.zeros(1, 2, 4, 2, dtype=torch.float64)
    points[0, :, :, 0] = torch.tensor([5.0, 10.0, 15.0, 20.0])
    points[0, 1, :, 1] = torch.tensor([0.0, 1.0, 2.0, 3.0])  # drifting left
    only_first = lane_departures(points, lines, torch.tensor([[True, False]]), tolerance_m=0.5)
    # mode 1: distances 0, 1, 2, 3 -> excess 0, 0.5, 1.5, 2.5 -> mean 1.125 m
    assert torch.allclose(only_first, torch.tensor([[0.0, 1.125]], dtype=torch.float64))
    both = lane_departures(points, lines, torch.tensor([[True, True]]), tolerance_m=0.5)
    # with y = 3.5 m valid the last two points are 1.5 and 0.5 m from it -> excess 0, 0.5, 1.0, 0 -> 0.375
    assert torch.allclose(both, torch.tensor([[0.0, 0.375]], dtype=torch.float64))
    # behind the line's end the distance is to its end point: (45, 0) is 5 m from (40, 0)
    beyond = lane_departures(torch.tensor([[[[45.0, 0.0]]]], dtype=torch.float64), lines, torch.tensor([[True, False]]), 0.5)
    assert torch.allclose(beyond, torch.tensor([[4.5]], dtype=torch.float64))


def test_lane_departure_is_zero_without_a_valid_centerline():
    points = straight_plans([10.0, 5.0])
    none = lane_departures(points, torch.zeros(1, 3, 4, 2, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.bool), 0.5)
    assert none.shape == (1, 2) and not none.any()


def test_path_points_do_not_depend_on_the_speed_and_go_on_past_the_path_end():
    at = torch.tensor([5.0, 10.0, 20.0], dtype=torch.float64)
    # 10 m/s and 2 m/s straight ahead (30 m and 6 m long), at rest, and a 45-degree path 3 * 5 m long
    # that then stands still
    plans = torch.cat([straight_plans([10.0, 2.0, 0.0]), torch.zeros(1, 1, 6, 2, dtype=torch.float64)], 1)
    diagonal = torch.tensor([1.0, 1.0], dtype=torch.float64) / 2**0.5
    plans[0, 3] = torch.stack([diagonal * min(5.0 * (k + 1), 15.0) for k in range(6)])
    pts = path_points_at(plans, at)
    straight = torch.stack([at, torch.zeros(3, dtype=torch.float64)], -1)
    assert torch.allclose(pts[0, 0], straight) and torch.allclose(pts[0, 1], straight)  # the same path
    assert torch.allclose(pts[0, 2], straight)  # no direction of its own: the ego's heading
    assert torch.allclose(pts[0, 3], at[:, None] * diagonal)  # on along its last direction past 15 m
    # a right-angle path: 10 m ahead then 10 m to the left; at 15 m it is 5 m up the second leg
    corner = torch.tensor([[[[5.0, 0.0], [10.0, 0.0], [10.0, 5.0], [10.0, 10.0], [10.0, 10.0], [10.0, 10.0]]]],
                          dtype=torch.float64)
    assert torch.allclose(path_points_at(corner, torch.tensor([15.0, 25.0], dtype=torch.float64))[0, 0],
                          torch.tensor([[10.0, 5.0], [10.0, 15.0]], dtype=torch.float64))


def test_policy_option_switches_the_selection_and_rejects_an_unknown_one():
    from envs.env import ClosedLoopEnv
    from eval.policies import make_policy

    env = ClosedLoopEnv("merge")
    obs, _ = env.reset(seed=0)
    env.close()
    with pytest.raises(ValueError, match="plan_selection"):
        make_policy("sparsead", plan_selection="safest")
    with pytest.raises(ValueError, match="lane-aware costs"):
        make_policy("sparsead", plan_selection="lane-aware", lane_weight_per_m=-1.0)
    for selection in ("learned", "collision-aware", "lane-aware"):
        policy = make_policy("sparsead", plan_selection=selection)
        policy.reset(0)
        plan = policy.act(obs).waypoints_xy_m
        out = policy.last_output
        assert np.allclose(plan, out.command_plans[0, out.plan_mode[0]].double().numpy(), atol=1e-6)
        if selection == "learned":
            assert int(out.plan_mode[0]) == int(out.command_plan_scores[0].argmax())


def test_the_policy_option_lists_exactly_the_plan_selections():
    import inspect
    import typing

    from sparsead.plan_selection import PLAN_SELECTIONS
    from sparsead.policy import SparseADPolicy

    hint = typing.get_type_hints(SparseADPolicy.__init__)["plan_selection"]
    assert typing.get_args(hint) == PLAN_SELECTIONS
    assert inspect.signature(SparseADPolicy.__init__).parameters["plan_selection"].default == "collision-aware"


def test_the_circle_prefilter_gives_the_box_test_answer_on_every_pair():
    """`boxes_overlap_near` (the rescore's and the env's per-tick test) skips pairs whose circumscribed circles
    are apart; on random boxes near each other, and on boxes exactly touching end to end and corner to corner,
    it answers as `boxes_overlap` does."""
    from envs.geometry import boxes_overlap
    from envs.geometry import boxes_overlap_near as _overlaps

    rng = np.random.default_rng(0)
    n = 4000
    a = np.stack([rng.uniform(-8, 8, n), rng.uniform(-8, 8, n), rng.uniform(-np.pi, np.pi, n),
                  rng.uniform(1, 6, n), rng.uniform(0.5, 2.5, n)], -1)
    b = np.stack([rng.uniform(-8, 8, n), rng.uniform(-8, 8, n), rng.uniform(-np.pi, np.pi, n),
                  rng.uniform(1, 6, n), rng.uniform(0.5, 2.5, n)], -1)
    touching = np.array([[0.0, 0.0, 0.0, 4.0, 2.0], [4.0, 0.0, 0.0, 4.0, 2.0],  # end to end
                         [0.0, 0.0, 0.0, 4.0, 2.0], [4.0, 2.0, 0.0, 4.0, 2.0]])  # corner to corner
    a = np.concatenate([a, touching[0::2]])
    b = np.concatenate([b, touching[1::2]])
    expected = boxes_overlap(a, b)
    assert expected[-2:].all() and 0 < expected.sum() < len(expected)
    np.testing.assert_array_equal(_overlaps(a, b), expected)
    # broadcast as the rescore calls it: (K, 1, P, 5) plans against (1, N, P, 5) agents
    np.testing.assert_array_equal(_overlaps(a[:6, None, None], b[None, :50, None]),
                                  boxes_overlap(a[:6, None, None], b[None, :50, None]))
