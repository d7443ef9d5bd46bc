import pytest

from scenarios.catalog import all_scenarios, load_suite, suite_names
from scenarios.spec import ScenarioError, load_scenario

GOOD = """
[scenario]
name = "t"
family = "highway"
simulator = "highway-env"
duration_s = 5.0

[params]
layout = "highway"
config = { vehicles_count = 3 }
"""


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_good_file_loads(tmp_path):
    spec = load_scenario(write(tmp_path, GOOD))
    assert spec.family == "highway" and spec.params["config"]["vehicles_count"] == 3
    assert spec.ticks_per_plan == 5


@pytest.mark.parametrize(
    "old, new, field",
    [
        ('duration_s = 5.0', 'duration_s = "long"', "scenario.duration_s"),
        ('simulator = "highway-env"', 'simulator = "carla"', "scenario.simulator"),
        ('layout = "highway"', 'layout = "moon"', "params.layout"),
        ("vehicles_count = 3", "vehicles_count = -3", "params.config.vehicles_count"),
        ("vehicles_count = 3", "lanes = 3", "params.config.lanes"),
        ('family = "highway"', 'family = "highway"\nspeed = 3', "scenario.speed"),
        ('duration_s = 5.0', 'duration_s = 5.0\nsim_hz = 10\nplan_hz = 3', "scenario.plan_hz"),
    ],
)
def test_malformed_file_names_file_and_field(tmp_path, old, new, field):
    path = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert err.value.field_name == field
    assert str(path) in message and f"'{field}'" in message and "\n" not in message


def test_syntax_error_names_file(tmp_path):
    path = write(tmp_path, GOOD + "\n[[[")
    with pytest.raises(ScenarioError, match=str(path)):
        load_scenario(path)


def test_shipped_scenarios_and_suites_load():
    specs = all_scenarios()
    assert {"highway", "merge", "roundabout", "intersection"} <= {s.family for s in specs.values()}
    for name in suite_names():
        suite = load_suite(name)
        assert all(s in specs for s in suite.scenarios)
    assert len(load_suite("default").seeds) >= 5


def test_suite_with_unknown_scenario(tmp_path):
    path = write(tmp_path, '[suite]\nscenarios = ["merge", "atlantis"]\nseeds = [0]\n', "bad.toml")
    with pytest.raises(ScenarioError, match=r"suite\.scenarios\[1\]"):
        load_suite(path)


@pytest.mark.parametrize(
    "old, new, field, allowed",
    [
        ("duration_s = 5.0", "duration_s = 5.0\nsim_hz = inf", "scenario.sim_hz", "[10, 100] Hz"),  # was an OverflowError
        ("duration_s = 5.0", "duration_s = inf", "scenario.duration_s", "[1, 600] s"),  # never ended
        ("duration_s = 5.0", "duration_s = nan", "scenario.duration_s", "[1, 600] s"),
        ("duration_s = 5.0", "duration_s = 1.5\nplan_hz = 0.5", "scenario.duration_s", "one plan period (1 / plan_hz = 2 s)"),
        ("duration_s = 5.0", "duration_s = 5.0\nplan_hz = 1e-300", "scenario.plan_hz", "[0.5, 10] Hz"),
        ("duration_s = 5.0", "duration_s = 5.0\nsim_hz = 12.5\nplan_hz = 2.5", "scenario.sim_hz", "whole number of Hz"),
        ("vehicles_count = 3", "vehicles_count = 10000", "params.config.vehicles_count", "an integer in [0, 100] vehicles"),
        ("vehicles_count = 3", "vehicles_count = 3.0", "params.config.vehicles_count", "an integer in"),
        ("vehicles_count = 3", "vehicles_count = true", "params.config.vehicles_count", "an integer in"),
        ("vehicles_count = 3", "vehicles_density = nan", "params.config.vehicles_density", "[0.1, 5]"),
        ("vehicles_count = 3", "lanes_count = 0", "params.config.lanes_count", "an integer in [1, 8] lanes"),
        ("vehicles_count = 3", "lanes_count = 3, initial_lane_id = 3", "params.config.initial_lane_id", "below lanes_count (3)"),
        ('layout = "highway"', 'layout = "highway"\nroute_ahead_m = 1e12', "params.route_ahead_m", "[10, 10000] m"),
        ('layout = "highway"', 'layout = "highway"\nspeed_limit_mps = -inf', "params.speed_limit_mps", "[1, 50] m/s"),
        ('duration_s = 5.0', 'duration_s = 5.0\ndescription = 3', "scenario.description", "must be a string"),
    ],
)
def test_absurd_values_are_refused_with_their_range(tmp_path, old, new, field, allowed):
    path = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert err.value.field_name == field and err.value.source == str(path)
    assert allowed in message and "\n" not in message


def test_intersection_destination_is_one_of_its_exits(tmp_path):
    text = GOOD.replace('layout = "highway"', 'layout = "intersection"').replace(
        "vehicles_count = 3", 'destination = "o9"')
    with pytest.raises(ScenarioError) as err:
        load_scenario(write(tmp_path, text))
    assert err.value.field_name == "params.config.destination"


@pytest.mark.parametrize("seeds, field", [("[0, -1]", "suite.seeds[1]"), ("[2e9]", "suite.seeds[0]"),
                                          ("[99999999999]", "suite.seeds[0]"), ("[true]", "suite.seeds[0]")])
def test_suite_seeds_are_integers_in_range(tmp_path, seeds, field):
    path = write(tmp_path, f'[suite]\nscenarios = ["merge"]\nseeds = {seeds}\n', "bad.toml")
    with pytest.raises(ScenarioError) as err:
        load_suite(path)
    assert err.value.field_name == field and str(path) in str(err.value)


def test_undecodable_file_names_the_file(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(GOOD.replace('"t"', '"caf\xe9"').encode("latin-1"))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert err.value.field_name == "<file>" and str(path) in str(err.value)


EVENT = GOOD.replace("config = { vehicles_count = 3 }", """config = { lanes_count = 3, vehicles_count = 3 }
event = { kind = "cut_in", onset_s = [1.0, 2.0], gap_m = [5.0, 15.0], relative_speed_mps = [0.0, 4.0] }""")


def test_tags_and_an_event_load_and_draw_per_seed_within_their_ranges(tmp_path):
    from scenarios.highway_params import HighwayParams

    spec = load_scenario(write(tmp_path, EVENT.replace('duration_s = 5.0', 'duration_s = 5.0\ntags = ["cut_in", "critical"]')))
    assert spec.tags == ("cut_in", "critical")
    event = HighwayParams.from_spec(spec).event
    draws = [event.draw(seed) for seed in range(40)]
    assert draws == [event.draw(seed) for seed in range(40)]  # same seed, same draw
    for draw in draws:
        assert draw["kind"] == "cut_in" and 1.0 <= draw["onset_s"] <= 2.0 and 5.0 <= draw["gap_m"] <= 15.0
        assert 0.0 <= draw["relative_speed_mps"] <= 4.0
    assert {d["side"] for d in draws} == {"left", "right"} and len({d["gap_m"] for d in draws}) == 40


@pytest.mark.parametrize("old, new, field, problem", [
    ('duration_s = 5.0', 'duration_s = 5.0\ntags = ["Cut In"]', "scenario.tags", "lower-case words"),
    ('duration_s = 5.0', 'duration_s = 5.0\ntags = "cut_in"', "scenario.tags", "a list"),
    ('kind = "cut_in"', 'kind = "meteor"', "params.event.kind", "one of ['lead_brake', 'cut_in', 'stop_and_go', 'stopped_car']"),
    ("gap_m = [5.0, 15.0]", "gap_m = [15.0, 5.0]", "params.event.gap_m", "low must not exceed high"),
    ("gap_m = [5.0, 15.0]", "gap_m = 5.0", "params.event.gap_m", "a [low, high] pair"),
    ("gap_m = [5.0, 15.0]", "gap_m = [5.0, 1e9]", "params.event.gap_m[1]", "[0, 100] m"),
    ("relative_speed_mps", "deceleration_mps2", "params.event.deceleration_mps2", "unknown field for kind 'cut_in'"),
    ("lanes_count = 3", "lanes_count = 1", "params.event", "lanes_count >= 2"),
    ('layout = "highway"', 'layout = "merge"', "params.event", "only for layout 'highway'"),
])
def test_a_malformed_event_or_tag_names_its_field(tmp_path, old, new, field, problem):
    text = EVENT.replace(old, new)
    if 'layout = "merge"' in text:
        text = text.replace("config = { lanes_count = 3, vehicles_count = 3 }\n", "")
    with pytest.raises(ScenarioError) as err:
        load_scenario(write(tmp_path, text))
    assert err.value.field_name == field and problem in str(err.value), str(err.value)
