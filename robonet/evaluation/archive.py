"""A SQLite archive of every evaluation: the run's record, its cache, and what a crashed run resumes from.

Each result is committed in its own transaction as soon as it arrives (WAL journal,
``synchronous=FULL``), so a ``kill -9`` of the whole run loses nothing that was committed and
leaves no half-written row. A design already evaluated on the same terrain, with the same budget
and the same evaluator configuration, is served from here instead of being trained again.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import time
import uuid
from typing import Any

from robonet.evaluation.result import EvaluationResult

_SCHEMA = """
CREATE TABLE IF NOT EXISTS evaluations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id TEXT NOT NULL,
    created REAL NOT NULL,
    design_hash TEXT NOT NULL,
    design_key TEXT NOT NULL,
    design_json TEXT NOT NULL,
    terrain TEXT NOT NULL,
    budget INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    evaluator TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    error TEXT NOT NULL,
    final_return REAL,
    final_distance REAL,
    timesteps_spent INTEGER NOT NULL,
    wall_s REAL NOT NULL,
    curve TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS evaluations_cache ON evaluations (design_hash, terrain, budget, evaluator);
CREATE INDEX IF NOT EXISTS evaluations_run ON evaluations (run_id);
"""
_COLUMNS = ("run_id", "created", "design_hash", "design_key", "design_json", "terrain", "budget", "seed", "evaluator",
            "status", "error", "final_return", "final_distance", "timesteps_spent", "wall_s", "curve")


def design_hash(design_json: str) -> str:
    """Hash of a design's canonical JSON (it embeds the design space, so equal keys in two spaces differ)."""
    canonical = json.dumps(json.loads(design_json), sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(canonical.encode()).hexdigest()


class DesignArchive:
    """Append-only store of :class:`EvaluationResult` rows in one SQLite file.

    ``run_id`` tags the rows this process adds (a fresh id by default); rows of every earlier
    run are visible to :meth:`lookup`, which is how a later run resumes. Each process that uses
    the file opens its own ``DesignArchive``; the pool writes from the parent process only.
    """

    def __init__(self, path: str | os.PathLike, run_id: str | None = None, timeout_s: float = 60.0):
        self.path = os.fspath(path)
        if not self.path or self.path == ":memory:":
            raise ValueError(f"archive path {self.path!r} must be a file (WAL needs one), not in-memory")
        parent = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(parent, exist_ok=True)
        self.run_id = run_id or uuid.uuid4().hex[:12]
        self._conn = sqlite3.connect(self.path, timeout=timeout_s, isolation_level=None)
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA synchronous=FULL")
        self._conn.executescript(_SCHEMA)

    # -- writing ----------------------------------------------------------------------------
    def add(self, result: EvaluationResult, run_id: str | None = None) -> int:
        """Commit one result now; returns its row id. Served-from-cache results are not re-added."""
        if not isinstance(result, EvaluationResult):
            raise TypeError(f"archive.add takes an EvaluationResult, got {type(result).__name__}")
        d = result.to_dict()
        curve = json.dumps({k: d[k] for k in ("timesteps", "returns", "distances", "episodes")})
        row = (run_id or self.run_id, time.time(), design_hash(result.design_json), result.design_key,
               result.design_json, result.terrain, result.budget, result.seed, result.evaluator, result.status,
               result.error, d["final_return"], d["final_distance"], result.timesteps_spent, result.wall_s, curve)
        # Autocommit mode: the INSERT is its own transaction, committed (and synced) before it returns.
        cur = self._conn.execute(
            f"INSERT INTO evaluations ({', '.join(_COLUMNS)}) VALUES ({', '.join('?' * len(_COLUMNS))})", row)
        return int(cur.lastrowid)

    # -- reading ----------------------------------------------------------------------------
    def lookup(self, design_json: str, terrain: str, budget: int, evaluator: str = "",
               include_failed: bool = True) -> EvaluationResult | None:
        """The latest archived evaluation of this design on ``terrain`` with ``budget``, or None.

        The seed is not part of the key: a re-sampled design is not retrained for a new seed.
        """
        sql = ("SELECT * FROM evaluations WHERE design_hash=? AND terrain=? AND budget=? AND evaluator=?"
               + ("" if include_failed else " AND status='ok'") + " ORDER BY id DESC LIMIT 1")
        row = self._query(sql, (design_hash(design_json), terrain, int(budget), evaluator))
        return _to_result(row[0]) if row else None

    def results(self, run_id: str | None = None, status: str | None = None,
                terrain: str | None = None) -> list[EvaluationResult]:
        """All rows (optionally of one run, status or terrain) in the order they were committed."""
        where, args = [], []
        for column, value in (("run_id", run_id), ("status", status), ("terrain", terrain)):
            if value is not None:
                where.append(f"{column}=?")
                args.append(value)
        sql = "SELECT * FROM evaluations" + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY id"
        return [_to_result(r) for r in self._query(sql, tuple(args))]

    def runs(self) -> dict[str, int]:
        """Row count of each run id, oldest run first."""
        rows = self._conn.execute("SELECT run_id, COUNT(*) FROM evaluations GROUP BY run_id ORDER BY MIN(id)")
        return {r: n for r, n in rows.fetchall()}

    def timesteps_spent(self, run_id: str | None = None) -> int:
        sql, args = "SELECT COALESCE(SUM(timesteps_spent), 0) FROM evaluations", ()
        if run_id is not None:
            sql, args = sql + " WHERE run_id=?", (run_id,)
        return int(self._conn.execute(sql, args).fetchone()[0])

    def integrity_check(self) -> str:
        """SQLite's own check of the file ('ok' when sound)."""
        return self._conn.execute("PRAGMA integrity_check").fetchone()[0]

    def __len__(self) -> int:
        return int(self._conn.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0])

    def _query(self, sql: str, args: tuple) -> list[sqlite3.Row]:
        cur = self._conn.cursor()
        cur.row_factory = sqlite3.Row
        return cur.execute(sql, args).fetchall()

    # -- lifetime ---------------------------------------------------------------------------
    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> DesignArchive:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __getstate__(self):
        raise TypeError("a DesignArchive holds an open SQLite connection and is not picklable; pass its path")

    def __repr__(self) -> str:
        return f"DesignArchive({self.path!r}, run_id={self.run_id!r})"


def _to_result(row: sqlite3.Row) -> EvaluationResult:
    curve = json.loads(row["curve"])
    return EvaluationResult.from_dict({
        "design_key": row["design_key"], "design_json": row["design_json"], "terrain": row["terrain"],
        "budget": row["budget"], "seed": row["seed"], "evaluator": row["evaluator"], "status": row["status"],
        "error": row["error"], "final_return": row["final_return"], "final_distance": row["final_distance"],
        "timesteps_spent": row["timesteps_spent"], "wall_s": row["wall_s"], **curve,
    })
