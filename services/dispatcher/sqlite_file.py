"""Opening the queue's SQLite file: one dispatcher per data directory, durable commits, and an
integrity check before anything is served.

The lock is an ``flock`` on ``queue.lock`` held for the store's life; the kernel drops it when the
process dies (SIGKILL included), so a restarted dispatcher takes it back at once.
"""

from __future__ import annotations

import fcntl
import os
import sqlite3
from pathlib import Path

from common.errors import VantageError

__all__ = ["LOCK_NAME", "StoreError", "lock_directory", "open_database"]

LOCK_NAME = "queue.lock"
_OTHER = "or give the dispatcher another data directory"


class StoreError(VantageError):
    """Raised when the queue's database cannot be created, opened, trusted or owned in its data
    directory (or, for PostgreSQL, reached or set up at its URL, given without the password)."""

    def __init__(self, data_dir: Path | str, detail: str, fix: str) -> None:
        self.data_dir = data_dir
        self.detail = detail
        self.fix = fix
        super().__init__(f"the job queue in {data_dir}: {detail}; {fix}")


def lock_directory(data_dir: Path, db_name: str) -> int:
    """Create ``data_dir`` and take its lock; returns the lock's descriptor (close it to
    release). `StoreError` naming the holder's pid when another process has it."""
    try:
        data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fix = f"fix the path {_OTHER}"
        raise StoreError(data_dir, f"cannot create it ({exc.strerror})", fix) from None
    try:
        fd = os.open(data_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        fix = f"make it writable for this user {_OTHER}"
        detail = f"cannot write {db_name} (its lock {LOCK_NAME}: {exc.strerror})"
        raise StoreError(data_dir, detail, fix) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        detail = f"another dispatcher (pid {holder}) is using it"
        raise StoreError(data_dir, detail, f"stop that one first {_OTHER}") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    except OSError:
        os.close(fd)  # the lock goes with it
        raise
    return fd


def open_database(data_dir: Path, path: Path, schema: str) -> sqlite3.Connection:
    """The queue's database at ``path`` in durable WAL mode, checked, with ``schema`` applied;
    `StoreError` when the file system refuses it, it is not a database, or it is damaged."""
    try:
        db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
    except sqlite3.OperationalError as exc:
        fix = f"make it writable for this user {_OTHER}"
        raise StoreError(data_dir, f"cannot write {path.name} ({exc})", fix) from None
    try:
        db.row_factory = sqlite3.Row
        _run(data_dir, db, path.name, "PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL;")
        _check(data_dir, db, path.name)
        _run(data_dir, db, path.name, schema)
    except BaseException:
        db.close()
        raise
    return db


def _run(data_dir: Path, db: sqlite3.Connection, name: str, script: str) -> None:
    """Run ``script``, its failures as `StoreError`. WAL with ``synchronous=FULL`` makes every
    commit fsync before it returns: what the dispatcher acknowledges survives an OS crash."""
    try:
        db.executescript(script)
    except sqlite3.OperationalError as exc:  # the file system refuses
        fix = f"make it writable for this user {_OTHER}"
        raise StoreError(data_dir, f"cannot write {name} ({exc})", fix) from None
    except sqlite3.DatabaseError as exc:
        fix = f"move {name} out of the way (its jobs are lost) {_OTHER}"
        raise StoreError(data_dir, f"{name} is not a queue database ({exc})", fix) from None


def _check(data_dir: Path, db: sqlite3.Connection, name: str) -> None:
    """``PRAGMA quick_check`` before serving: a damaged file is refused, not served."""
    try:
        problems = [r[0] for r in db.execute("PRAGMA quick_check(3)").fetchall()]
    except sqlite3.DatabaseError as exc:
        problems = [str(exc)]
    if problems == ["ok"]:
        return
    fix = (
        f"restore {name} from a backup, or move it and its -wal and -shm files out of the way "
        f"(its jobs are lost) {_OTHER}"
    )
    found = " ".join("; ".join(problems).replace("*** in database main ***", "").split())
    raise StoreError(data_dir, f"{name} is damaged (quick_check: {found})", fix)
