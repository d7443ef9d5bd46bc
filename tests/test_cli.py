import argparse
import json

import pytest

from eval.cli import main, parse_seeds


def test_parse_seeds():
    assert parse_seeds("1-5") == (1, 2, 3, 4, 5)
    assert parse_seeds("1,4,9") == (1, 4, 9)
    assert parse_seeds("0-2,7,2") == (0, 1, 2, 7)
    for bad in ("a", "5-1", "-3", "1,,2"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_seeds(bad)


def test_list_shows_suites_scenarios_policies(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for word in ("smoke", "default", "intersection", "highway-env", "expert", "constant-velocity", "brake"):
        assert word in out


def test_run_writes_store_and_summary(tmp_path, capsys):
    suite = tmp_path / "s.toml"
    suite.write_text('[suite]\nname = "t"\nscenarios = ["merge"]\nseeds = [0]\n')
    out = tmp_path / "run"
    assert main(["run", "--suite", str(suite), "--policy", "brake", "--out", str(out), "--workers", "1"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert {e["policy"] for e in summary["episodes"]} == {"brake", "expert"}
    assert set(summary["per_policy"]) == {"brake", "expert"}
    assert "metric_choices" in summary and summary["agents"] == ["reactive"]
    brake = next(e for e in summary["episodes"] if e["policy"] == "brake")
    for metric in ("episode_score", "no_at_fault_collision", "progress", "ttc_within_bound", "driving_score"):
        assert metric in brake
    assert "brake" in capsys.readouterr().out


def test_bad_suite_file_gives_one_clear_line(tmp_path, capsys):
    suite = tmp_path / "bad.toml"
    suite.write_text('[suite]\nscenarios = ["merge"]\nseeds = ["zero"]\n')
    assert main(["run", "--suite", str(suite), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "suite.seeds" in err and str(suite) in err
