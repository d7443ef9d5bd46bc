"""The results store: one Parquet file per finished episode, queried with DuckDB.

Each episode is written (atomically: temp file then rename) the moment it ends, so a killed run
loses nothing that finished and a rerun skips what is there. Many writers never touch one file.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

KEY_FIELDS = ("policy", "scenario", "seed", "agents")


def episode_file_stem(key: tuple) -> str:
    """A file name for an episode key (policy, scenario, seed, agents): safe characters only."""
    return "__".join(re.sub(r"[^A-Za-z0-9_.-]", "-", str(part)) for part in key)


def episode_key(record: dict) -> tuple:
    return tuple(record[k] for k in KEY_FIELDS)


class ResultsStore:
    def __init__(self, run_dir: str | Path):
        self.run_dir = Path(run_dir)
        self.episode_dir = self.run_dir / "episodes"
        self.episode_dir.mkdir(parents=True, exist_ok=True)

    def _path(self, key: tuple) -> Path:
        return self.episode_dir / f"{episode_file_stem(key)}.parquet"

    def write(self, record: dict) -> Path:
        path = self._path(episode_key(record))
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        pq.write_table(pa.Table.from_pylist([record]), tmp)
        os.replace(tmp, path)
        return path

    def has(self, key: tuple) -> bool:
        return self._path(key).exists()

    def records(self, where: str | None = None) -> list[dict]:
        """All episode records (optionally filtered by a SQL condition), ordered by key."""
        if not any(self.episode_dir.glob("*.parquet")):
            return []
        query = f"SELECT * FROM read_parquet('{self.episode_dir}/*.parquet', union_by_name = true)"
        if where:
            query += f" WHERE {where}"
        query += " ORDER BY policy, scenario, seed, agents"
        with duckdb.connect() as con:
            cursor = con.execute(query)
            columns = [d[0] for d in cursor.description]
            return [dict(zip(columns, row)) for row in cursor.fetchall()]

    def sql(self, query: str) -> list[tuple]:
        """Run SQL with the view `episodes` over the store."""
        with duckdb.connect() as con:
            con.execute(f"CREATE VIEW episodes AS SELECT * FROM read_parquet('{self.episode_dir}/*.parquet', union_by_name = true)")
            return con.execute(query).fetchall()
