"""The two databases the queue runs on, behind one small interface the `Store` writes its job
logic against once: SQLite in a data directory (one host, one dispatcher) or PostgreSQL at a
``postgresql://`` URL (several dispatchers, on several hosts, sharing one queue).

An engine hides what differs: placeholders (``?`` here, ``%s`` for psycopg), column types
(BLOB/BYTEA, INTEGER/BIGINT for ns times), how a transaction starts and how rows are locked,
where task sequence numbers come from, and the start check. SQLite serialises writers with
``BEGIN IMMEDIATE``, so its row locks are empty; PostgreSQL locks the rows a transaction decides
on (``FOR UPDATE``) and leases with ``FOR UPDATE SKIP LOCKED``.
"""

from __future__ import annotations

import os
import sqlite3
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import urlsplit, urlunsplit

import psycopg
from psycopg.rows import dict_row

from services.dispatcher.sqlite_file import StoreError, lock_directory, open_database

__all__ = [
    "Cursor",
    "Db",
    "Engine",
    "PostgresEngine",
    "SqliteEngine",
    "is_url",
    "open_engine",
    "redact",
]

#: Columns of ``jobs`` added since the first schema, by name, and their definition: a job's
#: estimated work (sample points) and the identity that submitted it. Older queues gain them.
ADDED_COLUMNS = {"work": "work {int} NOT NULL DEFAULT 0", "owner": "owner TEXT"}

#: The queue's tables; ``{int}`` and ``{blob}`` are each engine's 64-bit integer and bytes types.
SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    idem_key TEXT UNIQUE,
    part_name TEXT NOT NULL,
    state TEXT NOT NULL,
    error TEXT,
    base_blobs TEXT NOT NULL,
    result_sha TEXT,
    created_ns {int} NOT NULL,
    updated_ns {int} NOT NULL,
    work {int} NOT NULL DEFAULT 0,
    owner TEXT
);
CREATE TABLE IF NOT EXISTS tasks (
    id TEXT PRIMARY KEY,
    seq {int} NOT NULL,
    job_id TEXT NOT NULL REFERENCES jobs(id),
    stage TEXT NOT NULL,
    shard {int} NOT NULL,
    state TEXT NOT NULL,
    attempts {int} NOT NULL DEFAULT 0,
    not_before_ns {int} NOT NULL DEFAULT 0,
    lease_id TEXT,
    lease_expires_ns {int},
    worker TEXT,
    inputs TEXT NOT NULL,
    outputs TEXT,
    facts TEXT,
    error TEXT,
    UNIQUE (job_id, stage, shard)
);
CREATE INDEX IF NOT EXISTS tasks_ready ON tasks (state, stage, not_before_ns, seq);
CREATE INDEX IF NOT EXISTS tasks_job ON tasks (job_id);
CREATE TABLE IF NOT EXISTS blobs (sha TEXT PRIMARY KEY, data {blob} NOT NULL);
"""

_SCHEMES = ("postgresql://", "postgres://")


class Cursor(Protocol):
    """What a statement gives back: rows that index by column name, and a row count."""

    @property
    def rowcount(self) -> int: ...

    def fetchone(self) -> Any: ...

    def fetchall(self) -> list[Any]: ...


class Db(Protocol):
    """Runs one statement with ``?`` placeholders."""

    def execute(self, sql: str, params: Sequence[Any] = (), /) -> Cursor: ...


class Engine(Protocol):
    """One open database of the queue."""

    #: Where the queue is, for logs and errors (a URL without its password).
    location: str
    #: Appended to a SELECT of rows the transaction will change (empty where writers are
    #: serialised anyway).
    for_update: str
    #: Appended to the lease's SELECT: a row another transaction holds is passed over.
    skip_locked: str
    #: One row with column ``n``: the next task sequence number.
    next_seq: str

    def db(self) -> Db:
        """The connection, for a read outside a transaction."""
        ...

    def transaction(self) -> AbstractContextManager[Db]:
        """One transaction, committed durably on exit or rolled back."""
        ...

    def close(self) -> None: ...


def is_url(location: str | Path) -> bool:
    """Whether ``location`` names a database server rather than a data directory."""
    return isinstance(location, str) and "://" in location


def open_engine(location: str | Path) -> Engine:
    """SQLite in a data directory, or PostgreSQL for a ``postgresql://`` URL."""
    if not is_url(location):
        return SqliteEngine(Path(location))
    url = str(location)
    if not url.startswith(_SCHEMES):
        raise StoreError(
            redact(url),
            "not a store this dispatcher knows",
            "give a data directory (SQLite) or a postgresql://USER@HOST:PORT/DB URL",
        )
    return PostgresEngine(url)


def redact(url: str) -> str:
    """``url`` with its password replaced by ``***``, for messages and logs."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    host = parts.netloc.rpartition("@")[2]
    user = parts.username or ""
    return urlunsplit(parts._replace(netloc=f"{user}:***@{host}"))


class SqliteEngine:
    """``queue.sqlite3`` in a data directory this process owns (`lock_directory`), in WAL mode
    with ``synchronous=FULL``, checked with ``quick_check`` before it is used."""

    for_update = ""
    skip_locked = ""
    next_seq = "SELECT COALESCE(MAX(seq), 0) + 1 AS n FROM tasks"

    def __init__(self, data_dir: Path) -> None:
        self.path = data_dir / "queue.sqlite3"
        self.location = str(self.path)
        self._owner = lock_directory(data_dir, self.path.name)
        try:
            schema = SCHEMA.format(int="INTEGER", blob="BLOB")
            self._db = open_database(data_dir, self.path, schema)
            columns = {row[1] for row in self._db.execute("PRAGMA table_info(jobs)")}
            for name, column in ADDED_COLUMNS.items():
                if name not in columns:  # a queue made before the column existed
                    self._db.execute(f"ALTER TABLE jobs ADD COLUMN {column.format(int='INTEGER')}")
        except BaseException:
            os.close(self._owner)
            raise

    def db(self) -> Db:
        return self._db

    @contextmanager
    def transaction(self) -> Iterator[Db]:
        """``BEGIN IMMEDIATE`` … ``COMMIT`` (or ``ROLLBACK`` on error): one writer at a time."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        try:
            self._db.execute("COMMIT")
        except sqlite3.Error:  # e.g. the fsync failed: leave no transaction open behind it
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
            raise

    def close(self) -> None:
        """Close the database, then give up the data directory to the next dispatcher."""
        self._db.close()
        if self._owner >= 0:  # a second close must not close someone else's descriptor
            os.close(self._owner)
            self._owner = -1


class _PgDb:
    """A psycopg connection that takes the queue's ``?`` placeholders."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn

    def execute(self, sql: str, params: Sequence[Any] = ()) -> Cursor:
        cursor: Cursor = self.conn.execute(sql.replace("?", "%s"), tuple(params))
        return cursor


class PostgresEngine:
    """A PostgreSQL database shared by every dispatcher of a namespace; no directory lock.

    Durability: the session runs with ``synchronous_commit=on`` (PostgreSQL's default), so a
    commit returns only once its WAL record is flushed to stable storage; what the dispatcher
    acknowledges after it survives a crash of the database server's host. A connection lost
    (the server restarted) is opened again at the next call.
    """

    for_update = " FOR UPDATE"
    skip_locked = " FOR UPDATE OF t SKIP LOCKED"
    next_seq = "SELECT nextval('task_seq') AS n"

    def __init__(self, url: str) -> None:
        self.location = redact(url)
        self._url = url
        try:
            self._conn = self._connect()
        except psycopg.Error as exc:
            detail = " ".join(str(exc).split()).replace(self._url, self.location)
            fix = "start the server, or check the URL, its user and password, and the database"
            raise StoreError(self.location, f"cannot connect ({detail})", fix) from None
        self._create_schema()

    def _connect(self) -> Any:
        """A new autocommit connection, its commits durable."""
        return psycopg.connect(
            self._url,
            autocommit=True,
            row_factory=dict_row,
            connect_timeout=10,
            options="-c synchronous_commit=on",
        )

    def _create_schema(self) -> None:
        """Create the tables if missing, one dispatcher at a time (an advisory lock)."""
        schema = SCHEMA.format(int="BIGINT", blob="BYTEA")
        statements = [s for s in schema.split(";") if s.strip()]
        statements.append("CREATE SEQUENCE IF NOT EXISTS task_seq")
        statements += [
            f"ALTER TABLE jobs ADD COLUMN IF NOT EXISTS {column.format(int='BIGINT')}"
            for column in ADDED_COLUMNS.values()
        ]
        try:
            with self.transaction() as db:
                db.execute("SELECT pg_advisory_xact_lock(7447)")
                for statement in statements:
                    db.execute(statement)
        except psycopg.Error as exc:
            self._conn.close()
            detail = " ".join(str(exc).split())
            fix = "give the user rights to create tables in it, or use another database"
            raise StoreError(
                self.location, f"cannot create the queue's tables ({detail})", fix
            ) from None

    def db(self) -> Db:
        return self._live()

    def _live(self) -> _PgDb:
        """The connection, opened again first if the server dropped it (a psycopg
        ``OperationalError`` while it stays away: the dispatcher's storage fault)."""
        if self._conn.broken or self._conn.closed:
            self._conn = self._connect()
        return _PgDb(self._conn)

    @contextmanager
    def transaction(self) -> Iterator[Db]:
        """``BEGIN`` … ``COMMIT`` (durable, see the class) or ``ROLLBACK`` on error."""
        db = self._live()
        with db.conn.transaction():
            yield db

    def close(self) -> None:
        self._conn.close()
