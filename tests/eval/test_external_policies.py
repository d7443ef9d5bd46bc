"""Policies from outside the repo: an import path `package.module:factory`, and a name an installed
package registers under the `sparsead.policies` entry-point group. The package is written to a
temporary directory exactly as `pip install --target` lays it out (the module and its .dist-info with
`entry_points.txt`), so discovery goes through the real `importlib.metadata`."""

from __future__ import annotations

import json
import sys
import textwrap

import pytest

from eval.cli import main
from eval.policies import (
    UnknownPolicyError,
    installed_policies,
    make_policy,
    parse_policy_option,
    policy_entry,
    resolve_policy_options,
)

PLANNER = '''
    import numpy as np

    from envs.trajectory import PlannedTrajectory


    class StraightPlanner:
        """Straight ahead at a fixed speed (a planner from outside the repo)."""

        name = "straight"
        privileged = False

        def __init__(self, speed_mps: float = 8.0):
            self.speed_mps = speed_mps

        def reset(self, seed):
            pass

        def act(self, observation):
            t = 0.5 * np.arange(1, 7)
            return PlannedTrajectory(np.stack([self.speed_mps * t, np.zeros(6)], axis=1))


    def make(speed_mps: float = 8.0):
        """StraightPlanner by its factory."""
        return StraightPlanner(speed_mps)


    NOT_A_POLICY = 3
'''


def install(site, dist: str, module: str, entry_points: dict[str, str]) -> None:
    (site / f"{module}.py").write_text(textwrap.dedent(PLANNER))
    info = site / f"{dist.replace('-', '_')}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    lines = "".join(f"{name} = {value}\n" for name, value in entry_points.items())
    (info / "entry_points.txt").write_text(f"[sparsead.policies]\n{lines}")
    (info / "RECORD").write_text("")


@pytest.fixture
def site(tmp_path, monkeypatch):
    site = tmp_path / "site"
    site.mkdir()
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv("PYTHONPATH", str(site))  # for the run's worker processes
    policy_entry.cache_clear()
    installed_policies.cache_clear()
    yield site
    policy_entry.cache_clear()
    installed_policies.cache_clear()
    for name in [m for m in sys.modules if m.startswith("ext_planner")]:
        del sys.modules[name]


def test_an_installed_package_registers_a_policy_by_name(site):
    install(site, "ext-planner", "ext_planner", {"straight-8": "ext_planner:make"})
    entry = policy_entry("straight-8")
    assert entry.source == "ext-planner (ext_planner:make)"
    assert entry.description == "StraightPlanner by its factory." and entry.privileged is False
    policy = make_policy("straight-8", **dict(resolve_policy_options("straight-8", {"speed_mps": "5"})))
    assert policy.speed_mps == 5.0  # typed by the factory's hint: a float, not the text "5"


def test_an_import_path_names_a_factory_or_a_policy_class(site):
    install(site, "ext-planner", "ext_planner", {})
    assert policy_entry("ext_planner:make").source == "ext_planner:make"
    entry = policy_entry("ext_planner:StraightPlanner")  # a class: its __init__'s parameters are the options
    assert set(entry.options()) == {"speed_mps"}
    assert parse_policy_option("ext_planner:StraightPlanner:speed_mps=3") == ("ext_planner:StraightPlanner", "speed_mps", "3")
    assert make_policy("ext_planner:StraightPlanner", speed_mps=3.0).speed_mps == 3.0


@pytest.mark.parametrize(
    "name, message",
    [
        ("no_such_module:make", "cannot import 'no_such_module'"),
        ("ext_planner:nope", "module 'ext_planner' has no 'nope'"),
        ("ext_planner:NOT_A_POLICY", "is not a policy factory"),
        ("ext_planner:", "an import path is package.module:factory"),
        ("no-such-policy", "unknown policy 'no-such-policy'; built in: expert"),
    ],
)
def test_a_bad_policy_name_is_one_line_naming_it(site, name, message):
    install(site, "ext-planner", "ext_planner", {})
    with pytest.raises(UnknownPolicyError, match=message.replace("(", r"\(")) as err:
        policy_entry(name)
    assert "\n" not in str(err.value)


def test_a_name_claimed_twice_is_refused_naming_both(site, capsys):
    install(site, "ext-planner", "ext_planner", {"sparsead": "ext_planner:make"})
    with pytest.raises(UnknownPolicyError, match=r"'sparsead' is built in and also registered by ext-planner"):
        policy_entry("sparsead")
    assert main(["run", "--suite", "smoke", "--policy", "sparsead", "--seeds", "0"]) == 2
    assert "run theirs by its import path ext_planner:make" in capsys.readouterr().err


def test_policies_from_outside_run_through_the_cli_and_list_where_they_come_from(site, tmp_path, capsys,
                                                                                  monkeypatch):
    install(site, "ext-planner", "ext_planner", {"straight-8": "ext_planner:make"})
    suite = tmp_path / "one.toml"
    suite.write_text('[suite]\nname = "one"\ndescription = "d"\nscenarios = ["merge"]\nseeds = [0]\n')
    out = tmp_path / "run"
    args = ["run", "--suite", str(suite), "--policy", "straight-8,ext_planner:StraightPlanner", "--workers", "1",
            "--out", str(out), "--policy-option", "ext_planner:StraightPlanner:speed_mps=6"]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    ok = {(e["policy"], e["status"]) for e in summary["episodes"]}
    assert {("straight-8", "ok"), ("ext_planner:StraightPlanner", "ok")} <= ok
    options = json.loads((out / "policy_options.json").read_text())["policies"]
    assert options["ext_planner:StraightPlanner"] == {"speed_mps": 6.0}
    assert options["straight-8"] == {"speed_mps": 8.0}
    capsys.readouterr()
    monkeypatch.setenv("COLUMNS", "200")  # one table row per line
    assert main(["list"]) == 0
    rows = {line.split("│")[1].strip(): line.split("│")[2].strip()
            for line in capsys.readouterr().out.splitlines() if line.count("│") == 4}
    assert rows["straight-8"] == "ext-planner (ext_planner:make)" and rows["sparsead"] == "built in"


def test_the_privileged_flag_is_the_policy_class_own():
    """One place: each entry reads `privileged` from the class it builds, never from the registry."""
    from eval.policies import POLICIES, register_object, unregister_object
    from eval.policies.expert import ExpertPolicy

    assert ExpertPolicy.privileged is True and POLICIES["expert"].privileged is True
    assert tuple(POLICIES["expert"])[2] is True  # the old tuple form agrees
    assert [n for n, e in POLICIES.items() if e.privileged] == ["expert"]

    class Peeking:
        name, privileged = "peeking", True

        def reset(self, seed):
            pass

    register_object("peeking-object", Peeking())
    try:
        assert policy_entry("peeking-object").privileged is True
    finally:
        unregister_object("peeking-object")
