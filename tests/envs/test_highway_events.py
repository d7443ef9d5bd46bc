"""Scripted safety-critical events in real highway-env episodes: the drawn event is the one that happens."""

import dataclasses
import json

import numpy as np

from envs.env import ClosedLoopEnv
from eval.cli import main
from eval.metrics.closed_loop import compute_closed_loop_metrics
from eval.policies import make_policy
from eval.rollout import rollout
from scenarios.catalog import get_scenario


def _event_run(scenario: str, seed: int, seconds: float, policy: str):
    env = ClosedLoopEnv(dataclasses.replace(get_scenario(scenario), duration_s=seconds))
    result = rollout(env, make_policy(policy), seed)
    assert result.log is not None, result.error
    car = env.backend._event_car
    log = result.log
    slot = int(np.flatnonzero(log.agent_ids == car._sparsead_id)[0])
    speeds = np.linalg.norm(log.agent_velocities_xy_mps[:, slot], axis=1)
    return env.backend.scenario_parameters(), log, slot, speeds


def test_the_lead_car_brakes_at_the_drawn_rate_to_a_stop():
    params, log, slot, speeds = _event_run("lead-brake", 104, 9.0, "expert")
    onset_tick = round(params["onset_at_s"] / log.dt_s)
    assert abs(params["onset_at_s"] - params["onset_s"]) <= log.dt_s  # at the drawn onset, to the tick
    assert params["gap_at_onset_m"] > 0 and params["ego_speed_at_onset_mps"] > 15.0
    braking = -np.diff(speeds[onset_tick:]) / log.dt_s
    moving = speeds[onset_tick + 1:] > 0.0
    assert moving.sum() >= 5  # it brakes for a while (3 s at 5 m/s^2 from 20 m/s) before it stands
    # The rate it was drawn while it moves (the tick it stops sheds what speed is left), then it stands.
    np.testing.assert_allclose(braking[moving], params["deceleration_mps2"], atol=1e-6)
    assert speeds[-1] == 0.0 and (speeds >= 0.0).all()
    assert compute_closed_loop_metrics(log, None)["collisions_at_fault"] == 0  # the expert stops behind it


def test_the_stop_and_go_car_brakes_to_the_low_speed_and_speeds_up_again():
    params, log, slot, speeds = _event_run("stop-and-go", 100, 25.0, "expert")
    onset_tick = round(params["onset_at_s"] / log.dt_s)
    after = speeds[onset_tick:]
    accel = np.diff(after) / log.dt_s
    low_tick = int(np.argmin(after))
    assert abs(after[low_tick] - params["low_speed_mps"]) < 1e-6  # down to its low speed, not below
    np.testing.assert_allclose(-accel[: low_tick - 1], params["deceleration_mps2"], atol=1e-6)
    back = low_tick + int(np.argmax(after[low_tick:] >= after[0] - 1e-6))  # up again to its speed at the onset
    assert back > low_tick + 1
    np.testing.assert_allclose(accel[low_tick + 1 : back - 1], params["acceleration_mps2"], atol=1e-6)
    assert (accel[back + 1 :] < 0).any()  # and the next wave begins
    assert compute_closed_loop_metrics(log, None)["collisions_at_fault"] == 0


def test_the_stopped_car_is_a_static_agent_at_the_drawn_gap_and_the_expert_stops_behind_it():
    from envs.scene import AgentClass

    env = ClosedLoopEnv(get_scenario("stopped-car"))
    result = rollout(env, make_policy("expert"), 102)
    assert result.log is not None, result.error
    log, params = result.log, env.backend.scenario_parameters()
    slot = int(np.flatnonzero(log.agent_ids == env.backend._event_car.obstacle._sparsead_id)[0])
    assert log.agent_classes[slot] == AgentClass.STATIC and log.agent_valid[:, slot].all()
    assert (log.agent_boxes[:, slot, :3] == log.agent_boxes[0, slot, :3]).all()  # it never moves
    assert abs(log.ego_speed_mps[0] - params["ego_speed_mps"]) < 1e-9
    gap0 = log.agent_boxes[0, slot, 0] - log.ego_boxes[0, 0] - (log.agent_boxes[0, slot, 3] + log.ego_boxes[0, 3]) / 2
    assert abs(gap0 - params["gap_m"]) < 1e-6 and params["gap_at_onset_m"] == round(params["gap_m"], 3)
    metrics = compute_closed_loop_metrics(log, None)
    assert metrics["collisions_total"] == 0 and log.ego_speed_mps[-1] < 0.1  # standing behind it at the end


def test_the_cut_in_starts_at_the_drawn_gap_and_closing_speed_and_ends_in_the_ego_lane():
    params, log, slot, speeds = _event_run("cut-in", 101, 9.0, "expert")
    closing = params["closing_speed_at_onset_mps"]
    assert params["gap_m"] - closing * log.dt_s - 0.05 <= params["gap_at_onset_m"] <= params["gap_m"] + 0.05
    assert abs(closing - params["relative_speed_mps"]) < 0.3
    onset_tick = round(params["onset_at_s"] / log.dt_s)
    lateral = log.agent_boxes[:, slot, 1] - log.ego_boxes[:, 1]  # a straight road along x
    assert abs(lateral[onset_tick]) > 3.0  # a lane over when it starts
    assert abs(lateral[-1]) < 0.5 and compute_closed_loop_metrics(log, None)["collisions_at_fault"] == 0


def test_event_parameters_and_tags_reach_the_records_and_the_summary(tmp_path, capsys):
    suite = tmp_path / "s.toml"
    suite.write_text('[suite]\nname = "t"\nscenarios = ["lead-brake"]\nseeds = [2]\n')
    out = tmp_path / "run"
    assert main(["run", "--suite", str(suite), "--policy", "constant-velocity", "--out", str(out),
                 "--agents", "reactive,non-reactive", "--workers", "1"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    records = {(e["policy"], e["agents"]): e for e in summary["episodes"]}
    reactive = records[("constant-velocity", "reactive")]
    params = json.loads(reactive["scenario_parameters"])
    drawn = get_scenario("lead-brake")
    from scenarios.highway_params import HighwayParams

    assert {k: params[k] for k in ("kind", "onset_s", "gap_m", "deceleration_mps2")} == \
        HighwayParams.from_spec(drawn).event.draw(2)
    assert params["gap_at_onset_m"] is not None and reactive["tags"] == "critical,lead_brake"
    assert reactive["collisions_at_fault"] == 1  # constant velocity runs into the braking car
    # Non-reactive: the event is replayed from the expert's log, where it was measured.
    replayed = json.loads(records[("constant-velocity", "non-reactive")]["scenario_parameters"])
    assert replayed["gap_m"] == params["gap_m"] and replayed["gap_at_onset_m"] is None
    tags = summary["per_tag"]["constant-velocity"]
    assert set(tags) == {"critical", "lead_brake"} and tags["lead_brake"]["episodes"] == 1
    assert tags["lead_brake"]["episode_score"] == summary["per_policy"]["constant-velocity"]["episode_score"]
    assert "#lead_brake" in capsys.readouterr().out
