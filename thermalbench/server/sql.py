"""The two databases the evaluation server runs on, behind one small connection interface: SQLite (a file, the
default) and PostgreSQL (a server, for several web hosts or a managed database). :mod:`thermalbench.server.store`
writes its SQL once, with ``?`` placeholders and the types both know; this module connects, translates the
placeholders, takes the write lock and names the tables.

A target is a path (SQLite) or a ``postgresql://`` URL (PostgreSQL, through psycopg 3: the ``server`` extra).
Write transactions are serialised in both, so the queue's claim reads and updates with nobody in between: SQLite
takes its database lock up front (``BEGIN IMMEDIATE``); PostgreSQL takes one transaction-scoped advisory lock
(``pg_advisory_xact_lock``) at ``BEGIN``. Reads run outside transactions (autocommit), each on its own snapshot.
"""

from __future__ import annotations

import sqlite3
from abc import ABC, abstractmethod
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any, Protocol

from thermalbench.errors import ThermalBenchError

#: the advisory lock key every write transaction of a PostgreSQL store takes ("tbst" in ASCII)
PG_LOCK_KEY = 0x74627374
_PG_PREFIXES = ("postgresql://", "postgres://")


class StoreError(ThermalBenchError):
    """The server's database cannot be opened, or an operation on it is refused."""


class DatabaseError(StoreError):
    """The server's database cannot be reached or read, or a statement on it failed (not the request's fault)."""


class Cursor(Protocol):
    @property
    def rowcount(self) -> int: ...

    def fetchone(self) -> Any: ...

    def fetchall(self) -> list[Any]: ...


def is_postgres(target: str | Path) -> bool:
    """Whether ``target`` names a PostgreSQL database (a ``postgresql://`` URL) rather than an SQLite file."""
    return isinstance(target, str) and target.startswith(_PG_PREFIXES)


def describe(target: str | Path) -> str:
    """``target`` for messages: an SQLite path as it is, a PostgreSQL URL without its password."""
    if not is_postgres(target):
        return str(target)
    from urllib.parse import urlsplit

    u = urlsplit(str(target))
    host = u.hostname or ""
    netloc = (f"{u.username}@" if u.username else "") + host + (f":{u.port}" if u.port else "")
    return f"postgresql://{netloc}{u.path}"


@lru_cache(maxsize=64)
def _pg_sql(sql: str) -> str:
    """``?`` placeholders as psycopg's ``%s`` (the store's SQL has no literal ``?`` or ``%``)."""
    return sql.replace("%", "%%").replace("?", "%s")


class Connection(ABC):
    """One connection, SQLite or PostgreSQL: rows read by column name (``row["id"]``, ``dict(row)``). The two
    subclasses below are the only implementations."""

    dialect: str
    where: str

    @abstractmethod
    def execute(self, sql: str, args: Sequence[Any] = ()) -> Cursor:
        """Run one statement, its parameters given as ``?`` placeholders."""

    @abstractmethod
    def begin_write(self) -> None:
        """Open a write transaction that holds the store's one write lock until :meth:`commit` or :meth:`rollback`.

        Raises:
            DatabaseError: the lock stayed taken past the connection's timeout.
        """

    @abstractmethod
    def commit(self) -> None:
        """End the write transaction, keeping what it wrote."""

    @abstractmethod
    def rollback(self) -> None:
        """End the write transaction, undoing what it wrote."""

    @abstractmethod
    def close(self) -> None:
        """Close the connection."""

    @abstractmethod
    def tables(self) -> set[str]:
        """The names of the tables in the store's database (PostgreSQL: its current schema)."""

    @abstractmethod
    def serial(self) -> str:
        """The column type of an auto-numbered primary key."""


class SQLiteConnection(Connection):
    dialect = "sqlite"

    def __init__(self, path: Path, timeout_s: float) -> None:
        self.where = str(path)
        try:
            self._con = sqlite3.connect(path, timeout=timeout_s, isolation_level=None, check_same_thread=False)
        except sqlite3.Error as exc:
            raise DatabaseError(f"{path}: cannot open the server database: {exc}") from exc
        self._con.row_factory = sqlite3.Row
        try:
            self._con.execute("PRAGMA journal_mode=WAL")
            self._con.execute("PRAGMA foreign_keys=ON")
        except sqlite3.DatabaseError as exc:
            self._con.close()
            raise DatabaseError(f"{path}: not a thermalbench server database ({exc})") from exc

    def execute(self, sql: str, args: Sequence[Any] = ()) -> Cursor:
        try:
            return self._con.execute(sql, tuple(args))
        except sqlite3.Error as exc:
            raise DatabaseError(f"{self.where}: {exc}") from exc

    def begin_write(self) -> None:
        try:
            self._con.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            raise DatabaseError(f"{self.where}: the server database stayed locked: {exc}") from exc

    def commit(self) -> None:
        self._con.commit()

    def rollback(self) -> None:
        self._con.rollback()

    def close(self) -> None:
        self._con.close()

    def tables(self) -> set[str]:
        return {str(r[0]) for r in self.execute("SELECT name FROM sqlite_master WHERE type = 'table'").fetchall()}

    def serial(self) -> str:
        return "INTEGER PRIMARY KEY AUTOINCREMENT"  # the rowid, never reused


class PostgresConnection(Connection):
    dialect = "postgresql"

    def __init__(self, url: str, timeout_s: float) -> None:
        self.where = describe(url)
        try:
            import psycopg
            from psycopg.rows import dict_row
        except ImportError as exc:
            raise DatabaseError(f"{self.where}: a PostgreSQL database needs psycopg: pip install "
                                f"'thermalbench[server]' ({exc.name} is missing)") from exc
        self._errors: type[Exception] = psycopg.Error
        try:
            self._con: Any = psycopg.connect(url, autocommit=True, row_factory=dict_row,
                                             connect_timeout=max(1, int(timeout_s)))
            # a write waits at most timeout_s for the store's lock, as SQLite's busy timeout does
            self._con.execute(f"SET lock_timeout = {int(timeout_s * 1000)}")
        except psycopg.Error as exc:
            raise DatabaseError(f"{self.where}: cannot open the server database: "
                                f"{str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}"
                                ) from exc

    def execute(self, sql: str, args: Sequence[Any] = ()) -> Cursor:
        try:
            cur: Cursor = self._con.execute(_pg_sql(sql), tuple(args))
        except self._errors as exc:
            raise DatabaseError(f"{self.where}: {str(exc).strip().splitlines()[0] if str(exc).strip() else exc!r}"
                                ) from exc
        return cur

    def begin_write(self) -> None:
        self.execute("BEGIN")
        try:
            self.execute("SELECT pg_advisory_xact_lock(?)", (PG_LOCK_KEY,))
        except DatabaseError as exc:
            self.rollback()
            raise DatabaseError(f"the server database stayed locked: {exc}") from exc

    def commit(self) -> None:
        self.execute("COMMIT")

    def rollback(self) -> None:
        try:
            self._con.execute("ROLLBACK")
        except self._errors:  # the connection is gone: nothing to undo
            pass

    def close(self) -> None:
        self._con.close()

    def tables(self) -> set[str]:
        # pg_catalog, not information_schema: the same names in a tenth of the time (a query on every open)
        rows = self.execute("SELECT tablename FROM pg_catalog.pg_tables WHERE schemaname = current_schema()").fetchall()
        return {str(r["tablename"]) for r in rows}

    def serial(self) -> str:
        return "BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY"


def connect(target: str | Path, timeout_s: float = 30.0) -> Connection:
    """A connection to ``target``: a ``postgresql://`` URL, else the path of an SQLite file (created where absent).

    Raises:
        DatabaseError: it cannot be opened (or psycopg is missing for a URL).
    """
    if is_postgres(target):
        return PostgresConnection(str(target), timeout_s)
    return SQLiteConnection(Path(target), timeout_s)


__all__ = ["Connection", "DatabaseError", "PG_LOCK_KEY", "PostgresConnection", "SQLiteConnection", "StoreError",
           "connect",
           "describe", "is_postgres"]
