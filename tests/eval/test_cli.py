import argparse
import enum
import json
import os
import shutil
import subprocess
import sys
import tempfile
import typing
from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from eval.cli import main, parse_policy_options, parse_seeds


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
    assert summary["observation_choices"]["ego_history_at_start"].startswith("empty: ")
    brake = next(e for e in summary["episodes"] if e["policy"] == "brake")
    for metric in ("episode_score", "no_at_fault_collision", "progress", "ttc_within_bound", "driving_score"):
        assert metric in brake
    printed = " ".join(capsys.readouterr().out.split())  # rich wraps long lines to the console's width
    assert "brake" in printed
    # throughput of the invocation, and the peak memory of the process that ran each episode (in-process
    # here, one worker): this test process's, so at least what torch and the simulators take
    t = summary["throughput"]
    assert t["episodes_run"] == 2 and t["workers"] == 1  # brake and its expert reference and t["executor"] == "local"
    assert t["episodes_per_min"] == pytest.approx(120.0 / t["wall_time_s"])
    assert 50.0 < brake["worker_peak_rss_mb"] <= t["worker_peak_rss_mb"] < 64_000
    assert "ran 2 episodes in" in printed and "peak RSS of a worker" in printed
    # a rerun finds everything done: it runs nothing and says nothing of throughput
    assert main(["run", "--suite", str(suite), "--policy", "brake", "--out", str(out), "--workers", "1"]) == 0
    assert json.loads((out / "summary.json").read_text())["throughput"]["episodes_run"] == 0
    assert "ran " not in capsys.readouterr().out


def test_bad_suite_file_gives_one_clear_line(tmp_path, capsys):
    suite = tmp_path / "bad.toml"
    suite.write_text('[suite]\nscenarios = ["merge"]\nseeds = ["zero"]\n')
    assert main(["run", "--suite", str(suite), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "suite.seeds" in err and str(suite) in err


# ------------------------------------------------------------------ --seeds is bounded
# The stated bounds (`--help`): at most 100,000 seeds per --seeds, each below 2**31 (SUMO's C int).
MAX_SEEDS, MAX_SEED = 100_000, 2**31 - 1


def test_the_code_has_the_stated_seed_bounds():
    from eval import cli, runner

    assert (cli.MAX_SEEDS, runner.MAX_SEED) == (MAX_SEEDS, MAX_SEED)


def test_seed_ranges_are_refused_before_they_are_built():
    for absurd in ("0-100000000", "0-1000000", "0-99999,200000-200001"):
        with pytest.raises(argparse.ArgumentTypeError, match="more than 100,000 seeds"):
            parse_seeds(absurd)
    with pytest.raises(argparse.ArgumentTypeError, match="above the largest seed"):
        parse_seeds(str(MAX_SEED + 1))
    for odd in ("1_0", "٣", "+3", "1e3", "0x10", "1--2", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_seeds(odd)
    assert parse_seeds(f" 3 - 5 ,{MAX_SEED}") == (3, 4, 5, MAX_SEED)


SEED_TEXT = st.one_of(
    st.text(alphabet="0123456789-, ", max_size=24),
    st.text(max_size=12),
    st.lists(st.tuples(st.integers(0, 10**13), st.one_of(st.none(), st.integers(0, 10**13))), min_size=1,
             max_size=4).map(lambda parts: ",".join(str(a) if b is None else f"{a}-{b}" for a, b in parts)),
)


@settings(max_examples=400, deadline=None, derandomize=True)
@given(SEED_TEXT)
@example("0-100000000")
@example("99999999999")
@example("1_0")
def test_any_seeds_text_parses_to_bounded_seeds_or_one_clear_error(text):
    try:
        seeds = parse_seeds(text)
    except argparse.ArgumentTypeError as err:
        assert str(err) and "\n" not in str(err)
        return
    assert isinstance(seeds, tuple) and 1 <= len(seeds) <= MAX_SEEDS
    assert all(type(s) is int and 0 <= s <= MAX_SEED for s in seeds)
    assert len(set(seeds)) == len(seeds)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, 2**31 - 60), st.integers(0, 50), st.booleans()), min_size=1, max_size=5))
def test_well_formed_seeds_text_gives_exactly_its_seeds(parts):
    text = ",".join(f"{lo}-{lo + n}" if as_range else str(lo) for lo, n, as_range in parts)
    expected = [s for lo, n, as_range in parts for s in (range(lo, lo + n + 1) if as_range else [lo])]
    assert parse_seeds(text) == tuple(dict.fromkeys(expected))


# ------------------------------------------------------------------ bad input: one line, no store
ONE_MERGE = '[suite]\nname = "one"\nscenarios = ["merge"]\nseeds = [0]\n'
BAD_INPUT = {
    "option-without-equals": (["run", "--policy-option", "sparsead:checkpoint"], ["--policy-option", "KEY=VALUE"]),
    "bogus-agents": (["run", "--agents", "bogus"], ["--agents", "bogus"]),
    "no-agents": (["run", "--agents", ","], ["--agents"]),
    "seeds-100M": (["run", "--seeds", "0-100000000"], ["--seeds", "100,000"]),
    "seeds-1M": (["run", "--seeds", "0-1000000"], ["--seeds", "100,000"]),
    "plan-too-large": (["run", "--seeds", "0-99999", "--policy", "brake"], ["200,000 episodes", "100,000"]),
    "no-policy": (["run", "--policy", ","], ["--policy", "no policy"]),
    "unknown-policy": (["run", "--policy", "brake,nope"], ["--policy", "'nope'", "known"]),
    "negative-workers": (["run", "--workers", "-3"], ["--workers", "-3"]),
    "option-for-a-policy-not-run": (["run", "--policy", "brake", "--policy-option", "brak:x=1"],
                                    ["'brak'", "not in this run"]),
    "unknown-option": (["run", "--policy", "sparsead", "--policy-option", "sparsead:chekpoint=a"],
                       ["chekpoint", "unknown option"]),
    "bad-bool": (["run", "--policy", "sparsead", "--policy-option", "sparsead:untrained=maybe"],
                 ["untrained", "true or false"]),
    "bad-int": (["run", "--policy", "ego-mlp", "--policy-option", "ego-mlp:num_threads=two"], ["num_threads", "integer"]),
    "missing-checkpoint": (["run", "--policy", "sparsead", "--policy-option", "sparsead:checkpoint=/no/such.safetensors"],
                           ["checkpoint", "no such file"]),
    "compare-no-policy": (["compare", "--policies", ","], ["--policies", "no policy"]),
    "compare-zero-workers": (["compare", "--workers", "0"], ["--workers"]),
    "compare-reversed-seeds": (["compare", "--seeds", "5-1"], ["--seeds", "5-1"]),
    "compare-option-without-equals": (["compare", "--policy-option", "sparsead"], ["--policy-option", "KEY=VALUE"]),
    "collect-negative-workers": (["collect", "--workers", "-3"], ["--workers"]),
    "collect-seeds-100M": (["collect", "--train-seeds", "0-100000000"], ["--train-seeds", "100,000"]),
    "collect-bogus-source": (["collect", "--sources", "expert,bogus"], ["--sources", "bogus"]),
    "collect-unknown-driver": (["collect", "--sources", "dagger", "--driver", "nope"], ["--driver", "'nope'"]),
    "collect-checkpoint-for-the-expert": (["collect", "--driver-checkpoint", "x.safetensors"],
                                          ["--driver-checkpoint", "unknown option 'checkpoint'"]),
}


@pytest.mark.parametrize("case", list(BAD_INPUT))
def test_bad_input_gives_one_clear_line_and_leaves_no_store(case, tmp_path, capsys):
    argv, words = BAD_INPUT[case]
    suite, out = tmp_path / "one.toml", tmp_path / "out"
    suite.write_text(ONE_MERGE)
    try:
        code = main([*argv, "--suite", str(suite), "--out", str(out)])
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert code == 2
    assert err.count("\n") == 0 and err.startswith(("error:", "sparsead")), err
    for word in words:
        assert word in err, (word, err)
    assert not out.exists()
    assert "Traceback" not in captured.out + captured.err


def test_absurd_seeds_in_a_suite_file_are_refused(tmp_path, capsys):
    suite = tmp_path / "s.toml"
    suite.write_text('[suite]\nname = "s"\nscenarios = ["merge"]\nseeds = [99999999999]\n')
    assert main(["run", "--suite", str(suite), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "99999999999" in err
    assert not (tmp_path / "r").exists()


# Root writes anywhere, so as root the run becomes nobody (for whom the folder is read-only) once it
# has imported what a run imports first (the interpreter may lie where nobody cannot read).
READ_ONLY_RUN = """
import os, sys
import eval.cli, eval.metrics.closed_loop, eval.policies, eval.runner, eval.store, eval.summary
import rich.console, scenarios.catalog, tqdm
if os.getuid() == 0:
    os.setgid(65534); os.setuid(65534)
sys.exit(eval.cli.main(sys.argv[1:]))
"""


def test_a_read_only_out_is_refused_before_anything_runs():
    # Not pytest's tmp_path: nobody must reach it (pytest's folders are private to their user).
    root = Path(tempfile.mkdtemp(prefix="read-only-out-", dir="/tmp"))
    root.chmod(0o755)
    suite, locked = root / "one.toml", root / "locked"
    suite.write_text(ONE_MERGE)
    suite.chmod(0o644)
    locked.mkdir()
    locked.chmod(0o555)
    try:
        for out in (locked / "run", locked):
            proc = subprocess.run([sys.executable, "-c", READ_ONLY_RUN, "run", "--suite", str(suite), "--policy",
                                   "brake", "--out", str(out), "--workers", "1"], capture_output=True, text=True,
                                  cwd=Path(__file__).resolve().parents[2])
            err = proc.stderr.strip()
            assert proc.returncode == 2, err
            assert err.count("\n") == 0 and "not writable" in err and str(locked) in err
        assert os.listdir(locked) == []
    finally:
        locked.chmod(0o755)
        shutil.rmtree(root)


# ------------------------------------------------------------------ --policy-option values are typed
def test_policy_option_values_are_parsed_against_the_signature():
    from eval.policies import make_policy

    options = parse_policy_options(["sparsead:untrained=false", "sparsead:seed=3", "ego-mlp:num_threads=1",
                                    "sparsead:detection_score_threshold=0.5", "sparsead:config=tiny",
                                    "sparsead:expected_config=none"])
    assert options["sparsead"] == (("config", "tiny"), ("detection_score_threshold", 0.5), ("expected_config", None),
                                   ("seed", 3), ("untrained", False))
    assert options["ego-mlp"] == (("num_threads", 1),)
    assert make_policy("ego-mlp", **dict(options["ego-mlp"])).num_threads == 1
    shipped = str(Path(__file__).resolve().parents[2] / "sparsead" / "checkpoints" / "ego_mlp.safetensors")
    assert parse_policy_options([f"ego-mlp:checkpoint={shipped}"])["ego-mlp"] == (("checkpoint", Path(shipped)),)


class Mode(enum.Enum):
    FAST = "fast"
    SAFE = "safe"


@pytest.mark.parametrize("hint, text, value", [
    (bool, "True", True), (bool, "off", False), (int, "-4", -4), (float, "2.5", 2.5), (str, "cpu", "cpu"),
    (Path, "a/b.safetensors", Path("a/b.safetensors")), (Mode, "SAFE", Mode.SAFE), (Mode, "fast", Mode.FAST),
    (typing.Literal["tiny", "small"], "small", "small"), (typing.Optional[int], "None", None),
    (typing.Optional[int], "7", 7), (typing.Union[float, str], "x", "x"),
])
def test_option_text_parses_to_its_type(hint, text, value):
    from eval.policies import parse_value

    parsed = parse_value(text, hint)
    assert parsed == value and type(parsed) is type(value)


@pytest.mark.parametrize("hint, text, expected", [
    (bool, "maybe", "true or false"), (int, "1.5", "integer"), (float, "inf", "finite"), (float, "x", "number"),
    (Mode, "slow", "FAST, SAFE"), (typing.Literal["tiny", "small"], "huge", "tiny, small"), (Path, "", "path"),
    (typing.Optional[int], "x", "integer or none"),
])
def test_bad_option_text_names_what_was_expected(hint, text, expected):
    from eval.policies import parse_value

    with pytest.raises(ValueError, match=expected):
        parse_value(text, hint)


def test_sparsead_config_choices_are_the_model_configs():
    from eval.policies import SparseADConfigName
    from sparsead.config import CONFIGS

    assert set(typing.get_args(SparseADConfigName)) == set(CONFIGS)


def test_model_options_are_typed_by_the_config_fields():
    from eval.cli import parse_model_options

    assert parse_model_options(["ego_history_query=false", "motion_max_instances=16", "dropout=0.1",
                                "raster_backbone_channels=32", "map_queries_per_class=1,2,2,3"]) == {
        "ego_history_query": False, "motion_max_instances": 16, "dropout": 0.1,
        "raster_backbone_channels": (32,), "map_queries_per_class": (1, 2, 2, 3)}  # a tuple: comma-separated
    for bad, says in (("nonsense=1", "SparseADConfig field"), ("ego_history_query=maybe", "true or false"),
                      ("motion_max_instances=1.5", "integer"), ("raster_backbone_channels=32,x", "integer for each"),
                      ("ego_history_query", "FIELD=VALUE")):
        with pytest.raises(ValueError, match=says):
            parse_model_options([bad])
