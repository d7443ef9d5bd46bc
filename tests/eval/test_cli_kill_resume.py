"""Kill a real `sparsead run` (its whole process group, SIGKILL) at a seeded random point and at the
summary write, resume, and get the summary of an uninterrupted run, value for value.

The kill points are chosen inside the real process by an audit hook (`sys.addaudithook`) that
counts what the run does: the `os.rename` of each episode file into the store, and any audit event
after it. The hook only picks the moment; the run is the real CLI on the real simulators."""

from __future__ import annotations

import json
import math
import random
import signal
import subprocess
import sys
from pathlib import Path

from eval.cli import main
from eval.store import ResultsStore

ROOT = Path(__file__).resolve().parents[2]
SUITE = '[suite]\nname = "kill"\nscenarios = ["merge", "sumo-merge-light"]\nseeds = [0]\n'
EPISODES = 4  # 2 scenarios x 1 seed x (expert reference + constant-velocity)
# Wall-clock fields, different on every run: how long things took and which process ran them.
# `expert_logs` is a path inside the run directory, which differs between the two runs compared.
VOLATILE_TOP = {"wall_time_s", "throughput", "expert_logs"}
VOLATILE_EPISODE = {"wall_time_s", "act_time_s", "worker_pid", "worker_peak_rss_mb"}

# argv: KILL_AT ('landed:K:N': the N-th audit event after the K-th episode file lands, or the summary
# write if that comes first; 'summary': at the rename of summary.json into place), then the CLI's arguments.
KILLING_RUN = r"""
import os, signal, sys

kill_at = sys.argv[1].split(":")
landed, after = 0, -1

def kill():
    os.killpg(0, signal.SIGKILL)

def hook(event, args):
    global landed, after
    if event == "os.killpg":  # the kill's own audit event
        return
    if after >= 0:
        after += 1
        if after > int(kill_at[2]):
            kill()
    if event != "os.rename":
        return
    target = os.fspath(args[1])
    if os.path.basename(target) == "summary.json":  # at the latest: a kill point before the end stays before it
        kill()
    if target.endswith(".parquet") and os.path.basename(os.path.dirname(target)) == "episodes":
        landed += 1
        if kill_at[0] == "landed" and landed == int(kill_at[1]):
            after = 0

sys.addaudithook(hook)
from eval.cli import main
sys.exit(main(sys.argv[2:]))
"""


def _cli_args(suite: Path, out: Path) -> list[str]:
    return ["run", "--suite", str(suite), "--policy", "constant-velocity", "--out", str(out), "--workers", "1"]


def _run(args: list[str], kill_at: str | None = None) -> int:
    prefix = [sys.executable, "-c", KILLING_RUN, kill_at] if kill_at else [sys.executable, "-m", "eval.cli"]
    proc = subprocess.Popen(prefix + args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)  # its own process group, killed whole
    _, err = proc.communicate(timeout=300)
    if kill_at is None:
        assert proc.returncode == 0, err.decode()[-2000:]
    return proc.returncode


def _comparable(summary: dict) -> dict:
    out = {k: v for k, v in summary.items() if k not in VOLATILE_TOP}
    out["episodes"] = [{k: v for k, v in e.items() if k not in VOLATILE_EPISODE} for e in summary["episodes"]]
    return out


def _differences(a, b, where: str = "summary", tol: float = 0.0) -> list[str]:
    """Where two JSON values differ (NaN equals NaN; floats within `tol`, relative or absolute); [] when they
    are the same value for value."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where}: keys {sorted(a.keys() ^ b.keys())}"]
        return [d for k in a for d in _differences(a[k], b[k], f"{where}.{k}", tol)]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} items against {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{where}[{i}]", tol)]
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return []
    if isinstance(a, float) and isinstance(b, float) and math.isclose(a, b, rel_tol=tol, abs_tol=tol):
        return []
    return [] if a == b and type(a) is type(b) else [f"{where}: {a!r} against {b!r}"]


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_a_run_killed_anywhere_resumes_to_the_uninterrupted_summary(tmp_path):
    suite = tmp_path / "suite.toml"
    suite.write_text(SUITE)
    reference, killed = tmp_path / "uninterrupted", tmp_path / "killed"
    assert main(_cli_args(suite, reference)) == 0
    expected = _comparable(_summary(reference))
    assert len(expected["episodes"]) == EPISODES and all(e["status"] == "ok" for e in expected["episodes"])

    # A seeded point in the run: some audit events (an episode's take ~20) after the K-th file landed.
    rng = random.Random(20240611)
    point = f"landed:{rng.randint(1, EPISODES - 1)}:{rng.randint(0, 15)}"
    assert _run(_cli_args(suite, killed), kill_at=point) == -signal.SIGKILL
    assert not (killed / "summary.json").exists()

    # Resumed, and killed again exactly as its summary would land: the episodes are all in, no summary.
    assert _run(_cli_args(suite, killed), kill_at="summary") == -signal.SIGKILL
    assert len(list((killed / "episodes").glob("*.parquet"))) == EPISODES
    assert not (killed / "summary.json").exists()

    _run(_cli_args(suite, killed))
    assert _differences(_comparable(_summary(killed)), expected) == []

    # Killed at the summary write of a finished run: the previous summary stands, whole.
    assert _run(_cli_args(suite, killed), kill_at="summary") == -signal.SIGKILL
    assert _differences(_comparable(_summary(killed)), expected) == []
    leftovers = list(killed.glob("summary.json.tmp*"))
    assert leftovers  # the dead writer's temp file ...
    ResultsStore(killed)
    assert not any(p.exists() for p in leftovers)  # ... is cleaned up when the run directory is opened
    assert main(["report", str(killed)]) == 0
    assert not list((killed / "episodes").glob("*.tmp*"))
    assert not (killed / "episodes" / "damaged").exists()


LOCKSTEP_SUITE = '[suite]\nname = "kill-lockstep"\nscenarios = ["merge", "highway"]\nseeds = [0, 1]\n'
LOCKSTEP_EPISODES = 8  # 2 scenarios x 2 seeds x (expert reference + ego-mlp); ego-mlp in lockstep pairs


def test_a_lockstep_run_killed_mid_batch_keeps_the_batchs_finished_episode_and_resumes(tmp_path):
    suite = tmp_path / "suite.toml"
    suite.write_text(LOCKSTEP_SUITE)
    args = lambda out: ["run", "--suite", str(suite), "--policy", "ego-mlp", "--out", str(out),  # noqa: E731
                        "--workers", "1", "--lockstep", "2"]
    reference, killed = tmp_path / "uninterrupted", tmp_path / "killed"
    assert main(args(reference)) == 0
    expected = _comparable(_summary(reference))
    assert len(expected["episodes"]) == LOCKSTEP_EPISODES
    assert {e["lockstep_batch"] for e in expected["episodes"] if e["policy"] == "ego-mlp"} == {2}

    # The references land first (4 files), then the first lockstep pair's episodes one by one: killed
    # right after the first of the pair lands, before the second.
    assert _run(args(killed), kill_at="landed:5:0") == -signal.SIGKILL
    files = {p.name: p.stat().st_mtime_ns for p in (killed / "episodes").glob("*.parquet")}
    assert len(files) == 5 and sum(name.startswith("ego-mlp") for name in files) == 1
    _run(args(killed))
    after = {p.name: p.stat().st_mtime_ns for p in (killed / "episodes").glob("*.parquet")}
    assert len(after) == LOCKSTEP_EPISODES
    assert all(after[name] == mtime for name, mtime in files.items())  # nothing finished was redone
    # The pair's second episode ran in another batch on resume: its record equals the uninterrupted run's up
    # to the batched plans' float rounding (`sparsead.batched_act`), and its `lockstep_batch` may differ.
    resumed = _comparable(_summary(killed))
    for summary in (resumed, expected):
        for episode in summary["episodes"]:
            episode.pop("lockstep_batch")
    assert _differences(resumed, expected, tol=1e-5) == []  # 400 m driven moved 1e-4 m; intervals a little
