"""The evaluation server's state in one SQLite database: teams, their API tokens (their sha256 only), the uploaded
submissions and the scoring queue.

Schema (``STORE_VERSION`` 1)::

    store_meta(key, value)                          -- 'store_version'
    teams(id, name UNIQUE, created_ns)
    tokens(token_sha256 PRIMARY KEY, team_id, created_ns)
    uploads(id, team_id, sha256, size, path, benchmark_config, uploaded_ns,
            state,                                  -- queued | scoring | scored | failed
            lease_owner, lease_until_ns, attempts, error, score_json, scored_ns, public)

A job is claimed in one write transaction (``BEGIN IMMEDIATE``): the oldest queued upload, or the oldest whose lease
ran out (its worker died: a worker killed with ``kill -9`` leaves its upload ``scoring``). Its result is recorded only
by the worker that holds the lease, in the transaction that ends the job; so however often a worker dies, a
submission's score lands once. Times are int64 nanoseconds since the epoch (UTC).
"""

from __future__ import annotations

import hashlib
import os
import secrets
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from thermalbench.errors import ThermalBenchError

STORE_VERSION = 1
DAY_NS = 86_400 * 10**9
_NAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")
_SCHEMA = """
CREATE TABLE IF NOT EXISTS store_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS teams (
    id INTEGER PRIMARY KEY AUTOINCREMENT, name TEXT NOT NULL UNIQUE, created_ns INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS tokens (
    token_sha256 TEXT PRIMARY KEY, team_id INTEGER NOT NULL REFERENCES teams(id), created_ns INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS uploads (
    id INTEGER PRIMARY KEY AUTOINCREMENT, team_id INTEGER NOT NULL REFERENCES teams(id),
    sha256 TEXT NOT NULL, size INTEGER NOT NULL, path TEXT NOT NULL, benchmark_config TEXT NOT NULL,
    uploaded_ns INTEGER NOT NULL, state TEXT NOT NULL DEFAULT 'queued', lease_owner TEXT, lease_until_ns INTEGER,
    attempts INTEGER NOT NULL DEFAULT 0, error TEXT, score_json TEXT, scored_ns INTEGER,
    public INTEGER NOT NULL DEFAULT 0);
CREATE INDEX IF NOT EXISTS uploads_state ON uploads(state, id);
CREATE INDEX IF NOT EXISTS uploads_team ON uploads(team_id, uploaded_ns);
"""
STATES = ("queued", "scoring", "scored", "failed")


class StoreError(ThermalBenchError):
    """The server's database cannot be opened, or an operation on it is refused."""


class LimitError(StoreError):
    """A team reached its daily number of uploads."""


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


def _upload(row: sqlite3.Row) -> Upload:
    d = dict(row)
    d["public"] = bool(d["public"])
    return Upload(**d)


class Store:
    """One connection to the server's database (:func:`open_store`); every method is one transaction."""

    def __init__(self, con: sqlite3.Connection, path: Path) -> None:
        self._con = con
        self.path = path

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """A write transaction that takes the lock up front, so two writers never interleave."""
        con = self._con
        try:
            con.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            raise StoreError(f"{self.path}: the server database stayed locked: {exc}") from exc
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
                raise StoreError(f"{self.path}: a team {name!r} exists already")
            cur = con.execute("INSERT INTO teams (name, created_ns) VALUES (?, ?)", (name, now))
            team = Team(int(cur.lastrowid or 0), name)
            con.execute("INSERT INTO tokens (token_sha256, team_id, created_ns) VALUES (?, ?, ?)",
                        (token_digest(token), team.id, now))
        return NewTeam(team, token)

    def team_for_token(self, token: str) -> Team | None:
        """The team whose API token this is, or None (no such token)."""
        row = self._con.execute("SELECT t.id, t.name FROM tokens k JOIN teams t ON t.id = k.team_id "
                                "WHERE k.token_sha256 = ?", (token_digest(token),)).fetchone()
        return Team(int(row["id"]), str(row["name"])) if row else None

    def teams(self) -> list[Team]:
        return [Team(int(r["id"]), str(r["name"])) for r in self._con.execute("SELECT id, name FROM teams ORDER BY id")]

    # ----------------------------------------------------------- uploads
    def add_upload(self, team: Team, sha256: str, size: int, path: str, benchmark_config: str, daily_limit: int,
                   now_ns: int | None = None) -> Upload:
        """Queue an upload (its archive already stored at ``path`` and checked).

        Raises:
            LimitError: the team uploaded ``daily_limit`` archives in the last 24 hours.
        """
        now = time.time_ns() if now_ns is None else now_ns
        with self._write() as con:
            (n,) = con.execute("SELECT COUNT(*) FROM uploads WHERE team_id = ? AND uploaded_ns > ?",
                               (team.id, now - DAY_NS)).fetchone()
            if n >= daily_limit:
                raise LimitError(f"team {team.name!r}: {n} uploads in the last 24 hours, the daily limit is "
                                 f"{daily_limit}")
            cur = con.execute("INSERT INTO uploads (team_id, sha256, size, path, benchmark_config, uploaded_ns) "
                              "VALUES (?, ?, ?, ?, ?, ?)", (team.id, sha256, size, path, benchmark_config, now))
            upload_id = int(cur.lastrowid or 0)
        return self.upload(upload_id)

    def upload(self, upload_id: int) -> Upload:
        """Raises: StoreError: no such upload."""
        row = self._con.execute("SELECT * FROM uploads WHERE id = ?", (upload_id,)).fetchone()
        if row is None:
            raise StoreError(f"no upload {upload_id}")
        return _upload(row)

    def team_upload(self, team: Team, upload_id: int) -> Upload:
        """One of ``team``'s uploads.

        Raises:
            StoreError: no such upload. ForbiddenError: another team's.
        """
        up = self.upload(upload_id)
        if up.team_id != team.id:
            raise ForbiddenError(f"upload {upload_id} is another team's")
        return up

    def uploads(self, team_id: int | None = None, state: str | None = None, public: bool | None = None
                ) -> list[Upload]:
        where, args = [], []
        for col, val in (("team_id", team_id), ("state", state), ("public", None if public is None else int(public))):
            if val is not None:
                where.append(f"{col} = ?")
                args.append(val)
        sql = "SELECT * FROM uploads" + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY id"
        return [_upload(r) for r in self._con.execute(sql, args)]

    def published_key(self) -> tuple[str, int]:
        """What the published board depends on: the ids of the published scored uploads and the number of teams
        (a cache of the board is current while this is unchanged)."""
        row = self._con.execute("SELECT group_concat(id) AS ids FROM (SELECT id FROM uploads WHERE state = 'scored' "
                                "AND public = 1 ORDER BY id)").fetchone()
        (teams,) = self._con.execute("SELECT COUNT(*) FROM teams").fetchone()
        return str(row["ids"] or ""), int(teams)

    def publish(self, team: Team, upload_id: int, public: bool = True) -> Upload:
        """Make one of ``team``'s scored uploads public on the leaderboard (or private again).

        Raises:
            ForbiddenError: another team's. StoreError: not scored.
        """
        with self._write() as con:
            row = con.execute("SELECT team_id, state FROM uploads WHERE id = ?", (upload_id,)).fetchone()
            if row is None:
                raise StoreError(f"no upload {upload_id}")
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
        with self._write() as con:
            while True:
                row = con.execute("SELECT id, attempts FROM uploads WHERE state = 'queued' OR (state = 'scoring' AND "
                                  "lease_until_ns <= ?) ORDER BY id LIMIT 1", (now,)).fetchone()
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
        for r in self._con.execute("SELECT state, COUNT(*) AS n FROM uploads GROUP BY state"):
            got[str(r["state"])] = int(r["n"])
        return got


@contextmanager
def open_store(path: str | Path, timeout_s: float = 30.0) -> Iterator[Store]:
    """The server's database at ``path``, created with its schema where absent.

    Raises:
        StoreError: a file that is not a thermalbench server database (or one of another version), or unreadable.
    """
    path = Path(path)
    try:
        con = sqlite3.connect(path, timeout=timeout_s, isolation_level=None)
    except sqlite3.Error as exc:
        raise StoreError(f"{path}: cannot open the server database: {exc}") from exc
    con.row_factory = sqlite3.Row
    try:
        try:
            con.execute("PRAGMA journal_mode=WAL")
            con.execute("PRAGMA foreign_keys=ON")
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{path}: not a thermalbench server database ({exc})") from exc
        if tables and "store_meta" not in tables:
            raise StoreError(f"{path}: an SQLite database, but not a thermalbench server database (tables: "
                             f"{', '.join(sorted(tables))})")
        store = Store(con, path)
        with store._write() as c:
            for stmt in filter(str.strip, _SCHEMA.split(";")):
                c.execute(stmt)
            row = c.execute("SELECT value FROM store_meta WHERE key = 'store_version'").fetchone()
            if row is None:
                c.execute("INSERT INTO store_meta VALUES ('store_version', ?)", (str(STORE_VERSION),))
            elif row["value"] != str(STORE_VERSION):
                raise StoreError(f"{path}: server database version {row['value']}; this thermalbench reads "
                                 f"{STORE_VERSION}")
        yield store
    finally:
        con.close()


__all__ = ["STORE_VERSION", "ForbiddenError", "LimitError", "NewTeam", "Store", "StoreError", "Team", "Upload",
           "open_store", "token_digest"]
