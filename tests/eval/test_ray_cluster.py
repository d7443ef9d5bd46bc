"""A real Ray cluster of two nodes on this machine (`ray start --head`, then `ray start --address=...`, each its
own process session): `sparsead run --executor ray --address ...` gives the local executor's records, and a
run that loses its worker node mid-run finishes on the head node, nothing lost, and resumes with nothing redone."""

from __future__ import annotations

import json
import math
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

RAY = str(Path(sys.executable).with_name("ray"))
VOLATILE = {"wall_time_s", "act_time_s", "worker_pid", "worker_peak_rss_mb"}
START_TIMEOUT_S = 120
KILL_AFTER_EPISODES = 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_node(args: list[str], log: Path) -> int:
    """`ray start ...` in a session of its own; returns that session's process group (the node's daemons)."""
    with open(log, "w") as out:
        proc = subprocess.Popen([RAY, "start", "--num-cpus", "1", "--disable-usage-stats", *args], stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
        assert proc.wait(timeout=START_TIMEOUT_S) == 0, log.read_text()[-2000:]
    return proc.pid


def _kill_group(pgid: int) -> None:
    try:
        os.killpg(pgid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@pytest.fixture()
def two_node_cluster(tmp_path, monkeypatch):
    # One token for every node and client, as a real cluster needs: Ray 2.61 (installed here) refuses
    # `ray start` under token authentication without one; a Ray without it ignores these variables.
    token = tmp_path / "ray_auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    monkeypatch.setenv("RAY_AUTH_MODE", "token")
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))
    temp_dir = tempfile.mkdtemp(prefix="rc", dir="/tmp")  # Ray's socket paths must stay under 107 bytes
    port = _free_port()
    address = f"127.0.0.1:{port}"
    groups = []
    try:
        groups.append(_start_node(["--head", "--port", str(port), "--include-dashboard", "false", "--temp-dir",
                                   temp_dir], tmp_path / "head.log"))
        groups.append(_start_node(["--address", address], tmp_path / "worker.log"))
        _wait_for_nodes(address, 2)
        yield address, groups[1]
    finally:
        for pgid in reversed(groups):  # never `ray stop`: it would stop every Ray instance on the machine
            _kill_group(pgid)


def _wait_for_nodes(address: str, n: int) -> None:
    code = (f"import ray, sys; ray.init(address={address!r}, log_to_driver=False); "
            f"sys.exit(0 if sum(x['Alive'] for x in ray.nodes()) >= {n} else 1)")
    deadline = time.time() + START_TIMEOUT_S
    while subprocess.run([sys.executable, "-c", code], capture_output=True).returncode != 0:
        assert time.time() < deadline, f"{n} Ray nodes did not come up at {address}"
        time.sleep(1.0)


def _group_pids(pgid: int) -> set[int]:
    out = subprocess.run(["ps", "-o", "pid=", "-g", str(pgid)], capture_output=True, text=True).stdout
    return {int(x) for x in out.split()}


def _worker_node_has_run_episodes(stored: Path, worker_node: int) -> bool:
    """At least KILL_AFTER_EPISODES episodes stored, one of them by a worker process of the worker node."""
    import pyarrow.parquet as pq

    files = list(stored.glob("*.parquet"))
    if len(files) < KILL_AFTER_EPISODES:
        return False
    pids = _group_pids(worker_node)
    try:
        return any(pid in pids for f in files for pid in pq.read_table(f, columns=["worker_pid"]).column(0).to_pylist())
    except OSError:  # a file being renamed into place
        return False


def _run_args(suite: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "eval.cli", "run", "--suite", str(suite), "--policy", "constant-velocity",
            "--out", str(out), *extra]


def _episodes(out: Path) -> dict[tuple, dict]:
    summary = json.loads((out / "summary.json").read_text())
    return {(r["policy"], r["scenario"], r["seed"], r["agents"]): r for r in summary["episodes"]}


def _same(a: dict, b: dict) -> bool:
    for key in set(a) | set(b):
        if key in VOLATILE:
            continue
        x, y = a.get(key), b.get(key)
        if not (x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))):
            return False
    return True


def test_two_node_cluster_matches_local_and_survives_losing_its_worker_node(tmp_path, two_node_cluster):
    address, worker_node = two_node_cluster
    suite = tmp_path / "suite.toml"
    suite.write_text('[suite]\nname = "ray2"\nscenarios = ["merge"]\nseeds = [0, 1, 2, 3, 4, 5]\n')
    env = {**os.environ, "MPLBACKEND": "Agg"}

    local, cluster = tmp_path / "local", tmp_path / "cluster"
    subprocess.run(_run_args(suite, local, "--workers", "1"), check=True, capture_output=True, env=env)
    proc = subprocess.Popen(_run_args(suite, cluster, "--executor", "ray", "--address", address), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    stored = cluster / "episodes"
    deadline = time.time() + START_TIMEOUT_S
    while not _worker_node_has_run_episodes(stored, worker_node):
        assert time.time() < deadline and proc.poll() is None, "the worker node ran no episode"
        time.sleep(0.05)
    _kill_group(worker_node)  # the worker node dies mid-run: its raylet, object store and workers
    before_kill = {p.name: p.stat().st_mtime_ns for p in stored.glob("*.parquet")}
    assert proc.wait(timeout=600) == 0, proc.stderr.read()[-3000:]

    got, want = _episodes(cluster), _episodes(local)
    assert set(got) == set(want) and len(want) == 12  # 6 seeds x (expert reference + policy)
    if any(r["status"] != "ok" for r in got.values()):  # an episode lost with the node is failed, never missing
        subprocess.run(_run_args(suite, cluster, "--executor", "ray", "--address", address), check=True,
                       capture_output=True, env=env)
        got = _episodes(cluster)
    assert all(_same(got[k], want[k]) for k in want)  # the local executor's records, value for value
    after = {p.name: p.stat().st_mtime_ns for p in stored.glob("*.parquet")}
    assert all(after[name] == mtime for name, mtime in before_kill.items())  # finished episodes never redone

    # A resume of the finished run runs nothing.
    subprocess.run(_run_args(suite, cluster, "--executor", "ray", "--address", address), check=True,
                   capture_output=True, env=env)
    assert {p.name: p.stat().st_mtime_ns for p in stored.glob("*.parquet")} == after
