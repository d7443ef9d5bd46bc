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
