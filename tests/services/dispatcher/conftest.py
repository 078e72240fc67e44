"""The dispatcher tests' fixtures: a throwaway PostgreSQL server, and a queue location per
engine (``store_location``: a data directory, or a fresh PostgreSQL database)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.services.dispatcher.postgres import pg_server, pg_url

__all__ = ["pg_server", "pg_url", "store_location"]


@pytest.fixture(params=["sqlite", "postgresql"])
def store_location(request: pytest.FixtureRequest, tmp_path: Path) -> str | Path:
    """Where a `Store` keeps the queue: each test runs on SQLite and on PostgreSQL."""
    if request.param == "sqlite":
        return tmp_path / "queue"
    url: str = request.getfixturevalue("pg_url")
    return url
