import numpy as np
import pytest

from eval.metrics.closed_loop import compute_closed_loop_metrics
from eval.metrics.closed_loop.low_ttc import LowTtcExposure
from eval.summary import summarize
from tests.eval.metrics.log_builder import make_log, moving_agent, straight_ego


def head_on_log(gap_m, num_ticks):
    """Ego front at x = 2 + travel, an oncoming car `gap_m` ahead closing at 20 m/s: 2 m per 0.1 s tick."""
    ego_xy, speed = straight_ego(0.0, 10.0, num_ticks)
    oncoming = moving_agent(2.0 + gap_m + 2.0, 0.0, num_ticks, yaw_rad=np.pi, velocity_xy_mps=(-10.0, 0.0))
    return make_log(ego_xy, speed, agents=(oncoming,))


def test_half_the_ticks_under_one_second():
    # Gaps 21, 19, 17, 15 m -> contact at 1.05, 0.95, 0.85, 0.75 s -> TTC on the 0.1 s grid 1.1, 1.0, 0.9,
    # 0.8 s: two of four ticks strictly under 1 s (1.0 s itself is not).
    assert LowTtcExposure().compute(head_on_log(21.0, 4)) == {"low_ttc_tick_fraction": pytest.approx(0.5)}


def test_empty_scene_and_stopped_ego_are_never_low():
    ego_xy, speed = straight_ego(0.0, 10.0, 5)
    assert LowTtcExposure().compute(make_log(ego_xy, speed))["low_ttc_tick_fraction"] == 0.0
    ego_xy, speed = straight_ego(0.0, 0.0, 3)
    close = moving_agent(8.0, 0.0, 3, yaw_rad=np.pi, velocity_xy_mps=(-10.0, 0.0))
    assert LowTtcExposure().compute(make_log(ego_xy, speed, agents=(close,)))["low_ttc_tick_fraction"] == 0.0


def test_it_reaches_the_record_and_the_summary():
    record = compute_closed_loop_metrics(head_on_log(21.0, 4), None)
    assert record["low_ttc_tick_fraction"] == pytest.approx(0.5)
    rows = [{"policy": "p", "family": "f", "status": "ok", "agents": "reactive", "seed": s, "scenario": "x",
             **record, "low_ttc_tick_fraction": v} for s, v in enumerate((0.5, 0.25))]
    assert summarize(rows)["per_policy"]["p"]["low_ttc_tick_fraction"] == pytest.approx(0.375)
