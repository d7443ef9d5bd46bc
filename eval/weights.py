"""Model weights to Ray workers through the object store, once per run, not once per episode.

On a real cluster a checkpoint path of the driver's machine need not exist on a worker node. So
`RayExecutor` reads every checkpoint file its tasks' policies will load (each checkpoint option, given or
its default) on the driver, puts each distinct file into Ray's object store once (`ray.put`, so each node
fetches it once), and hands each task the references of its own. On the worker, `localize` writes a
checkpoint its node lacks (or holds with other content) into a node-local cache named by its content
hash (`<tmp>/sparsead-weights/<sha256>.<suffix>`, written to a temporary file, then renamed: every
worker process of the node shares it) and points the task's option at that file; the worker's policy
cache (`eval.runner`) then builds the policy once per process. The records keep the task's options as
given: which file a worker loaded is a detail of where it ran, the content is the same.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

WEIGHTS_CACHE_ENV = "SPARSEAD_WEIGHTS_CACHE"  # a node's cache folder (default: <tmp>/sparsead-weights)


@dataclass(frozen=True)
class CheckpointBlob:
    """One checkpoint file as the driver read it."""

    path: str  # on the driver
    sha256: str
    data: bytes


def checkpoint_options(policy: str, options: tuple) -> dict[str, Path]:
    """{option: checkpoint path} of a policy as a task runs it: every checkpoint option, given or its default."""
    from eval.policies import policy_entry

    given = dict(options)
    out = {}
    for key, option in policy_entry(policy).options().items():
        value = given.get(key, option.default)
        if option.is_checkpoint and value is not None:
            out[key] = Path(value)
    return out


def read_blob(path: str | Path) -> CheckpointBlob:
    data = Path(path).read_bytes()
    return CheckpointBlob(str(path), hashlib.sha256(data).hexdigest(), data)


def cache_dir() -> Path:
    return Path(os.environ.get(WEIGHTS_CACHE_ENV) or Path(tempfile.gettempdir()) / "sparsead-weights")


def _same_content(path: Path, blob: CheckpointBlob) -> bool:
    """Whether `path` holds the blob's content: `eval.policies.file_sha256`, cached by size and mtime, so a
    worker hashes a file once, not at every task, and a file changed since is hashed again."""
    from eval.policies import file_sha256

    return file_sha256(path) == blob.sha256


def materialize(blob: CheckpointBlob) -> Path:
    """A file on this node with the blob's content: the driver's path where it holds that content, else the
    node cache's copy (written once per node)."""
    original = Path(blob.path)
    if _same_content(original, blob):
        return original
    folder = cache_dir()
    target = folder / f"{blob.sha256}{original.suffix}"
    if not _same_content(target, blob):
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{blob.sha256[:12]}.", dir=folder)
        with os.fdopen(fd, "wb") as f:
            f.write(blob.data)
        os.replace(tmp, target)
    return target


def localize(task, blobs: dict[str, CheckpointBlob]):
    """The task with each checkpoint option pointing at a file of this node (`materialize`); `blobs` by
    option name. A task made of tasks (`eval.runner.EpisodeGroup`: one policy and options) has each localized."""
    if not blobs:
        return task
    if hasattr(task, "tasks"):
        return replace(task, tasks=tuple(localize(t, blobs) for t in task.tasks))
    options = dict(task.policy_options)
    for key, blob in blobs.items():
        options[key] = materialize(blob)
    return replace(task, policy_options=tuple(sorted(options.items())))
