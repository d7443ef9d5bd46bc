"""The results store: one Parquet file per finished episode, queried with DuckDB.

Each episode is written atomically (temp file, then rename) the moment it ends, so a killed run
loses nothing that finished and a rerun skips what is there. Many writers never touch one file.
A file that does not read back (damaged on disk, copied in half, not Parquet) is moved to
`episodes/damaged/`, named in one line, and its episode counts as missing, so it is redone. Each
file's footer and key columns are checked once (cheap); if a query still fails on a file, every
file is read whole to find it.
Temp files of writers that died (`*.tmp<pid>`) are removed when a store is opened.

The run directory also records the resolved options of the policies its episodes ran with
(`policy_options.json`, checkpoints by content hash): `claim_policy_options` refuses to mix in
results made with other options. An option a policy gained since a run counts there as its default
(added options default to how the policy ran before them), so such a run still resumes.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

KEY_FIELDS = ("policy", "scenario", "seed", "agents")
OPTIONS_FILE = "policy_options.json"
SOFTWARE_FILE = "software.json"  # the package versions of the episodes (`eval.provenance`)
SCENARIOS_FILE = "scenarios.json"  # the fingerprints of the episodes' scenarios (`eval.provenance`)
DAMAGED_DIR = "damaged"
_TEMP_NAME = re.compile(r"\.tmp(\d+)$")


def episode_file_stem(key: tuple) -> str:
    """A file name for an episode key (policy, scenario, seed, agents): safe characters only."""
    return "__".join(re.sub(r"[^A-Za-z0-9_.-]", "-", str(part)) for part in key)


def episode_key(record: dict) -> tuple:
    return tuple(record[k] for k in KEY_FIELDS)


# ---------------------------------------------------------------------------------- atomic files
def temp_path(path: Path) -> Path:
    """Where this process writes `path` before renaming it into place (the pid names the writer)."""
    return path.with_name(f"{path.name}.tmp{os.getpid()}")


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write `path` whole or not at all: a kill or a full disk leaves the previous file as it was."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def remove_stale_temp_files(directory: Path) -> list[Path]:
    """Remove `*.tmp<pid>` files in `directory` whose writer process is gone; returns them."""
    removed = []
    if not directory.is_dir():
        return removed
    for path in directory.iterdir():
        match = _TEMP_NAME.search(path.name)
        if match and path.is_file() and not _pid_alive(int(match.group(1))):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


# ---------------------------------------------------------------------------------- damaged files
@dataclass(frozen=True)
class DamagedFile:
    name: str  # the file's name in episodes/
    moved_to: Path
    problem: str

    def line(self) -> str:
        return f"damaged episode file {self.name} ({self.problem}): moved to {self.moved_to}; its episode will be redone"


def _print_damaged(damaged: DamagedFile) -> None:
    print(f"warning: {damaged.line()}", file=sys.stderr)


def _damage(path: Path, whole: bool = False) -> str | None:
    """What is wrong with an episode file, or None when its footer and key columns (`whole`: every
    column) read back as its own episode's."""
    try:
        table = pq.read_table(path, columns=None if whole else list(KEY_FIELDS))
    except Exception as err:  # pyarrow raises several types for bad bytes
        return " ".join(f"{type(err).__name__}: {err}".split())[:200]
    if table.num_rows != 1:
        return f"{table.num_rows} rows, not 1"
    missing = [k for k in KEY_FIELDS if k not in table.column_names]
    if missing:
        return f"no {', '.join(missing)} column"
    key = tuple(table.column(k)[0].as_py() for k in KEY_FIELDS)
    if episode_file_stem(key) != path.stem:
        return f"holds the record of episode {key}"
    return None


# ---------------------------------------------------------------------------------- policy options
class OptionsConflictError(Exception):
    """A run directory holds results made with other policy options (the message is one line)."""


def read_json_object(path: Path, key: str) -> dict | None:
    """The JSON object under `key` of the record file `path`; None when there is no such file, a
    ValueError naming the file when it is unreadable."""
    if not path.exists():
        return None
    try:
        value = json.loads(path.read_text())[key]
        if not isinstance(value, dict):
            raise TypeError(f"'{key}' is not an object")
        return value
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{path} is unreadable ({type(err).__name__}: {err})") from None


def read_policy_options(run_dir: str | Path) -> dict[str, dict]:
    """The options recorded for each policy of a run directory ({} when none are)."""
    try:
        recorded = read_json_object(Path(run_dir) / OPTIONS_FILE, "policies")
    except ValueError as err:
        raise OptionsConflictError(f"{err}; pass --fresh to start the run directory over") from None
    return {} if recorded is None else recorded


def stored_policies(run_dir: str | Path) -> set[str]:
    """File-name forms of the policies that have episode files in a run directory."""
    episodes = Path(run_dir) / "episodes"
    if not episodes.is_dir():
        return set()
    return {p.name.split("__", 1)[0] for p in episodes.glob("*.parquet")}


def _identity(options: dict) -> dict:
    # A checkpoint is the same option wherever its file lies: compare its content hash only.
    return {k: v["sha256"] if isinstance(v, dict) and "sha256" in v else v for k, v in options.items()}


def _with_new_defaults(policy: str, recorded: dict, current: dict) -> dict:
    """`recorded` options of `policy` with each option it lacks and `current` has filled in with that
    option's default as runs record it (`describe_policy_options`): an option added since those episodes
    ran defaults to how they ran (a checkpoint default, recorded by content hash, is not filled in)."""
    from eval.policies import describe_policy_options

    missing = current.keys() - recorded.keys()
    if not missing:
        return recorded
    defaults = describe_policy_options(policy)
    return recorded | {k: defaults[k] for k in missing if k in defaults and not isinstance(defaults[k], dict)}


def options_conflict(run_dir: str | Path, options: dict[str, dict]) -> str | None:
    """Why `options` ({policy: resolved options}) cannot run into `run_dir` (one line), or None."""
    recorded = read_policy_options(run_dir)
    stored = stored_policies(run_dir)
    for policy, mine in options.items():
        theirs = recorded.get(policy)
        if theirs is None:
            if episode_file_stem((policy,)) in stored:
                return (f"{run_dir} holds {policy} episodes whose policy options were not recorded (an older run); "
                        f"pass --fresh to start it over, or choose another --out")
            continue
        a, b = _identity(_with_new_defaults(policy, theirs, mine)), _identity(mine)
        if a != b:
            diff = "; ".join(f"{k}: {a.get(k, '(unset)')!s} there, {b.get(k, '(unset)')!s} now"
                             for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k))
            return (f"{run_dir} was run with other {policy} options ({diff}); pass --fresh to start it over, "
                    f"or choose another --out")
    return None


def episode_file_count(run_dir: str | Path) -> int:
    episodes = Path(run_dir) / "episodes"
    return sum(1 for _ in episodes.rglob("*.parquet")) if episodes.is_dir() else 0


def reset_run_dir(run_dir: str | Path) -> None:
    """Remove a run directory's results (episodes, damaged ones included, summary, recorded options,
    package versions and scenario fingerprints).
    Expert logs and recordings stay: they do not depend on the policies' options."""
    run_dir = Path(run_dir)
    shutil.rmtree(run_dir / "episodes", ignore_errors=True)
    for name in ("summary.json", OPTIONS_FILE, SOFTWARE_FILE, SCENARIOS_FILE):
        (run_dir / name).unlink(missing_ok=True)


# ---------------------------------------------------------------------------------- the store
class ResultsStore:
    def __init__(self, run_dir: str | Path, on_damaged: Callable[[DamagedFile], None] | None = None):
        self.run_dir = Path(run_dir)
        self.episode_dir = self.run_dir / "episodes"
        self.episode_dir.mkdir(parents=True, exist_ok=True)
        self.on_damaged = on_damaged or _print_damaged
        self._read_back: dict[str, tuple[int, int]] = {}  # file name -> (mtime_ns, size) when it last read back whole
        for directory in (self.run_dir, self.episode_dir):
            remove_stale_temp_files(directory)

    def _path(self, key: tuple) -> Path:
        return self.episode_dir / f"{episode_file_stem(key)}.parquet"

    def write(self, record: dict) -> Path:
        path = self._path(episode_key(record))
        tmp = temp_path(path)
        try:
            pq.write_table(pa.Table.from_pylist([record]), tmp)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        self._remember(path)
        return path

    def has(self, key: tuple) -> bool:
        """An episode file for `key` that reads back (a damaged one is moved aside: missing)."""
        return self._readable(self._path(key))

    def episode_files(self, whole: bool = False) -> list[Path]:
        """Every episode file that reads back (`whole`: every column read, not only the keys);
        damaged ones are moved aside and reported."""
        return [p for p in sorted(self.episode_dir.glob("*.parquet")) if self._readable(p, whole)]

    def quarantine_damaged(self) -> list[DamagedFile]:
        """Check every episode file now; returns the damaged ones (moved aside and reported)."""
        found: list[DamagedFile] = []
        report, self.on_damaged = self.on_damaged, lambda d: (found.append(d), report(d))
        try:
            self.episode_files()
        finally:
            self.on_damaged = report
        return found

    def _remember(self, path: Path) -> None:
        st = path.stat()
        self._read_back[path.name] = (st.st_mtime_ns, st.st_size)

    def _readable(self, path: Path, whole: bool = False) -> bool:
        try:
            st = path.stat()
        except FileNotFoundError:
            return False
        if not whole and self._read_back.get(path.name) == (st.st_mtime_ns, st.st_size):
            return True
        problem = _damage(path, whole)
        if problem is None:
            self._read_back[path.name] = (st.st_mtime_ns, st.st_size)
            return True
        self._read_back.pop(path.name, None)
        aside = self.episode_dir / DAMAGED_DIR
        aside.mkdir(exist_ok=True)
        target, n = aside / path.name, 1
        while target.exists():  # keep every damaged copy
            target, n = aside / f"{path.name}.{n}", n + 1
        os.replace(path, target)
        self.on_damaged(DamagedFile(path.name, target, problem))
        return False

    def _over_episodes(self, query: Callable[[duckdb.DuckDBPyConnection, str], object], empty: object) -> object:
        """`query(con, source)` with `source` the readable episode files; `empty` when there are none.
        A query that fails reading a file damaged past its keys has every file read whole, the
        damaged ones moved aside, and runs once more."""
        for whole in (False, True):
            files = self.episode_files(whole)
            if not files:
                return empty
            listed = ", ".join("'" + str(p).replace("'", "''") + "'" for p in files)
            try:
                with duckdb.connect() as con:
                    return query(con, f"read_parquet([{listed}], union_by_name = true)")
            except duckdb.Error:
                if whole:
                    raise
        raise AssertionError("unreachable")

    def records(self, where: str | None = None) -> list[dict]:
        """All episode records (optionally filtered by a SQL condition), ordered by key."""
        def query(con, source: str) -> list[dict]:
            sql = f"SELECT * FROM {source}" + (f" WHERE {where}" if where else "")
            cursor = con.execute(sql + " ORDER BY policy, scenario, seed, agents")
            columns = [d[0] for d in cursor.description]
            return [dict(zip(columns, row)) for row in cursor.fetchall()]

        return self._over_episodes(query, [])

    def sql(self, query: str) -> list[tuple]:
        """Run SQL with the view `episodes` over the store."""
        def run(con, source: str) -> list[tuple]:
            con.execute(f"CREATE VIEW episodes AS SELECT * FROM {source}")
            return con.execute(query).fetchall()

        files = self.episode_files()
        if not files:
            raise LookupError(f"{self.episode_dir}: no episodes to query")
        return self._over_episodes(run, [])

    # ------------------------------------------------------------------ policy options
    def claim_policy_options(self, options: dict[str, dict]) -> None:
        """Record `options` ({policy: resolved options}) as this run directory's, or raise
        `OptionsConflictError` if its episodes were made with other ones."""
        conflict = options_conflict(self.run_dir, options)
        if conflict:
            raise OptionsConflictError(conflict)
        recorded = read_policy_options(self.run_dir)
        if any(recorded.get(p) != o for p, o in options.items()):
            atomic_write_text(self.run_dir / OPTIONS_FILE,
                              json.dumps({"policies": {**recorded, **options}}, indent=1, sort_keys=True))
