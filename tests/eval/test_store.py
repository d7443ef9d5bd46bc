"""The run directory keeps its results trustworthy: damaged files, dead writers' temp files, a
summary write cut short, results of other policy options, failed episodes on resume. Real runs
(highway-env, one merge seed) through the CLI, the real store."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from eval.cli import main
from eval.runner import EpisodeTask, failed_record
from eval.store import ResultsStore

SUITE = '[suite]\nname = "one-merge"\nscenarios = ["merge"]\nseeds = [1]\n'
EXPERT_FILE, BRAKE_FILE = "expert__merge__1__reactive.parquet", "brake__merge__1__reactive.parquet"


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished run of brake (and the expert reference) on one merge seed; copy it to change it."""
    root = tmp_path_factory.mktemp("finished")
    (root / "suite.toml").write_text(SUITE)
    assert main(_run_args(root / "run", root / "suite.toml")) == 0
    return root


def _run_args(out, suite, *extra) -> list[str]:
    return ["run", "--suite", str(suite), "--policy", "brake", "--out", str(out), "--workers", "1", *extra]


@pytest.fixture
def run_dir(finished_run, tmp_path):
    shutil.copytree(finished_run / "run", tmp_path / "run")
    return tmp_path / "run"


@pytest.fixture
def rerun(finished_run, run_dir):
    return lambda *extra: main(_run_args(run_dir, finished_run / "suite.toml", *extra))


def _summary(run_dir) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


def _states(run_dir) -> dict:
    return {p.relative_to(run_dir): (p.stat().st_mtime_ns, p.read_bytes()) for p in run_dir.rglob("*") if p.is_file()}


# ------------------------------------------------------------------ damaged episode files
def test_damaged_episode_files_are_named_moved_aside_and_redone(run_dir, rerun, capsys):
    episodes = run_dir / "episodes"
    good = _summary(run_dir)["episodes"]
    (episodes / EXPERT_FILE).write_bytes(b"not a parquet file at all")
    half = (episodes / BRAKE_FILE).read_bytes()
    (episodes / BRAKE_FILE).write_bytes(half[: len(half) // 2])  # a copy cut short
    capsys.readouterr()
    assert rerun() == 0
    err = capsys.readouterr().err
    for name in (EXPERT_FILE, BRAKE_FILE):
        lines = [line for line in err.splitlines() if name in line]
        assert len(lines) == 1 and "damaged" in lines[0]
        assert (episodes / "damaged" / name).exists()
    redone = _summary(run_dir)["episodes"]
    assert [(e["policy"], e["status"]) for e in redone] == [("brake", "ok"), ("expert", "ok")]
    assert [e["episode_score"] for e in redone] == [e["episode_score"] for e in good]
    assert main(["report", str(run_dir)]) == 0


def test_a_store_reads_past_a_damaged_file(run_dir, capsys):
    (run_dir / "episodes" / BRAKE_FILE).write_bytes(b"PAR1 garbage PAR1")
    store = ResultsStore(run_dir)
    assert [r["policy"] for r in store.records()] == ["expert"]
    assert BRAKE_FILE in capsys.readouterr().err
    assert not store.has(("brake", "merge", 1, "reactive"))


def test_a_file_damaged_past_its_keys_is_found_when_a_query_reads_it(run_dir, capsys):
    import pyarrow.parquet as pq

    path = run_dir / "episodes" / BRAKE_FILE
    group = pq.read_metadata(path).row_group(0)
    chunk = next(c for c in map(group.column, range(group.num_columns)) if c.path_in_schema == "episode_score")
    data = bytearray(path.read_bytes())
    for i in range(chunk.data_page_offset, chunk.data_page_offset + chunk.total_compressed_size):
        data[i] ^= 0xFF  # one metric's page garbled; footer and key columns intact
    path.write_bytes(bytes(data))
    store = ResultsStore(run_dir)
    assert store.has(("brake", "merge", 1, "reactive"))  # the cheap check passes it ...
    assert [r["policy"] for r in store.records()] == ["expert"]  # ... the query does not
    assert BRAKE_FILE in capsys.readouterr().err


# ------------------------------------------------------------------ summary.json and temp files
def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_temp_files_of_dead_writers_are_removed_and_live_ones_kept(run_dir):
    dead = _dead_pid()
    stale = [run_dir / f"summary.json.tmp{dead}", run_dir / "episodes" / f"{BRAKE_FILE}.tmp{dead}",
             run_dir / "episodes" / f"brake__merge__2__reactive.tmp{dead}"]  # the old naming too
    live = run_dir / "episodes" / f"{BRAKE_FILE}.tmp{os.getpid()}"
    for path in (*stale, live):
        path.write_bytes(b"half")
    ResultsStore(run_dir)
    assert not any(p.exists() for p in stale)
    assert live.exists()


WRITE_BIG_SUMMARY = """
import resource, sys
from pathlib import Path
from eval.summary import write_summary
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))  # a full disk, 4 KiB into the write
write_summary(Path(sys.argv[1]), [], {"padding": "x" * 100_000})
"""


def test_a_summary_write_cut_short_keeps_the_previous_summary(run_dir):
    before = (run_dir / "summary.json").read_text()
    assert len(before) > 4096
    proc = subprocess.run([sys.executable, "-c", WRITE_BIG_SUMMARY, str(run_dir / "summary.json")],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "File too large" in proc.stderr  # the write really was cut short
    assert (run_dir / "summary.json").read_text() == before
    ResultsStore(run_dir)
    assert not list(run_dir.glob("*.tmp*"))


def test_report_reads_a_run_whose_summary_was_cut_short(run_dir, capsys):
    (run_dir / "summary.json").write_text("")  # what an in-place write killed at the wrong moment leaves
    capsys.readouterr()
    assert main(["report", str(run_dir)]) == 0
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "summary.json" in err
    assert (run_dir / "report.html").stat().st_size > 0


# ------------------------------------------------------------------ policy options are the results' identity
def test_a_rerun_with_other_policy_options_is_refused_until_fresh(run_dir, rerun, capsys):
    assert rerun("--policy-option", "expert:use_autopilot=true") == 0  # its default: the same options
    before = _states(run_dir)
    capsys.readouterr()
    assert rerun("--policy-option", "expert:use_autopilot=false") == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "expert" in err and "use_autopilot" in err and "--fresh" in err
    assert _states(run_dir) == before  # nothing touched
    assert rerun("--policy-option", "expert:use_autopilot=false", "--fresh") == 0
    assert "removing the 2 episode files" in capsys.readouterr().err
    assert _summary(run_dir)["policy_options"] == {"brake": {}, "expert": {"merge_headway_s": None,
                                                                          "lane_change_heading_rad": None,
                                                                          "terminal_stop_check": None,
                                                                          "obey_signals": None,
                                                                          "use_autopilot": False}}
    assert rerun("--policy-option", "expert:use_autopilot=false") == 0  # the same options resume


def test_an_option_added_since_a_run_resumes_at_its_default(run_dir, rerun, capsys):
    """A run directory recorded before the expert had `merge_headway_s` ran as its default (None) does:
    it resumes with the default, and is refused with another value."""
    options_file = run_dir / "policy_options.json"
    recorded = json.loads(options_file.read_text())
    del recorded["policies"]["expert"]["merge_headway_s"]
    options_file.write_text(json.dumps(recorded))
    before = _states(run_dir / "episodes")
    assert rerun() == 0
    assert _states(run_dir / "episodes") == before  # nothing run again
    capsys.readouterr()
    assert rerun("--policy-option", "expert:merge_headway_s=0.5") == 2
    assert "merge_headway_s: None there, 0.5 now" in capsys.readouterr().err


def test_a_swapped_checkpoint_file_is_told_apart_by_its_content(tmp_path, capsys):
    from eval.policies import EGO_MLP_CHECKPOINT
    from sparsead.ego_mlp import EgoMLPPolicy

    suite, out, checkpoint = tmp_path / "suite.toml", tmp_path / "run", tmp_path / "mine.safetensors"
    suite.write_text(SUITE)
    shutil.copy(EGO_MLP_CHECKPOINT, checkpoint)
    args = ["run", "--suite", str(suite), "--policy", "ego-mlp", "--out", str(out), "--workers", "1",
            "--policy-option", f"ego-mlp:checkpoint={checkpoint}"]
    assert main(args) == 0
    EgoMLPPolicy.untrained(seed=1).save(checkpoint)  # another model under the same name
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "ego-mlp" in err and "checkpoint" in err
    recorded = _summary(out)["policy_options"]["ego-mlp"]["checkpoint"]
    assert recorded["path"] == str(checkpoint) and len(recorded["sha256"]) == 64


def test_the_default_checkpoint_counts_as_an_option_by_its_hash():
    import hashlib

    from eval.policies import SPARSEAD_CHECKPOINT, describe_policy_options

    described = describe_policy_options("sparsead")
    assert described["checkpoint"] == {"path": str(SPARSEAD_CHECKPOINT),
                                       "sha256": hashlib.sha256(SPARSEAD_CHECKPOINT.read_bytes()).hexdigest()}
    assert described["untrained"] is False
    # forwarded options name their choice too, given or not: how the plan was picked is part of a result
    assert described["plan_selection"] == "collision-aware"
    assert describe_policy_options("sparsead", {"plan_selection": "learned"})["plan_selection"] == "learned"


# ------------------------------------------------------------------ failed episodes on resume
def test_failed_episodes_are_run_again_on_resume_unless_kept(run_dir, rerun):
    def brake_status() -> str:
        return next(e["status"] for e in _summary(run_dir)["episodes"] if e["policy"] == "brake")

    fail = failed_record(EpisodeTask("merge", 1, "brake"), "RuntimeError: a bad option, since fixed")
    ResultsStore(run_dir).write(fail)
    assert rerun() == 0
    assert brake_status() == "ok"
    ResultsStore(run_dir).write(fail)
    assert rerun("--keep-failed") == 0
    assert brake_status() == "failed"
