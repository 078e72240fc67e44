"""A throwaway PostgreSQL server for the tests: initdb'd into a temporary directory, listening
on 127.0.0.1 at a free port with trust authentication, and a fresh database per test.

Run as root (as in CI), the server runs as the ``postgres`` user, which PostgreSQL requires.
The fixtures skip, saying why, where no PostgreSQL is installed.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import psycopg
import pytest

from vantage.cluster import free_port

__all__ = ["PostgresServer", "pg_server", "pg_url"]


@dataclass(frozen=True)
class PostgresServer:
    """A running server: where it listens, and how to make and drop a database on it."""

    port: int
    bin_dir: Path
    data_dir: Path
    as_postgres: tuple[str, ...]

    def url(self, database: str) -> str:
        return f"postgresql://postgres@127.0.0.1:{self.port}/{database}"

    def create_database(self) -> str:
        """A new empty database; its name."""
        name = f"vantage_{uuid.uuid4().hex[:12]}"
        with psycopg.connect(self.url("postgres"), autocommit=True) as admin:
            admin.execute(f"CREATE DATABASE {name}")
        return name

    def drop_database(self, name: str) -> None:
        """Drop ``name``, disconnecting whoever is still on it."""
        with psycopg.connect(self.url("postgres"), autocommit=True) as admin:
            admin.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")

    def stop(self) -> None:
        pg_ctl = [*self.as_postgres, str(self.bin_dir / "pg_ctl"), "-D", str(self.data_dir)]
        subprocess.run([*pg_ctl, "-m", "immediate", "stop"], check=False, capture_output=True)


def _bin_dir() -> Path | None:
    """Where ``initdb`` and ``pg_ctl`` are: on PATH, or the newest Debian install."""
    found = shutil.which("initdb")
    if found is not None:
        return Path(os.path.realpath(found)).parent
    installed = sorted(
        glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(p.split("/")[4])
    )
    return Path(installed[-1]).parent if installed else None


def start_server(root: Path) -> PostgresServer:
    """initdb and start a server under ``root`` (owned by ``postgres`` when we are root)."""
    bin_dir = _bin_dir()
    if bin_dir is None:
        pytest.skip("PostgreSQL is not installed (no initdb on PATH or in /usr/lib/postgresql)")
    as_postgres: tuple[str, ...] = ()
    if os.geteuid() == 0:  # PostgreSQL refuses to run as root
        if shutil.which("runuser") is None:
            pytest.skip("running as root, and no runuser to start PostgreSQL as postgres")
        try:
            shutil.chown(root, "postgres", "postgres")
        except LookupError:
            pytest.skip("running as root, and there is no postgres user to run PostgreSQL as")
        as_postgres = ("runuser", "-u", "postgres", "--")
    data, sockets, port = root / "data", root / "sockets", free_port()
    run = [*as_postgres, str(bin_dir / "initdb"), "-D", str(data), "-U", "postgres"]
    made = subprocess.run(
        [*run, "--auth=trust", "--no-sync", "--no-locale", "-E", "UTF8"],
        capture_output=True,
        text=True,
    )
    if made.returncode != 0:
        raise RuntimeError(f"initdb failed: {made.stdout}{made.stderr}")
    subprocess.run([*as_postgres, "mkdir", str(sockets)], check=True)
    options = f"-c listen_addresses=127.0.0.1 -p {port} -k {sockets} -c max_connections=200"
    pg_ctl = [*as_postgres, str(bin_dir / "pg_ctl"), "-D", str(data), "-l", str(root / "log")]
    started = subprocess.run(
        [*pg_ctl, "-w", "-t", "60", "-o", options, "start"],
        capture_output=True,
        text=True,
    )
    if started.returncode != 0:
        log = (root / "log").read_text() if (root / "log").exists() else ""
        raise RuntimeError(f"PostgreSQL did not start: {started.stderr}\n{log}")
    return PostgresServer(port, bin_dir, data, as_postgres)


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PostgresServer]:
    """One server for the session, stopped and deleted at its end."""
    root = Path(tempfile.mkdtemp(prefix="vantage-pg-"))  # not under pytest's 0700 tmp
    try:
        server = start_server(root)
        try:
            yield server
        finally:
            server.stop()
    finally:
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture
def pg_url(pg_server: PostgresServer) -> Iterator[str]:
    """The URL of a fresh database on the session's server, dropped after the test."""
    name = pg_server.create_database()
    try:
        yield pg_server.url(name)
    finally:
        pg_server.drop_database(name)
