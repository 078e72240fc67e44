"""Whether the queue's storage takes writes: told apart from bugs, said once per change.

A full or read-only disk, an I/O error or a lost database server makes every request that
writes fail the same way; the dispatcher answers them `storage_unavailable`, shows the cause in
status, and logs it when it starts and when it ends rather than on every tick.
"""

from __future__ import annotations

import errno
import logging
import sqlite3

__all__ = ["StorageHealth", "storage_fault"]

log = logging.getLogger("vantage.dispatcher")

#: errno values of a file system that cannot take a write: full, read-only, failing.
_STORAGE_ERRNOS = frozenset({errno.ENOSPC, errno.EROFS, errno.EIO, errno.EDQUOT})


def storage_fault(exc: BaseException) -> bool:
    """Whether ``exc`` is the queue's storage failing (disk full or read-only, an I/O error,
    the database server gone) rather than a bug in handling the request."""
    if isinstance(exc, OSError) and not isinstance(exc, ConnectionError):
        return exc.errno in _STORAGE_ERRNOS
    if isinstance(exc, sqlite3.OperationalError) or type(exc) is sqlite3.DatabaseError:
        return True  # full, read-only, I/O error, malformed; not a constraint or a misuse
    return type(exc).__module__.split(".")[0] == "psycopg" and type(exc).__name__ in (
        "OperationalError",
        "InterfaceError",
    )


class StorageHealth:
    """The storage's state as the dispatcher last saw it."""

    def __init__(self) -> None:
        #: Why the store cannot be written now, or None.
        self.error: str | None = None

    def down(self, exc: BaseException) -> None:
        """A write failed on the storage; log it when that is news."""
        why = f"{type(exc).__name__}: {exc}"
        if why != self.error:
            log.error("storage unavailable (%s): requests are refused until it is back", why)
        self.error = why

    def up(self) -> None:
        """A write went through; log it when the storage had been down."""
        if self.error is not None:
            log.warning("storage back after: %s; serving again", self.error)
        self.error = None
