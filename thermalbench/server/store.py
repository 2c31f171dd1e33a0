"""The evaluation server's state in one database, SQLite (a file, the default) or PostgreSQL (a ``postgresql://``
URL), through the same code (:mod:`thermalbench.server.sql`): teams, their API tokens (their sha256 only), the
uploaded submissions and the scoring queue.

Schema (``STORE_VERSION`` 2; a version-1 store gains the ``refusals`` table when opened)::

    store_meta(key, value)                          -- 'store_version'
    teams(id, name UNIQUE, created_ns)
    tokens(token_sha256 PRIMARY KEY, team_id, created_ns)
    uploads(id, team_id, sha256, size, path, benchmark_config, uploaded_ns,
            state,                                  -- queued | scoring | scored | failed
            lease_owner, lease_until_ns, attempts, error, score_json, scored_ns, public)
    refusals(id, team_id, refused_ns, size, reason) -- uploads refused before they were stored (their own limit)

A job is claimed in one write transaction (write transactions are serialised: SQLite's ``BEGIN IMMEDIATE``,
PostgreSQL's advisory lock): the oldest queued upload, or the oldest whose lease
ran out (its worker died: a worker killed with ``kill -9`` leaves its upload ``scoring``). Its result is recorded only
by the worker that holds the lease, in the transaction that ends the job; so however often a worker dies, a
submission's score lands once. Times are int64 nanoseconds since the epoch (UTC).
"""

from __future__ import annotations

import hashlib
import os
import secrets
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thermalbench.server.sql import Connection, DatabaseError, StoreError, connect, describe

STORE_VERSION = 2
DAY_NS = 86_400 * 10**9
_NAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")
# {serial}: the dialect's auto-numbered key; BIGINT is a 64-bit integer in both (SQLite: INTEGER affinity)
_SCHEMA = """
CREATE TABLE IF NOT EXISTS store_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS teams (
    id {serial}, name TEXT NOT NULL UNIQUE, created_ns BIGINT NOT NULL);
CREATE TABLE IF NOT EXISTS tokens (
    token_sha256 TEXT PRIMARY KEY, team_id BIGINT NOT NULL REFERENCES teams(id), created_ns BIGINT NOT NULL);
CREATE TABLE IF NOT EXISTS uploads (
    id {serial}, team_id BIGINT NOT NULL REFERENCES teams(id),
    sha256 TEXT NOT NULL, size BIGINT NOT NULL, path TEXT NOT NULL, benchmark_config TEXT NOT NULL,
    uploaded_ns BIGINT NOT NULL, state TEXT NOT NULL DEFAULT 'queued', lease_owner TEXT, lease_until_ns BIGINT,
    attempts INTEGER NOT NULL DEFAULT 0, error TEXT, score_json TEXT, scored_ns BIGINT,
    public INTEGER NOT NULL DEFAULT 0);
CREATE INDEX IF NOT EXISTS uploads_state ON uploads(state, id);
CREATE INDEX IF NOT EXISTS uploads_team ON uploads(team_id, uploaded_ns);
""" + """
CREATE TABLE IF NOT EXISTS refusals (
    id {serial}, team_id BIGINT NOT NULL REFERENCES teams(id), refused_ns BIGINT NOT NULL, size BIGINT NOT NULL,
    reason TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS refusals_team ON refusals(team_id, refused_ns);
"""
# what a store of each earlier version needs to become the current one
_MIGRATIONS = {"1": _SCHEMA[_SCHEMA.index("CREATE TABLE IF NOT EXISTS refusals"):]}
STATES = ("queued", "scoring", "scored", "failed")


class NotFoundError(StoreError):
    """No upload of that id."""


class LimitError(StoreError):
    """A team reached its daily number of uploads, or of refused uploads."""


class ForbiddenError(StoreError):
    """A team asked for what is another team's."""


@dataclass(frozen=True)
class Team:
    id: int
    name: str


@dataclass(frozen=True)
class NewTeam:
    """A team just added, with its API token: shown once, stored only as its sha256."""

    team: Team
    token: str


@dataclass(frozen=True)
class Upload:
    id: int
    team_id: int
    sha256: str
    size: int
    path: str
    benchmark_config: str
    uploaded_ns: int
    state: str
    lease_owner: str | None
    lease_until_ns: int | None
    attempts: int
    error: str | None
    score_json: str | None
    scored_ns: int | None
    public: bool


def token_digest(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs: a zombie (killed, not yet reaped: in a container without an init process
    nobody reaps it) is gone."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rpartition(")")[2].split()[:1] != ["Z"]


def _add_token(con: Connection, team: Team, token: str, now_ns: int) -> None:
    """Record ``token`` for ``team``: its sha256 only."""
    con.execute("INSERT INTO tokens (token_sha256, team_id, created_ns) VALUES (?, ?, ?)",
                (token_digest(token), team.id, now_ns))


def _check_id(upload_id: int) -> None:
    """An id no upload can have (ids are positive 64-bit integers, as both databases store them) is not found."""
    if not 0 < upload_id < 2**63:
        raise NotFoundError(f"no upload {str(upload_id)[:30]}")


def _upload(row: Any) -> Upload:
    d = dict(row)
    d["public"] = bool(d["public"])
    return Upload(**d)


class Store:
    """One connection to the server's database (:func:`open_store`); every method is one transaction.
    ``where``: the database for messages (a PostgreSQL URL without its password)."""

    def __init__(self, con: Connection) -> None:
        self._con = con
        self.where = con.where
        self.dialect = con.dialect

    @contextmanager
    def _write(self) -> Iterator[Connection]:
        """A write transaction that takes the store's write lock up front, so two writers never interleave."""
        con = self._con
        con.begin_write()
        try:
            yield con
        except BaseException:
            con.rollback()
            raise
        con.commit()

    # ------------------------------------------------------------- teams
    def add_team(self, name: str, now_ns: int | None = None) -> NewTeam:
        """A new team and its API token.

        Raises:
            StoreError: the name is not 1-64 characters of ``A-Z a-z 0-9 . _ -``, or a team has it.
        """
        if not (isinstance(name, str) and 0 < len(name) <= 64 and set(name) <= _NAME_CHARS):
            raise StoreError(f"team name {str(name)[:70]!r}: 1-64 characters of A-Z a-z 0-9 . _ - are allowed")
        now = time.time_ns() if now_ns is None else now_ns
        token = secrets.token_urlsafe(32)
        with self._write() as con:
            if con.execute("SELECT 1 FROM teams WHERE name = ?", (name,)).fetchone():
                raise StoreError(f"{self.where}: a team {name!r} exists already")
            (row,) = con.execute("INSERT INTO teams (name, created_ns) VALUES (?, ?) RETURNING id",
                                 (name, now)).fetchall()
            team = Team(int(row["id"]), name)
            _add_token(con, team, token, now)
        return NewTeam(team, token)

    def rotate_token(self, name: str, now_ns: int | None = None) -> NewTeam:
        """A new API token for team ``name``; its earlier tokens stop working at once (a leaked token, a member who
        left). The team keeps its uploads.

        Raises:
            StoreError: no team of that name.
        """
        now = time.time_ns() if now_ns is None else now_ns
        token = secrets.token_urlsafe(32)
        with self._write() as con:
            row = con.execute("SELECT id, name FROM teams WHERE name = ?", (name,)).fetchone()
            if row is None:
                raise StoreError(f"{self.where}: no team {str(name)[:70]!r}")
            team = Team(int(row["id"]), str(row["name"]))
            con.execute("DELETE FROM tokens WHERE team_id = ?", (team.id,))
            _add_token(con, team, token, now)
        return NewTeam(team, token)

    def team_for_token(self, token: str) -> Team | None:
        """The team whose API token this is, or None (no such token)."""
        row = self._con.execute("SELECT t.id, t.name FROM tokens k JOIN teams t ON t.id = k.team_id "
                                "WHERE k.token_sha256 = ?", (token_digest(token),)).fetchone()
        return Team(int(row["id"]), str(row["name"])) if row else None

    def teams(self) -> list[Team]:
        rows = self._con.execute("SELECT id, name FROM teams ORDER BY id").fetchall()
        return [Team(int(r["id"]), str(r["name"])) for r in rows]

    # ----------------------------------------------------------- uploads
    def add_upload(self, team: Team, sha256: str, size: int, path: str, benchmark_config: str, daily_limit: int,
                   now_ns: int | None = None) -> Upload:
        """Queue an upload (its archive already stored at ``path`` and checked).

        Raises:
            LimitError: the team uploaded ``daily_limit`` archives in the last 24 hours.
        """
        now = time.time_ns() if now_ns is None else now_ns
        with self._write() as con:
            n = int(con.execute("SELECT COUNT(*) AS n FROM uploads WHERE team_id = ? AND uploaded_ns > ?",
                                (team.id, now - DAY_NS)).fetchone()["n"])
            if n >= daily_limit:
                raise LimitError(f"team {team.name!r}: {n} uploads in the last 24 hours, the daily limit is "
                                 f"{daily_limit}")
            (row,) = con.execute("INSERT INTO uploads (team_id, sha256, size, path, benchmark_config, uploaded_ns) "
                                 "VALUES (?, ?, ?, ?, ?, ?) RETURNING id",
                                 (team.id, sha256, size, path, benchmark_config, now)).fetchall()
            upload_id = int(row["id"])
        return self.upload(upload_id)

    def check_limits(self, team: Team, daily_limit: int, daily_refusals: int, now_ns: int | None = None) -> None:
        """Whether ``team`` may upload now: fewer than ``daily_limit`` uploads and ``daily_refusals`` refused uploads
        in the last 24 hours (checked before a request's body is read, so a team at a limit costs nothing more).

        Raises:
            LimitError: naming the limit reached.
        """
        now = time.time_ns() if now_ns is None else now_ns
        for table, col, limit, what in (("uploads", "uploaded_ns", daily_limit, "uploads"),
                                        ("refusals", "refused_ns", daily_refusals, "refused uploads")):
            n = int(self._con.execute(f"SELECT COUNT(*) AS n FROM {table} WHERE team_id = ? AND {col} > ?",
                                      (team.id, now - DAY_NS)).fetchone()["n"])
            if n >= limit:
                raise LimitError(f"team {team.name!r}: {n} {what} in the last 24 hours, the daily limit is {limit}")

    def refuse(self, team: Team, size: int, reason: str, now_ns: int | None = None) -> None:
        """Record that an upload of ``team`` was refused (it counts toward the daily limit of refusals)."""
        now = time.time_ns() if now_ns is None else now_ns
        with self._write() as con:
            con.execute("INSERT INTO refusals (team_id, refused_ns, size, reason) VALUES (?, ?, ?, ?)",
                        (team.id, now, size, reason[:2000]))

    def upload(self, upload_id: int) -> Upload:
        """Raises: NotFoundError: no such upload."""
        _check_id(upload_id)
        row = self._con.execute("SELECT * FROM uploads WHERE id = ?", (upload_id,)).fetchone()
        if row is None:
            raise NotFoundError(f"no upload {upload_id}")
        return _upload(row)

    def team_upload(self, team: Team, upload_id: int) -> Upload:
        """One of ``team``'s uploads.

        Raises:
            NotFoundError: no such upload. ForbiddenError: another team's.
        """
        up = self.upload(upload_id)
        if up.team_id != team.id:
            raise ForbiddenError(f"upload {upload_id} is another team's")
        return up

    def uploads(self, team_id: int | None = None, state: str | None = None, public: bool | None = None
                ) -> list[Upload]:
        where: list[str] = []
        args: list[Any] = []
        for col, val in (("team_id", team_id), ("state", state), ("public", None if public is None else int(public))):
            if val is not None:
                where.append(f"{col} = ?")
                args.append(val)
        sql = "SELECT * FROM uploads" + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY id"
        return [_upload(r) for r in self._con.execute(sql, args).fetchall()]

    def published_key(self) -> tuple[str, int]:
        """What the published board depends on: the ids of the published scored uploads and the number of teams
        (a cache of the board is current while this is unchanged)."""
        ids = self._con.execute("SELECT id FROM uploads WHERE state = 'scored' AND public = 1 ORDER BY id").fetchall()
        teams = self._con.execute("SELECT COUNT(*) AS n FROM teams").fetchone()["n"]
        return ",".join(str(r["id"]) for r in ids), int(teams)

    def publish(self, team: Team, upload_id: int, public: bool = True) -> Upload:
        """Make one of ``team``'s scored uploads public on the leaderboard (or private again).

        Raises:
            ForbiddenError: another team's. StoreError: not scored.
        """
        _check_id(upload_id)
        with self._write() as con:
            row = con.execute("SELECT team_id, state FROM uploads WHERE id = ?", (upload_id,)).fetchone()
            if row is None:
                raise NotFoundError(f"no upload {upload_id}")
            if row["team_id"] != team.id:
                raise ForbiddenError(f"upload {upload_id} is another team's")
            if row["state"] != "scored":
                raise StoreError(f"upload {upload_id} is {row['state']}; only a scored upload can be published")
            con.execute("UPDATE uploads SET public = ? WHERE id = ?", (int(public), upload_id))
        return self.upload(upload_id)

    # ------------------------------------------------------------- queue
    def claim(self, worker: str, lease_ns: int, now_ns: int | None = None, max_attempts: int = 3) -> Upload | None:
        """The next upload to score, leased to ``worker`` until ``now + lease_ns``: the oldest queued one, or the
        oldest whose lease ran out (its worker died); None when there is none. An upload whose scoring was
        interrupted ``max_attempts`` times is failed instead (it may be what kills the workers)."""
        now = time.time_ns() if now_ns is None else now_ns
        claimable = ("SELECT id, attempts FROM uploads WHERE state = 'queued' OR (state = 'scoring' AND "
                     "lease_until_ns <= ?) ORDER BY id LIMIT 1")
        if self._con.execute(claimable, (now,)).fetchone() is None:
            return None  # an idle worker's poll reads, and never takes the write lock
        with self._write() as con:
            while True:
                row = con.execute(claimable, (now,)).fetchone()
                if row is None:
                    return None
                if row["attempts"] < max_attempts:
                    break
                con.execute("UPDATE uploads SET state = 'failed', error = ?, scored_ns = ?, lease_owner = NULL, "
                            "lease_until_ns = NULL WHERE id = ?",
                            (f"its scoring was interrupted {row['attempts']} times", now, row["id"]))
            con.execute("UPDATE uploads SET state = 'scoring', lease_owner = ?, lease_until_ns = ?, "
                        "attempts = attempts + 1 WHERE id = ?", (worker, now + lease_ns, row["id"]))
            upload_id = int(row["id"])
        return self.upload(upload_id)

    def recover(self, host: str) -> list[int]:
        """Put back in the queue the uploads leased to workers of ``host`` (names ``host:pid:...``) whose process is
        gone: a restarted server takes over at once what its killed workers held, instead of waiting out their
        leases. Returns their ids."""
        back = []
        with self._write() as con:
            for row in con.execute("SELECT id, lease_owner FROM uploads WHERE state = 'scoring'").fetchall():
                owner_host, _, rest = str(row["lease_owner"] or "").partition(":")
                pid = rest.partition(":")[0]
                if owner_host != host or not pid.isdigit():
                    continue
                if _alive(int(pid)):
                    continue
                con.execute("UPDATE uploads SET state = 'queued', lease_owner = NULL, lease_until_ns = NULL "
                            "WHERE id = ?", (row["id"],))
                back.append(int(row["id"]))
        return back

    def finish(self, upload_id: int, worker: str, score_json: str | None = None, error: str | None = None,
               now_ns: int | None = None) -> bool:
        """End ``worker``'s job: ``scored`` with ``score_json``, or ``failed`` with ``error`` (the submission's
        fault: a validation or scoring error). False, and nothing recorded, where the worker no longer holds the
        lease (it ran out and another worker took the upload)."""
        if (score_json is None) == (error is None):
            raise StoreError("finish: give the score or the error, one of them")
        now = time.time_ns() if now_ns is None else now_ns
        with self._write() as con:
            cur = con.execute("UPDATE uploads SET state = ?, score_json = ?, error = ?, scored_ns = ?, "
                              "lease_owner = NULL, lease_until_ns = NULL WHERE id = ? AND state = 'scoring' "
                              "AND lease_owner = ?", ("scored" if error is None else "failed", score_json, error,
                                                      now, upload_id, worker))
            return cur.rowcount == 1

    def counts(self) -> dict[str, int]:
        """Uploads per state."""
        got = dict.fromkeys(STATES, 0)
        for r in self._con.execute("SELECT state, COUNT(*) AS n FROM uploads GROUP BY state").fetchall():
            got[str(r["state"])] = int(r["n"])
        return got


@contextmanager
def open_store(target: str | Path, timeout_s: float = 30.0) -> Iterator[Store]:
    """The server's database: an SQLite file at path ``target`` (created where absent) or the PostgreSQL database of
    a ``postgresql://`` URL; its schema is created where absent (in one write transaction, only then: opening a
    current store writes nothing, so a reader never waits for a writer).

    Raises:
        StoreError: a database that is not a thermalbench server database (or one of another version).
        DatabaseError: it cannot be reached or read (a URL without psycopg installed, among others).
    """
    con = connect(target, timeout_s)
    try:
        store = Store(con)
        try:
            tables = con.tables()
        except DatabaseError as exc:
            raise StoreError(f"{describe(target)}: not a thermalbench server database ({exc})") from exc
        if tables and "store_meta" not in tables:
            kind = "an SQLite" if con.dialect == "sqlite" else "a PostgreSQL"
            raise StoreError(f"{describe(target)}: {kind} database, but not a thermalbench server database (tables: "
                             f"{', '.join(sorted(tables))})")
        version = _version(con) if "store_meta" in tables else None
        if version is None:
            with store._write() as c:  # a new store (another process may be creating it too: its lock decides)
                for stmt in filter(str.strip, _SCHEMA.format(serial=c.serial()).split(";")):
                    c.execute(stmt)
                version = _version(c) if "store_meta" in c.tables() else None
                if version is None:
                    version = str(STORE_VERSION)
                    c.execute("INSERT INTO store_meta VALUES ('store_version', ?)", (version,))
        if version in _MIGRATIONS:
            with store._write() as c:
                if _version(c) == version:  # not migrated meanwhile by another process
                    for stmt in filter(str.strip, _MIGRATIONS[version].format(serial=c.serial()).split(";")):
                        c.execute(stmt)
                    c.execute("UPDATE store_meta SET value = ? WHERE key = 'store_version'", (str(STORE_VERSION),))
                version = _version(c)
        if version != str(STORE_VERSION):
            raise StoreError(f"{describe(target)}: server database version {version}; this thermalbench reads "
                             f"{STORE_VERSION}")
        yield store
    finally:
        con.close()


def _version(con: Connection) -> str | None:
    """The store's version, or None where ``store_meta`` has no row for it yet."""
    row = con.execute("SELECT value FROM store_meta WHERE key = 'store_version'").fetchone()
    return None if row is None else str(row["value"])


__all__ = ["STORE_VERSION", "DatabaseError", "ForbiddenError", "LimitError", "NewTeam", "NotFoundError", "Store",
           "StoreError", "Team", "Upload", "open_store", "token_digest"]
