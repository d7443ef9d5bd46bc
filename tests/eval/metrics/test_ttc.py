
import numpy as np
import pytest

from envs.geometry import boxes_overlap
from eval.metrics.closed_loop import TimeToCollision
from eval.metrics.closed_loop.common import is_behind
from tests.eval.metrics.log_builder import make_log, moving_agent, straight_ego


def head_on_log(gap_m, num_ticks=1, ego_speed_mps=10.0):
    """Ego front at x = 2 + travel, oncoming car (4 m, facing -x) `gap_m` ahead, closing at 20 m/s."""
    ego_xy, speed = straight_ego(0.0, ego_speed_mps, num_ticks)
    oncoming = moving_agent(2.0 + gap_m + 2.0, 0.0, num_ticks, yaw_rad=np.pi, velocity_xy_mps=(-10.0, 0.0))
    return make_log(ego_xy, speed, agents=(oncoming,))


def test_head_on_20mps_from_15m():
    # Contact at 0.75 s; the 0.1 s steps see the gap at 1 m at 0.7 s and -1 m at 0.8 s.
    result = TimeToCollision().compute(head_on_log(15.0))
    assert result.min_ttc_s == pytest.approx(0.8)
    assert result.ttc_within_bound == 0.0


def test_head_on_ttc_per_tick_shrinks():
    result = TimeToCollision().compute(head_on_log(15.0, num_ticks=3))  # gaps 15, 13, 11 m
    np.testing.assert_allclose(result.ttc_s_per_tick, [0.8, 0.7, 0.6])


@pytest.mark.parametrize("gap_m, ttc_s, within", [(19.0, 1.0, 1.0), (17.0, 0.9, 0.0), (16.0, 0.8, 0.0)])
def test_bound_on_the_step_grid(gap_m, ttc_s, within):
    # 19 m: contact at 0.95 s, first step after it is 1.0 s; 16 m: exact touch at 0.8 s counts.
    result = TimeToCollision().compute(head_on_log(gap_m))
    assert result.min_ttc_s == pytest.approx(ttc_s) and result.ttc_within_bound == within


def test_beyond_horizon_is_inf():
    assert TimeToCollision().compute(head_on_log(61.0)).min_ttc_s == np.inf  # contact at 3.05 s


def test_stopped_ego_behind_agent_and_overlapping_agent_are_skipped():
    stopped = TimeToCollision().compute(head_on_log(5.0, ego_speed_mps=0.0))  # agent alone closes in 0.5 s
    assert stopped.min_ttc_s == np.inf and stopped.ttc_within_bound == 1.0
    ego_xy, speed = straight_ego(0.0, 5.0, 1)
    chaser = moving_agent(-5.0, 0.0, 1, velocity_xy_mps=(20.0, 0.0))  # would hit from behind in 0.1 s
    touching = moving_agent(4.0, 0.0, 1, velocity_xy_mps=(0.0, 0.0))  # already in contact
    result = TimeToCollision().compute(make_log(ego_xy, speed, agents=(chaser, touching)))
    assert result.min_ttc_s == np.inf


def test_crossing_agent_uses_its_velocity_vector():
    ego_xy, speed = straight_ego(0.0, 10.0, 1)
    # Agent (yaw 0) sliding towards the ego lane from the left at 5 m/s: its right edge y = 3 - 1 = 2
    # meets the ego left edge y = 1 after 0.2 s, where both x ranges overlap.
    crossing = moving_agent(6.0, 3.0, 1, velocity_xy_mps=(0.0, -5.0))
    result = TimeToCollision().compute(make_log(ego_xy, speed, agents=(crossing,)))
    assert result.min_ttc_s == pytest.approx(0.2)


def brute_force_ttc(log, horizon_steps=30, step_s=0.1):
    ttc = np.full(log.num_ticks, np.inf)
    for t in range(log.num_ticks):
        if abs(log.ego_speed_mps[t]) <= 0.05:
            continue
        ego = log.ego_boxes[t]
        ego_v = log.ego_speed_mps[t] * np.array([np.cos(ego[2]), np.sin(ego[2])])
        for j in range(len(log.agent_ids)):
            agent = log.agent_boxes[t, j]
            if not log.agent_valid[t, j] or boxes_overlap(ego, agent) or is_behind(ego, agent[:2]):
                continue
            for k in range(1, horizon_steps + 1):
                e, a = ego.copy(), agent.copy()
                e[:2] += ego_v * k * step_s
                a[:2] += log.agent_velocities_xy_mps[t, j] * k * step_s
                if boxes_overlap(e, a):
                    ttc[t] = min(ttc[t], k * step_s)
                    break
    return ttc


def random_traffic_log(num_ticks, num_agents, seed):
    """Ego at 8 m/s among randomly placed and headed constant-velocity agents, some ticks invalid."""
    rng = np.random.default_rng(seed)
    ego_xy, speed = straight_ego(0.0, 8.0, num_ticks)
    agents = tuple(
        moving_agent(
            rng.uniform(-10, 35), rng.uniform(-6, 6), num_ticks, rng.uniform(-np.pi, np.pi),
            tuple(rng.uniform(-12, 12, 2)),
        )
        for _ in range(num_agents)
    )
    for agent in agents:
        agent.valid = rng.random(num_ticks) > 0.2
    return make_log(ego_xy, speed, agents=agents)


def test_vectorised_matches_brute_force_on_random_traffic():
    log = random_traffic_log(num_ticks=12, num_agents=10, seed=2)
    result = TimeToCollision().compute(log)
    expected = brute_force_ttc(log)
    assert 3 <= np.isfinite(expected).sum() < log.num_ticks  # conflicts on some ticks, not all
    np.testing.assert_allclose(result.ttc_s_per_tick, expected)
