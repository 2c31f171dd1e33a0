"""The results database (SQLite): submissions and their per-sequence metrics, one transaction per score.

Schema (``SCHEMA_VERSION`` 1)::

    submissions(id, method, version, authors, inputs, meta, sha256, benchmark_config, metric_version,
                tool_version, dataset, scored_at, result)        -- result: the whole score JSON
    metrics(submission_id, task, sequence, key, value)             -- sequence '_average' for averages

Writers take the database's write lock up front (``BEGIN IMMEDIATE``) and wait for it up to
``timeout_s``; WAL journaling lets readers (the leaderboard) read while a scorer writes. Several
scorers writing at once therefore each land their whole submission or nothing.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from thermalbench.errors import ConfigError, ThermalBenchError
from thermalbench.harness.report import TASKS, ScoreReport

SCHEMA_VERSION = 1
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS submissions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    method TEXT NOT NULL, version TEXT NOT NULL, authors TEXT NOT NULL, inputs TEXT NOT NULL,
    meta TEXT NOT NULL, sha256 TEXT NOT NULL, benchmark_config TEXT NOT NULL, metric_version TEXT NOT NULL,
    tool_version TEXT NOT NULL, dataset TEXT NOT NULL, scored_at TEXT NOT NULL, result TEXT NOT NULL,
    reported INTEGER NOT NULL DEFAULT 0, citation TEXT
);
CREATE TABLE IF NOT EXISTS metrics (
    submission_id INTEGER NOT NULL REFERENCES submissions(id) ON DELETE CASCADE,
    task TEXT NOT NULL, sequence TEXT NOT NULL, key TEXT NOT NULL, value REAL,
    PRIMARY KEY (submission_id, task, sequence, key)
);
"""


class ResultsDbError(ThermalBenchError):
    """The results database cannot be opened or written."""


def _locked(path: str | Path, timeout_s: float) -> ResultsDbError:
    return ResultsDbError(f"{path}: the results database stayed locked by another writer for {timeout_s:g} s")


_FRESH = ""


def _marker(con: sqlite3.Connection) -> str | None:
    """The schema version a thermalbench results database records: ``_FRESH`` for a SQLite file without any
    table yet (one another scorer is creating: its schema lands in one transaction), None for a file that is
    not one."""
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    if not tables:
        return _FRESH
    if not {"meta", "submissions", "metrics"} <= tables:
        return None
    row = con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
    return None if row is None else str(row[0])


def check_results_db(path: str | Path, timeout_s: float = 60.0) -> None:
    """Refuse, before any work, a ``path`` that is a folder or a file that is not a results database of this
    schema (another application's SQLite file, any other file). A missing or empty file is fine (created).

    Raises:
        ResultsDbError: naming the file and what it is.
    """
    p = Path(path)
    if p.is_dir():
        raise ResultsDbError(f"{p}: is a folder, not a results database")
    if not p.exists() or p.stat().st_size == 0:
        return
    with open(p, "rb") as f:
        if f.read(16) != b"SQLite format 3\0":
            raise ResultsDbError(f"{p}: not a thermalbench results database (not a SQLite file); not written")
    try:
        con = sqlite3.connect(f"file:{p.absolute()}?mode=ro", uri=True, timeout=timeout_s)
        try:
            version = _marker(con)
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise ResultsDbError(f"{p}: cannot read the results database: {exc}") from exc
    if version == _FRESH:
        return
    if version is None:
        raise ResultsDbError(f"{p}: a SQLite database without thermalbench's schema marker (another application's?); "
                             "not written")
    if version != str(SCHEMA_VERSION):
        raise ResultsDbError(f"{p}: schema version {version}, this thermalbench writes {SCHEMA_VERSION}")


@contextmanager
def connect(path: str | Path, timeout_s: float = 60.0) -> Iterator[sqlite3.Connection]:
    """An open connection with the schema in place (created on first use, in a new or empty file only: a
    database without thermalbench's schema marker is refused, not extended).

    Raises:
        ResultsDbError: the file is not a results database of this schema, or cannot be opened.
    """
    check_results_db(path, timeout_s)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            con = sqlite3.connect(str(path), timeout=timeout_s, isolation_level=None)
        except sqlite3.Error as exc:
            raise ResultsDbError(f"{path}: cannot open the results database: {exc}") from exc
        try:
            # switching a new file to WAL takes an exclusive lock that SQLite's busy handler does not wait
            # for: when several scorers create the database at once, the losers retry
            con.execute("PRAGMA journal_mode=WAL")
            break
        except sqlite3.OperationalError as exc:
            con.close()
            if "locked" in str(exc) and time.monotonic() > deadline:
                raise _locked(path, timeout_s) from exc
            if "locked" not in str(exc):
                raise ResultsDbError(f"{path}: not a thermalbench results database: {exc}") from exc
            time.sleep(0.05)
        except sqlite3.DatabaseError as exc:
            con.close()
            raise ResultsDbError(f"{path}: not a thermalbench results database: {exc}") from exc
    try:
        con.execute("PRAGMA foreign_keys=ON")
        con.execute("BEGIN IMMEDIATE")
        # checked again under the write lock: the file may have changed since check_results_db looked
        if _marker(con) is None:
            raise ResultsDbError(f"{path}: a SQLite database without thermalbench's schema marker (another "
                                 "application's?); not written")
        for stmt in filter(None, (s.strip() for s in _SCHEMA.split(";"))):
            con.execute(stmt)
        row = con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        if row is None:
            con.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        elif int(row[0]) != SCHEMA_VERSION:
            raise ResultsDbError(f"{path}: schema version {row[0]}, this thermalbench writes {SCHEMA_VERSION}")
        con.execute("COMMIT")
    except sqlite3.DatabaseError as exc:
        con.close()
        if "locked" in str(exc):
            raise _locked(path, timeout_s) from exc
        raise ResultsDbError(f"{path}: not a thermalbench results database: {exc}") from exc
    except BaseException:
        con.close()
        raise
    try:
        yield con
    finally:
        con.close()


def _flatten(report: ScoreReport) -> list[tuple[str, str, str, float | None]]:
    rows = []
    for task in TASKS:
        for seq, vals in report.per_sequence(task).items():
            for k, v in vals.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) or v is None:
                    rows.append((task, seq, k, None if v is None else float(v)))
        for k, v in report.average.get(task, {}).items():
            rows.append((task, "_average", k, None if v is None else float(v)))
    return rows


@dataclass
class Stored:
    """A row of ``submissions``: its id, whether it is a reported (not scored) result, and the report."""

    id: int
    reported: bool
    citation: str | None
    report: ScoreReport


@dataclass(frozen=True)
class Recorded:
    """What :func:`record` did: the submission's id, and ``added``, ``replaced`` (an earlier row of the same
    submission, config and metric version removed) or ``kept`` (that earlier row kept, nothing added)."""

    id: int
    status: str
    replaced_id: int | None = None


def record(path: str | Path, report: ScoreReport, *, reported: bool = False, citation: str | None = None,
           timeout_s: float = 60.0, replace: bool = False) -> Recorded:
    """Insert one scored submission and all its metrics in one transaction. A submission is recorded once per
    (submission sha256, benchmark config, metric version, dataset): scoring it again keeps the earlier row and adds
    nothing, unless ``replace``, which removes the earlier row in the same transaction."""
    result = report.to_json()
    meta = result["submission"]["meta"]
    key = (report.sha256, report.benchmark_config, report.metric_version, result["dataset"])
    with connect(path, timeout_s) as con:
        try:
            con.execute("BEGIN IMMEDIATE")
            row = con.execute("SELECT id FROM submissions WHERE sha256=? AND benchmark_config=? AND metric_version=? "
                              "AND dataset=? ORDER BY id LIMIT 1", key).fetchone()
            if row is not None and not replace:
                con.execute("ROLLBACK")
                return Recorded(int(row[0]), "kept")
            if row is not None:
                con.execute("DELETE FROM metrics WHERE submission_id=?", (row[0],))
                con.execute("DELETE FROM submissions WHERE id=?", (row[0],))
            cur = con.execute(
                "INSERT INTO submissions (method, version, authors, inputs, meta, sha256, benchmark_config, metric_version,"
                " tool_version, dataset, scored_at, result, reported, citation) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                (meta["method"], meta["version"], json.dumps(meta["authors"]), json.dumps(meta["inputs"], sort_keys=True),
                 json.dumps(meta, sort_keys=True), report.sha256, report.benchmark_config, report.metric_version,
                 result["tool_version"], result["dataset"], result["scored_at"], json.dumps(result, sort_keys=True),
                 int(reported), citation))
            sid = int(cur.lastrowid or 0)
            con.executemany("INSERT INTO metrics VALUES (?,?,?,?,?)", [(sid, *r) for r in _flatten(report)])
            con.execute("COMMIT")
        except BaseException:
            if con.in_transaction:
                con.execute("ROLLBACK")
            raise
    return Recorded(sid, "replaced" if row is not None else "added", int(row[0]) if row is not None else None)


def remove(path: str | Path, ids: list[int], timeout_s: float = 60.0) -> list[int]:
    """Remove the submissions ``ids`` and their metrics in one transaction; returns the ids removed.

    Raises:
        ResultsDbError: an id that is not in the database (nothing is removed then).
    """
    if not Path(path).is_file():
        raise ResultsDbError(f"{path}: no such results database")
    with connect(path, timeout_s) as con:
        con.execute("BEGIN IMMEDIATE")
        have = {int(r[0]) for r in con.execute("SELECT id FROM submissions")}
        missing = [i for i in ids if i not in have]
        if missing:
            con.execute("ROLLBACK")
            raise ResultsDbError(f"{path}: no submission {', '.join(map(str, missing))} (thermalbench db list shows them)")
        for i in ids:
            con.execute("DELETE FROM metrics WHERE submission_id=?", (i,))
            con.execute("DELETE FROM submissions WHERE id=?", (i,))
        con.execute("COMMIT")
    return list(ids)


def submissions(path: str | Path) -> list[Stored]:
    """Every row of ``submissions`` with its report, oldest first.

    Raises:
        ResultsDbError: no such database, or a row whose report this thermalbench cannot read.
    """
    if not Path(path).is_file():
        raise ResultsDbError(f"{path}: no such results database")
    check_results_db(path)
    try:  # read-only: a reader never takes the write lock, so it never waits behind a scorer (WAL)
        con = sqlite3.connect(f"file:{Path(path).absolute()}?mode=ro", uri=True, timeout=60.0)
        try:
            rows = con.execute("SELECT id, reported, citation, result FROM submissions ORDER BY id").fetchall()
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise ResultsDbError(f"{path}: cannot read the results database: {exc}") from exc
    out = []
    for sid, rep, cite, text in rows:
        try:
            out.append(Stored(int(sid), bool(rep), cite, ScoreReport.from_json(json.loads(text), f"{path}: submission {sid}")))
        except ConfigError as exc:
            raise ResultsDbError(str(exc)) from exc
    return out


__all__ = ["Recorded", "ResultsDbError", "SCHEMA_VERSION", "Stored", "check_results_db", "connect", "record", "remove",
           "submissions"]
