"""Flow rates drawn per seed (`vehicles_per_hour = [low, high]`, the unprotected left's oncoming stream):
each seed draws its own rate inside the range, the routes file and the episode record carry it, and a
malformed range names its field."""

import re

import numpy as np
import pytest

from scenarios.catalog import get_scenario
from scenarios.spec import ScenarioError, ScenarioSpec
from scenarios.sumo_params import SumoParams, flow_rates_per_hour

pytest.importorskip("gymnasium")


def _spec(rate) -> ScenarioSpec:
    params = {"network": "permissive_cross", "ego_route": ["W_in", "N_out"], "ego_depart_lane": 1,
              "flows": [{"route": ["E_in", "W_out"], "vehicles_per_hour": rate},
                        {"route": ["N_in", "S_out"], "vehicles_per_hour": 300.0}]}
    return ScenarioSpec(name="r", family="f", simulator="sumo", duration_s=5.0, params=params, source="t.toml")


def test_each_seed_draws_its_rate_inside_the_range_and_fixed_rates_stay():
    params = SumoParams.from_spec(_spec([600.0, 1200.0]))
    assert params.draws_flow_rates and not SumoParams.from_spec(_spec(900.0)).draws_flow_rates
    rates = np.array([params.flow_rates_per_hour(seed) for seed in range(200)])
    assert (rates[:, 1] == 300.0).all()
    assert 600.0 <= rates[:, 0].min() and rates[:, 0].max() <= 1200.0 and rates[:, 0].std() > 100.0
    assert params.flow_rates_per_hour(7) == flow_rates_per_hour(params.flows, 7)  # the same draw every time


def test_the_routes_file_and_the_record_carry_the_seeds_rate():
    from envs.env import ClosedLoopEnv
    from envs.sumo.demand import routes_xml

    spec = get_scenario("sumo-unprotected-left")
    params = SumoParams.from_spec(spec)
    drawn = [i for i, f in enumerate(params.flows) if isinstance(f.vehicles_per_hour, tuple)]
    assert drawn == [0]
    env = ClosedLoopEnv(spec)
    try:
        for seed in (0, 1):
            env.reset(seed=seed)
            backend = env.unwrapped.backend
            rates = params.flow_rates_per_hour(seed)
            assert backend.scenario_parameters()["flow_vehicles_per_hour"] == [round(r, 3) for r in rates]
            written = backend._routes_file.read_text()
            assert written == routes_xml(params, backend._lane_length_m, seed)
            periods = [float(p) for p in re.findall(r'<flow id="flow\d+"[^>]*period="exp\(([0-9.e-]+)\)"', written)]
            np.testing.assert_allclose(np.array(periods) * 3600.0, rates, rtol=1e-8)
    finally:
        env.close()


@pytest.mark.parametrize(
    "rate,field",
    [([600.0], "params.flows[0].vehicles_per_hour"),
     ([1200.0, 600.0], "params.flows[0].vehicles_per_hour"),
     ([0.0, 600.0], "params.flows[0].vehicles_per_hour[0]"),
     ("fast", "params.flows[0].vehicles_per_hour")],
)
def test_malformed_rate_ranges_name_the_field(rate, field):
    with pytest.raises(ScenarioError) as info:
        SumoParams.from_spec(_spec(rate))
    assert info.value.field_name == field
