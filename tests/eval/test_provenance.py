"""The software record of a run: real installed versions, the code's revision, and a refused mix."""

import json
import re

import numpy as np
import torch

from eval.cli import main
from eval.provenance import (NOT_INSTALLED, RESULT_PACKAGES, claim_software, code_revision, package_versions,
                             software_conflict)
from eval.store import SOFTWARE_FILE


def test_package_versions_are_the_installed_ones():
    versions = package_versions()
    assert tuple(versions) == RESULT_PACKAGES
    assert versions["torch"] == torch.__version__ and versions["numpy"] == np.__version__
    assert package_versions(("no-such-distribution-here",)) == {"no-such-distribution-here": NOT_INSTALLED}


def test_code_revision_is_a_commit_in_a_checkout_and_unknown_outside(tmp_path):
    assert re.fullmatch(r"[0-9a-f]{40}(\+modified)?", code_revision())
    assert code_revision(tmp_path) == "unknown"


def test_software_conflict_names_each_changed_package(tmp_path):
    now = {"libsumo": "1.28.0", "torch": "2.13.0"}
    assert software_conflict(tmp_path, now) is None  # nothing recorded: nothing to mix with
    claim_software(tmp_path, now)
    assert software_conflict(tmp_path, now) is None
    claim_software(tmp_path, {"libsumo": "9.9"})  # a record is kept, never overwritten
    assert json.loads((tmp_path / SOFTWARE_FILE).read_text())["packages"] == now
    conflict = software_conflict(tmp_path, {"libsumo": "1.29.0", "torch": "2.13.0", "shapely": "2.2"})
    assert conflict == f"{tmp_path} holds results made with other package versions (libsumo 1.28.0 there, 1.29.0 now)"
    (tmp_path / SOFTWARE_FILE).write_text("{not json")
    assert "is unreadable" in software_conflict(tmp_path, now)


def test_a_run_records_its_software_and_refuses_to_resume_with_other_versions(tmp_path, capsys):
    suite = tmp_path / "s.toml"
    suite.write_text('[suite]\nname = "t"\nscenarios = ["merge"]\nseeds = [0]\n')
    out = tmp_path / "run"
    args = ["run", "--suite", str(suite), "--policy", "brake", "--out", str(out), "--workers", "1"]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["software"]["packages"] == package_versions()
    assert summary["software"]["code_revision"] == code_revision()
    record = out / SOFTWARE_FILE
    assert json.loads(record.read_text())["packages"] == package_versions()

    older = {**package_versions(), "highway-env": "1.8"}
    record.write_text(json.dumps({"packages": older}))
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "highway-env 1.8 there" in err and "--fresh" in err
    assert main([*args, "--fresh"]) == 0  # starts over, and records this run's versions
    assert json.loads(record.read_text())["packages"] == package_versions()


def test_expert_logs_of_other_versions_are_refused_before_anything_runs(tmp_path, capsys):
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / SOFTWARE_FILE).write_text(json.dumps({"packages": {**package_versions(), "libsumo": "1.0"}}))
    out = tmp_path / "run"
    assert main(["run", "--suite", "smoke", "--policy", "brake", "--agents", "non-reactive", "--expert-logs",
                 str(logs), "--out", str(out), "--fresh"]) == 2  # --fresh does not reach the expert logs
    err = capsys.readouterr().err
    assert f"{logs} holds results made with other package versions (libsumo 1.0 there" in err
    assert "remove that directory" in err and not (out / "episodes").exists()


def test_scenario_fingerprints_follow_what_decides_the_episodes(tmp_path, monkeypatch):
    import dataclasses
    import shutil

    import scenarios.sumo_params
    from eval.provenance import scenario_fingerprint
    from scenarios.catalog import get_scenario

    merge = get_scenario("merge")
    assert scenario_fingerprint(merge) == scenario_fingerprint(dataclasses.replace(merge, source="elsewhere.toml",
                                                                                   description="other words"))
    assert scenario_fingerprint(merge) != scenario_fingerprint(dataclasses.replace(merge, duration_s=11.0))
    sumo = get_scenario("sumo-crossing")
    busier = dict(sumo.params, max_vehicles=301)
    assert scenario_fingerprint(sumo) != scenario_fingerprint(dataclasses.replace(sumo, params=busier))
    # the network's sources are part of it: the same spec on a changed copy of its network differs
    shutil.copytree(scenarios.sumo_params.NETWORKS_DIR / "urban_crossing", tmp_path / "urban_crossing")
    monkeypatch.setattr(scenarios.sumo_params, "NETWORKS_DIR", tmp_path)
    same = scenario_fingerprint(sumo)
    nodes = tmp_path / "urban_crossing" / "street.nod.xml"
    nodes.write_text(nodes.read_text().replace('radius="6.0"', 'radius="5.0"'))
    assert scenario_fingerprint(sumo) != same


def test_a_run_refuses_to_resume_onto_episodes_of_a_changed_scenario(tmp_path, capsys):
    from eval.store import SCENARIOS_FILE

    suite = tmp_path / "s.toml"
    suite.write_text('[suite]\nname = "t"\nscenarios = ["merge"]\nseeds = [0]\n')
    out = tmp_path / "run"
    args = ["run", "--suite", str(suite), "--policy", "brake", "--out", str(out), "--workers", "1"]
    assert main(args) == 0
    record = out / SCENARIOS_FILE
    fingerprints = json.loads(record.read_text())["scenarios"]
    assert set(fingerprints) == {"merge"} and len(fingerprints["merge"]) == 64
    assert main(args) == 0  # unchanged: resumes (nothing to run)
    record.write_text(json.dumps({"scenarios": {"merge": "0" * 64}}))  # as if merge.toml had changed since
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "holds episodes of merge made before the scenario file or its network changed" in err and "--fresh" in err
    assert main([*args, "--fresh"]) == 0
    assert json.loads(record.read_text())["scenarios"] == fingerprints
