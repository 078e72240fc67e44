"""The bridge's journal of executed steps: what the cell has already done, durable across crashes.

A job's program (its steps, in order) is kept before the first step, so a resumed run drives
exactly that program, whatever changed since. A step is journalled once its image is on disk,
in one SQLite transaction with its capture metadata and the verification points it shows in
focus. A bridge that restarts, or is handed
the same task again, reads the journal and skips every step in it, so no motion and no capture
is repeated. The journal belongs to the cell (one robot, one journal), like its controller.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from common.execution import CaptureRecord

__all__ = ["Journal", "JournalEntry"]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS steps (
    job_id TEXT NOT NULL,
    step INTEGER NOT NULL,
    capture TEXT NOT NULL,
    covered BLOB NOT NULL,
    PRIMARY KEY (job_id, step)
);
CREATE TABLE IF NOT EXISTS programs (
    job_id TEXT PRIMARY KEY,
    program TEXT NOT NULL
);
"""


@dataclass(frozen=True, eq=False)
class JournalEntry:
    """A done step: its capture and the indices of the verification points it images."""

    capture: CaptureRecord
    covered: NDArray[np.int64]


class Journal:
    """Done steps by (job, step), in ``<directory>/journal.sqlite``."""

    def __init__(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.path = directory / "journal.sqlite"
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")  # a journalled step survives power loss
        self._db.executescript(_SCHEMA)

    def close(self) -> None:
        self._db.close()

    def done(self, job_id: str) -> dict[int, JournalEntry]:
        """Every journalled step of a job."""
        rows = self._db.execute(
            "SELECT step, capture, covered FROM steps WHERE job_id = ?", (job_id,)
        ).fetchall()
        return {
            int(step): JournalEntry(
                CaptureRecord.model_validate_json(capture),
                np.frombuffer(covered, dtype="<i8").astype(np.int64),
            )
            for step, capture, covered in rows
        }

    def program(self, job_id: str) -> str | None:
        """The program a job was started with (JSON), or None if it has not started here."""
        row = self._db.execute("SELECT program FROM programs WHERE job_id = ?", (job_id,))
        found = row.fetchone()
        return None if found is None else str(found[0])

    def keep_program(self, job_id: str, program: str) -> None:
        """Keep a job's program before its first step, so a resumed run drives the same one."""
        self._db.execute(
            "INSERT OR IGNORE INTO programs (job_id, program) VALUES (?, ?)", (job_id, program)
        )

    def record(self, capture: CaptureRecord, covered: NDArray[np.integer]) -> None:
        """Journal a done step; recording the same step again keeps the first record."""
        self._db.execute(
            "INSERT OR IGNORE INTO steps (job_id, step, capture, covered) VALUES (?, ?, ?, ?)",
            (
                capture.job_id,
                capture.step,
                capture.model_dump_json(),
                np.asarray(covered, dtype="<i8").tobytes(),
            ),
        )
