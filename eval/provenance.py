"""What produced a run's numbers: the versions of the packages that decide them, and the code's revision.

Every `summary.json` and `compare.json` carries `software()`. A run directory (and an expert logs
directory) records the package versions its episodes were made with (`software.json`), and a run that
would add episodes made with other versions is refused (`software_conflict`): a SUMO or highway-env
release changes traffic, and one store must not mix two. Likewise each scenario's fingerprint
(`scenarios.json`: its parameters, and for SUMO its network's sources, hashed): a run whose scenario file
or network changed since is refused (`scenarios_conflict`) rather than resumed onto episodes of the old
one. The code's revision is reported, never checked: resuming a run after a code change is how
development goes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
import subprocess
from importlib import metadata
from pathlib import Path

from eval.store import SCENARIOS_FILE, SOFTWARE_FILE, atomic_write_text, read_json_object

# The distributions whose release can change an episode's numbers: the simulators, the model's
# numerics, the geometry of the metrics.
RESULT_PACKAGES = ("torch", "numpy", "gymnasium", "highway-env", "libsumo", "eclipse-sumo", "sumolib", "shapely")
NOT_INSTALLED = "not installed"
_REPO_DIR = Path(__file__).resolve().parents[1]


def package_versions(names: tuple[str, ...] = RESULT_PACKAGES) -> dict[str, str]:
    """{distribution: installed version}, `NOT_INSTALLED` for one that is missing."""
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = NOT_INSTALLED
    return out


def code_revision(repo_dir: Path = _REPO_DIR) -> str:
    """The git commit of the code that ran, "+modified" when tracked files differ from it; "unknown"
    outside a git checkout (an installed wheel) or without git."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(repo_dir), *args], capture_output=True, text=True, check=True,
                              timeout=10).stdout.strip()

    try:
        commit = git("rev-parse", "HEAD")
        modified = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit + ("+modified" if modified else "")


def software() -> dict:
    """Python, the result-deciding packages' versions and the code's revision, for a run's outputs."""
    return {"python": platform.python_version(), "packages": package_versions(), "code_revision": code_revision()}


def recorded_packages(directory: str | Path) -> dict[str, str] | None:
    """The package versions recorded in `directory`'s `software.json`; None when it has none."""
    return read_json_object(Path(directory) / SOFTWARE_FILE, "packages")


def software_conflict(directory: str | Path, packages: dict[str, str]) -> str | None:
    """Why results made with `packages` cannot join those in `directory` (one line), or None. A
    package the record does not name (added to `RESULT_PACKAGES` since) is not a conflict."""
    try:
        recorded = recorded_packages(directory)
    except ValueError as err:
        return str(err)
    if recorded is None:
        return None
    diff = [f"{name} {recorded[name]} there, {version} now" for name, version in packages.items()
            if name in recorded and recorded[name] != version]
    if not diff:
        return None
    return f"{directory} holds results made with other package versions ({'; '.join(diff)})"


def claim_software(directory: str | Path, packages: dict[str, str]) -> None:
    """Record `packages` as the versions of `directory`'s results (kept if it already has a record;
    `software_conflict` is the check)."""
    directory = Path(directory)
    if (directory / SOFTWARE_FILE).exists():
        return
    directory.mkdir(parents=True, exist_ok=True)
    atomic_write_text(directory / SOFTWARE_FILE, json.dumps({"packages": packages}, indent=1, sort_keys=True))


# ------------------------------------------------------------------------------------------ scenarios
_NOT_FINGERPRINTED = ("source", "description")  # where the file lies and its prose change no episode


def scenario_fingerprint(spec) -> str:
    """SHA-256 of what decides a scenario's episodes: its fields but its file path and description, and
    for SUMO the content hash of its network's sources (which names the netconvert version)."""
    fields = {k: v for k, v in dataclasses.asdict(spec).items() if k not in _NOT_FINGERPRINTED}
    text = json.dumps(fields, sort_keys=True, default=str)
    if spec.simulator == "sumo":
        from envs.sumo.netbuild import content_hash
        from scenarios.sumo_params import NETWORKS_DIR

        text += "|network=" + content_hash(NETWORKS_DIR / str(spec.params.get("network", "")))
    return hashlib.sha256(text.encode()).hexdigest()


def scenarios_conflict(directory: str | Path, fingerprints: dict[str, str]) -> str | None:
    """Why episodes of scenarios with `fingerprints` ({name: fingerprint}) cannot join `directory`'s
    (one line), or None. A scenario the record does not name is no conflict."""
    try:
        recorded = read_json_object(Path(directory) / SCENARIOS_FILE, "scenarios") or {}
    except ValueError as err:
        return str(err)
    changed = sorted(n for n, f in fingerprints.items() if n in recorded and recorded[n] != f)
    if not changed:
        return None
    return (f"{directory} holds episodes of {', '.join(changed)} made before the scenario file or its network "
            "changed")


def claim_scenarios(directory: str | Path, fingerprints: dict[str, str]) -> None:
    """Add `fingerprints` to `directory`'s record (`scenarios_conflict` is the check)."""
    directory = Path(directory)
    recorded = read_json_object(directory / SCENARIOS_FILE, "scenarios") or {}
    merged = {**recorded, **fingerprints}
    if merged != recorded:
        directory.mkdir(parents=True, exist_ok=True)
        atomic_write_text(directory / SCENARIOS_FILE, json.dumps({"scenarios": merged}, indent=1, sort_keys=True))
