"""Checkpoints to Ray workers through the object store (`eval.weights`): which files a task's policy
loads, a node that lacks the driver's file gets a copy in its cache (named by content, written once), the
task then builds the same policy from it; a real local Ray instance puts each file into the object store
once for many tasks."""

from __future__ import annotations

import hashlib
import shutil

import numpy as np
import pytest

from eval.policies import EGO_MLP_CHECKPOINT, SPARSEAD_CHECKPOINT, make_policy
from eval.runner import EpisodeTask, _ray_task
from eval.weights import WEIGHTS_CACHE_ENV, checkpoint_options, localize, materialize, read_blob


def test_the_checkpoints_a_task_loads_given_or_by_default(tmp_path):
    assert checkpoint_options("sparsead", ()) == {"checkpoint": SPARSEAD_CHECKPOINT}
    assert checkpoint_options("ego-mlp", ()) == {"checkpoint": EGO_MLP_CHECKPOINT}
    mine = tmp_path / "mine.safetensors"
    assert checkpoint_options("sparsead-degraded", (("checkpoint", mine),)) == {"checkpoint": mine}
    assert checkpoint_options("expert", ()) == {} and checkpoint_options("constant-velocity", ()) == {}


def test_a_node_without_the_file_loads_a_copy_from_its_cache(tmp_path, monkeypatch):
    monkeypatch.setenv(WEIGHTS_CACHE_ENV, str(tmp_path / "cache"))
    driver_file = tmp_path / "driver" / "ego.safetensors"
    driver_file.parent.mkdir()
    shutil.copy(EGO_MLP_CHECKPOINT, driver_file)
    blob = read_blob(driver_file)
    assert materialize(blob) == driver_file  # the node holds the driver's file: used as it is
    driver_file.unlink()  # a node that never had it
    copy = materialize(blob)
    assert copy == tmp_path / "cache" / f"{blob.sha256}.safetensors"
    assert hashlib.sha256(copy.read_bytes()).hexdigest() == blob.sha256
    written = copy.stat().st_mtime_ns
    assert materialize(blob) == copy and copy.stat().st_mtime_ns == written  # once per node
    copy.write_bytes(b"other content")  # a stale or broken copy is replaced
    assert hashlib.sha256(materialize(blob).read_bytes()).hexdigest() == blob.sha256

    task = EpisodeTask("merge", 0, "ego-mlp", (("checkpoint", driver_file),))
    moved = localize(task, {"checkpoint": blob})
    assert dict(moved.policy_options)["checkpoint"] == copy and moved.key == task.key
    seen = []
    _ray_task(lambda t: seen.append(t), task, ("checkpoint",), blob)  # what a Ray worker runs
    assert seen == [moved]
    # the policy built from the copy is the driver's: the same weights
    ours, theirs = make_policy("ego-mlp", checkpoint=copy), make_policy("ego-mlp", checkpoint=EGO_MLP_CHECKPOINT)
    for a, b in zip(ours.model.state_dict().values(), theirs.model.state_dict().values()):
        assert np.array_equal(a.numpy(), b.numpy())


def _loaded_checkpoint(task) -> dict:
    """Run on a Ray worker: which file the task's policy would load, and its content hash."""
    path = dict(task.policy_options)["checkpoint"]
    return {"seed": task.seed, "path": str(path), "sha256": hashlib.sha256(open(path, "rb").read()).hexdigest()}


def test_a_local_ray_instance_puts_each_checkpoint_once(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    import tempfile

    from eval import runner

    puts = []
    monkeypatch.setattr(runner._WeightRefs, "of", _counting(runner._WeightRefs.of, puts))
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # Ray's socket paths must stay under 107 bytes
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=temp_dir)
    try:
        tasks = [EpisodeTask("merge", s, "ego-mlp") for s in range(4)]
        got = []
        runner.RayExecutor(2).map(tasks, got.append, fn=_loaded_checkpoint)
    finally:
        ray.shutdown()
        shutil.rmtree(temp_dir, ignore_errors=True)
    sha = read_blob(EGO_MLP_CHECKPOINT).sha256
    assert sorted(r["seed"] for r in got) == [0, 1, 2, 3] and {r["sha256"] for r in got} == {sha}
    assert {r["path"] for r in got} == {str(EGO_MLP_CHECKPOINT)}  # this node has the file: used in place
    assert puts[-1] == 1  # four tasks, one file in the object store


def _counting(of, puts):
    def wrapped(self, task):
        out = of(self, task)
        puts.append(len(self.refs))
        return out
    return wrapped
