"""Where a result came from and what it took: the code's commit (recorded in datasets, checkpoints and
runs), and the process's peak memory (in training results and episode records)."""

from __future__ import annotations

import subprocess
from pathlib import Path


def git_commit() -> str:
    """The short commit hash of this checkout ('' outside a git checkout or without git)."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MB (a worker's, when a worker asks)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB
