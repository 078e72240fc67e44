"""What the queue's durability costs: a commit fsync'd to stable storage against one that is
not, on the file system of the dispatcher's data directory, and so per shard.

The dispatcher commits with ``synchronous=FULL`` (its acknowledgements survive power loss);
``NORMAL`` is what it would cost without that promise. A fov shard makes at least two commits
(its lease and its complete) plus one per heartbeat while it runs.
"""

from __future__ import annotations

import sqlite3
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["commit_cost"]


def _commit_ms(path: Path, synchronous: str, commits: int) -> float:
    """Median milliseconds of one small UPDATE commit in WAL mode at ``synchronous``."""
    db = sqlite3.connect(path, isolation_level=None)
    try:
        db.execute("PRAGMA journal_mode=WAL")
        db.execute(f"PRAGMA synchronous={synchronous}")
        db.execute("CREATE TABLE IF NOT EXISTS t (id INTEGER PRIMARY KEY, n INTEGER)")
        db.execute("INSERT OR IGNORE INTO t VALUES (1, 0)")
        times = []
        for _ in range(commits):
            start = time.perf_counter()
            db.execute("BEGIN IMMEDIATE")
            db.execute("UPDATE t SET n = n + 1 WHERE id = 1")
            db.execute("COMMIT")
            times.append((time.perf_counter() - start) * 1e3)
        return statistics.median(times)
    finally:
        db.close()


def commit_cost(
    near: Path, *, busy_s_per_shard: float, heartbeat_s: float, commits: int = 200
) -> dict[str, Any]:
    """The fsync'd and the unsynced commit, measured in a scratch database beside ``near``
    (the same file system), and the fsync cost of a shard busy ``busy_s_per_shard``."""
    with tempfile.TemporaryDirectory(prefix="vantage-fsync-", dir=near) as scratch:
        full = _commit_ms(Path(scratch) / "full.sqlite3", "FULL", commits)
        normal = _commit_ms(Path(scratch) / "normal.sqlite3", "NORMAL", commits)
    per_shard = 2 + busy_s_per_shard / heartbeat_s
    return {
        "commit_ms_full_median": round(full, 3),
        "commit_ms_normal_median": round(normal, 3),
        "fsync_ms_per_commit": round(full - normal, 3),
        "commits_per_shard": round(per_shard, 2),
        "fsync_ms_per_shard": round((full - normal) * per_shard, 3),
    }
