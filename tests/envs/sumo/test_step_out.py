"""The scripted step-out (`params.step_out`, the critical suite's occluded pedestrian) against real libsumo:
it fires on the first tick the ego's time to reach the waiting pedestrian is at most the drawn value, the
pedestrian then walks straight across at the drawn speed, and the record carries the draw and the onset."""

import math

import numpy as np
import pytest

from envs.scene import AgentClass
from envs.sumo.backend import SumoBackend, libsumo
from envs.sumo.demand import STEP_OUT_ID
from scenarios.catalog import get_scenario
from scenarios.spec import ScenarioError, ScenarioSpec
from scenarios.sumo_params import SumoParams


@pytest.mark.parametrize("seed", [0, 7])
def test_the_step_out_fires_at_the_drawn_time_to_the_ego_and_walks_at_the_drawn_speed(seed):
    spec = get_scenario("sumo-occluded-pedestrian")
    draw = SumoParams.from_spec(spec).step_out.draw(seed)
    b = SumoBackend(spec)
    try:
        b.reset(seed)
        assert b.scenario_parameters() == {**draw, "onset_at_s": None, "distance_at_onset_m": None,
                                           "ego_speed_at_onset_mps": None}
        waiting = b._step_out_xy
        ratios, fired_at = [], None
        for tick in range(150):
            b.set_ego_control(0.0, 0.0)  # constant velocity
            b.tick()
            e = b.ego_state()
            front = np.array([e.x_m + 0.5 * e.length_m * math.cos(e.yaw_rad), e.y_m + 0.5 * e.length_m * math.sin(e.yaw_rad)])
            ratios.append(float(np.linalg.norm(waiting - front)) / e.speed_mps)
            if fired_at is None and b.scenario_parameters()["onset_at_s"] is not None:
                fired_at = tick
                break
        assert fired_at is not None and fired_at > 0
        params = b.scenario_parameters()
        assert ratios[-1] <= draw["time_to_ego_s"] < ratios[-2]  # the first tick at or under the drawn time
        assert params["distance_at_onset_m"] / params["ego_speed_at_onset_mps"] == pytest.approx(ratios[-1])
        track = []
        for _ in range(12):
            b.set_ego_control(-6.0, 0.0)  # brake: the pedestrian is not run over, it walks on
            b.tick()
            a = b.agents()
            mine = [box for i, box in zip(a.ids, a.boxes) if b.sumo_id_of(int(i)) == STEP_OUT_ID]
            if mine:
                assert a.classes[[b.sumo_id_of(int(i)) for i in a.ids].index(STEP_OUT_ID)] == AgentClass.PEDESTRIAN
                track.append(mine[0][:2].copy())
        # from its second frame in the scene (the first is where SUMO inserted it, before it is walked)
        track = track[1:]
        steps = np.linalg.norm(np.diff(np.array(track), axis=0), axis=1)
        assert len(steps) >= 7
        assert steps == pytest.approx(draw["walking_speed_mps"] * b.sim_dt_s, abs=1e-3)  # straight, at its speed
        assert np.ptp(np.array(track)[:, 0]) < 1e-3  # straight across the street (north)
        assert libsumo().person.getTypeID(STEP_OUT_ID) == "step_out_type"
    finally:
        b.close()


def test_the_draw_follows_the_seed_within_the_ranges():
    event = SumoParams.from_spec(get_scenario("sumo-occluded-pedestrian")).step_out
    draws = [event.draw(seed) for seed in range(50)]
    assert draws[3] == event.draw(3)
    for name in ("time_to_ego_s", "walking_speed_mps"):
        low, high = getattr(event, name)
        values = [d[name] for d in draws]
        assert low <= min(values) and max(values) <= high and max(values) - min(values) > 0.5 * (high - low)


@pytest.mark.parametrize(
    "change,field",
    [
        ({"time_to_ego_s": [3.0]}, "params.step_out.time_to_ego_s"),
        ({"time_to_ego_s": [3.0, 2.0]}, "params.step_out.time_to_ego_s"),
        ({"walking_speed_mps": [1.0, 50.0]}, "params.step_out.walking_speed_mps[1]"),
        ({"from_edge": "nowhere"}, "params.step_out.from_edge"),
        ({"bogus": 1}, "params.step_out.bogus"),
    ],
)
def test_malformed_step_out_names_the_field(change, field):
    spec = get_scenario("sumo-occluded-pedestrian")
    params = {**spec.params, "step_out": {**spec.params["step_out"], **change}}
    with pytest.raises(ScenarioError) as info:
        SumoParams.from_spec(ScenarioSpec(name="s", family="f", simulator="sumo", duration_s=5.0, params=params,
                                          source="t.toml"))
    assert info.value.field_name == field
