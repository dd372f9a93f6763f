"""A SQLite archive of every evaluation: the run's record, its cache, and what a crashed run resumes from.

Each result is committed in its own transaction as soon as it arrives (WAL journal,
``synchronous=FULL``), so a ``kill -9`` of the whole run loses nothing that was committed and
leaves no half-written row. A design already evaluated on the same terrain, with the same budget
and the same evaluator configuration, is served from here instead of being trained again
(optionally only with the same seed, or only from this run's own rows: see :meth:`DesignArchive.lookup`).

A file that is not a sound archive (random bytes, a truncated copy, another program's database)
is refused with :class:`ArchiveError`, one line naming the file, before anything writes to it.
"""

from __future__ import annotations

import contextlib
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
_SQLITE_HEADER = b"SQLite format 3\x00"
_COLUMNS = ("run_id", "created", "design_hash", "design_key", "design_json", "terrain", "budget", "seed", "evaluator",
            "status", "error", "final_return", "final_distance", "timesteps_spent", "wall_s", "curve")


class ArchiveError(ValueError):
    """An archive file that cannot be used: one line naming the file and what is wrong with it."""


def _read_only(path: str, immutable: bool) -> sqlite3.Connection:
    """A connection that cannot write; ``immutable`` also creates no ``-wal``/``-shm`` side files."""
    from urllib.parse import quote

    uri = f"file:{quote(os.path.abspath(path))}?mode=ro" + ("&immutable=1" if immutable else "")
    return sqlite3.connect(uri, uri=True)


def check_archive_file(path: str | os.PathLike) -> None:
    """Raise :class:`ArchiveError` unless ``path`` is an empty file or a sound SQLite archive.

    Reads only: the header, SQLite's ``quick_check`` of every page (a truncated copy fails it),
    and the layout of the ``evaluations`` table if there is one. Nothing is written, not even the
    side files a SQLite connection normally creates.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        raise ArchiveError(f"archive {path!r} is a directory, not a SQLite file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(_SQLITE_HEADER))
    except OSError as err:
        raise ArchiveError(f"archive {path!r} cannot be read: {err.strerror}") from None
    if not head:
        return  # an empty file is an empty database to SQLite: a new archive
    if head != _SQLITE_HEADER:
        raise ArchiveError(f"archive {path!r} is not a SQLite database (it does not start with SQLite's header); "
                           "robonet left it as it is")
    try:
        verdict, columns = _quick_check(path, immutable=True)
        if verdict != "ok" and os.path.exists(path + "-wal") and os.path.exists(path + "-shm"):
            # A live file: another connection may have been checkpointing while we read without
            # locks. Read again with SQLite's locks (its side files exist already: nothing is added).
            verdict, columns = _quick_check(path, immutable=False)
    except sqlite3.DatabaseError as err:
        raise ArchiveError(f"archive {path!r} is damaged or truncated (SQLite: {err}); robonet left it as it is"
                           ) from None
    if verdict != "ok":
        raise ArchiveError(f"archive {path!r} is damaged or truncated (SQLite: {' '.join(verdict.split())[:120]}); "
                           "robonet left it as it is")
    missing = sorted({"id", *_COLUMNS} - columns) if columns else []
    if missing:
        raise ArchiveError(f"archive {path!r} has an 'evaluations' table without the columns {missing}: "
                           "it is not a robonet archive")


def _quick_check(path: str, immutable: bool) -> tuple[str, set[str]]:
    """SQLite's verdict on every page ("ok", or what is wrong) and the ``evaluations`` columns."""
    try:
        con = _read_only(path, immutable)
        try:
            verdict = con.execute("PRAGMA quick_check").fetchone()[0]
            columns = {row[1] for row in con.execute("PRAGMA table_info(evaluations)")}
        finally:
            con.close()
    except sqlite3.DatabaseError as err:
        if immutable and os.path.exists(path + "-wal") and os.path.exists(path + "-shm"):
            return str(err), set()
        raise
    return verdict, columns


def archived_rows(path: str | os.PathLike) -> int:
    """How many evaluations the archive file holds (read only; 0 for a file without the table)."""
    check_archive_file(path)
    con = _read_only(os.fspath(path), immutable=False)  # sees rows still in the write-ahead log
    try:
        return int(con.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0])
    except sqlite3.OperationalError:  # no table yet
        return 0
    finally:
        con.close()


def design_hash(design_json: str) -> str:
    """Hash of a design's canonical JSON (it embeds the design space, so equal keys in two spaces differ)."""
    canonical = json.dumps(json.loads(design_json), sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(canonical.encode()).hexdigest()


class DesignArchive:
    """Append-only store of :class:`EvaluationResult` rows in one SQLite file.

    ``run_id`` tags the rows this process adds (a fresh id by default); rows of every earlier
    run are visible to :meth:`lookup`, which is how a later run resumes. Each process that uses
    the file opens its own ``DesignArchive``; the pool writes from the parent process only.
    An existing file is checked first (:func:`check_archive_file`) and refused with
    :class:`ArchiveError` if it is not a sound archive; it is not modified then.

    Args:
        path: the SQLite file (created, with its directory, if missing).
        run_id: the id of the rows this object adds (default: a fresh random id).
        timeout_s: how long a write waits for another connection's lock.
    """

    def __init__(self, path: str | os.PathLike, run_id: str | None = None, timeout_s: float = 60.0):
        self.path = os.fspath(path)
        if not self.path or self.path == ":memory:":
            raise ValueError(f"archive path {self.path!r} must be a file (WAL needs one), not in-memory")
        if os.path.exists(self.path):
            check_archive_file(self.path)
        parent = os.path.dirname(os.path.abspath(self.path))
        try:
            os.makedirs(parent, exist_ok=True)
        except OSError as err:
            raise ArchiveError(f"cannot create the archive's directory {parent!r}: {err.strerror or err}") from None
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
    @contextlib.contextmanager
    def committing_as(self, run_id: str):
        """Within the block, rows this object adds are committed under ``run_id`` (lookups are unchanged)."""
        saved, self.run_id = self.run_id, run_id
        try:
            yield self
        finally:
            self.run_id = saved

    def lookup(self, design_json: str, terrain: str, budget: int, evaluator: str = "",
               include_failed: bool = True, *, seed: int | None = None,
               run_id: str | None = None) -> EvaluationResult | None:
        """The latest archived evaluation of this design on ``terrain`` with ``budget``, or None.

        By default the seed is not part of the key: a re-sampled design is not retrained for a
        new seed. ``seed`` makes it part of the key (one row per seed replicate); ``run_id``
        looks only at the rows of that run (e.g. ``archive.run_id``: this run's own results).
        """
        where = "design_hash=? AND terrain=? AND budget=? AND evaluator=?"
        args: list[Any] = [design_hash(design_json), terrain, int(budget), evaluator]
        if not include_failed:
            where += " AND status='ok'"
        if seed is not None:
            where, args = where + " AND seed=?", [*args, int(seed)]
        if run_id is not None:
            where, args = where + " AND run_id=?", [*args, run_id]
        row = self._query(f"SELECT * FROM evaluations WHERE {where} ORDER BY id DESC LIMIT 1", tuple(args))
        return _to_result(row[0]) if row else None

    def results(self, run_id: str | None = None, status: str | None = None,
                terrain: str | None = None) -> list[EvaluationResult]:
        """All rows (optionally of one run, status or terrain) in the order they were committed."""
        return [_to_result(r) for r in self._query(*_results_query(run_id, status, terrain))]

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


def _results_query(run_id: str | None, status: str | None, terrain: str | None) -> tuple[str, tuple]:
    where, args = [], []
    for column, value in (("run_id", run_id), ("status", status), ("terrain", terrain)):
        if value is not None:
            where.append(f"{column}=?")
            args.append(value)
    return "SELECT * FROM evaluations" + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY id", tuple(args)


def read_results(path: str | os.PathLike, run_id: str | None = None, status: str | None = None,
                 with_run_id: bool = False) -> list:
    """:meth:`DesignArchive.results` of a finished run's file, read only: a report changes nothing on disk
    (no schema, no journal mode set; the file is checked first, :class:`ArchiveError` if it is not sound).
    ``with_run_id``: ``(run_id, result)`` pairs, for a reader that tells a run's parts apart."""
    check_archive_file(path)
    path = os.fspath(path)
    # With a write-ahead log beside it, read through it (its rows may not be in the file yet); without
    # one, as immutable, so that reading creates no -wal/-shm side files in the run directory.
    con = _read_only(path, immutable=not os.path.exists(path + "-wal"))
    try:
        cur = con.cursor()
        cur.row_factory = sqlite3.Row
        rows = cur.execute(*_results_query(run_id, status, None)).fetchall()
        return [(r["run_id"], _to_result(r)) if with_run_id else _to_result(r) for r in rows]
    except sqlite3.OperationalError:   # an empty file: no table yet
        return []
    finally:
        con.close()


def _to_result(row: sqlite3.Row) -> EvaluationResult:
    curve = json.loads(row["curve"])
    return EvaluationResult.from_dict({
        "design_key": row["design_key"], "design_json": row["design_json"], "terrain": row["terrain"],
        "budget": row["budget"], "seed": row["seed"], "evaluator": row["evaluator"], "status": row["status"],
        "error": row["error"], "final_return": row["final_return"], "final_distance": row["final_distance"],
        "timesteps_spent": row["timesteps_spent"], "wall_s": row["wall_s"], **curve,
    })
