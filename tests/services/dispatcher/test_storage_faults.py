"""A dispatcher whose disk fills up: clients get `storage_unavailable` (and see it in status),
the log says it once, and when space returns the dispatcher serves again with no human.
A real dispatcher on a real (tiny) tmpfs, on a loopback router."""

from __future__ import annotations

import logging
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from common.bus import BusConfig, open_bus
from common.camera import CameraModel
from common.wire import WireError
from core.parts import part_source
from services.dispatcher.service import Dispatcher, DispatcherConfig
from services.dispatcher.store import Store
from tests.integration.conftest import FAST
from vantage.client import Client
from vantage.cluster import free_port

pytestmark = pytest.mark.slow


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 16 MB tmpfs, mounted for the test (root only)."""
    if os.geteuid() != 0:
        pytest.skip("needs root to mount a tmpfs of fixed size")
    mnt = tmp_path / "disk"
    mnt.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mnt)])
    if made.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(disk: Path) -> Path:
    """Write until the file system is full; the filler file, to delete later."""
    filler = disk / "filler"
    with open(filler, "wb") as out:
        try:
            while True:
                out.write(b"\0" * 65536)
                out.flush()
        except OSError:
            pass
    return filler


def test_a_full_disk_is_storage_unavailable_and_recovers_by_itself(
    small_disk: Path, caplog: pytest.LogCaptureFixture
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus_config = BusConfig(namespace="full", connect=(endpoint,))
    config = DispatcherConfig(bus=bus_config, data_dir=small_disk / "queue")
    with (
        open_bus(BusConfig(mode="router", connect=(), listen=(endpoint,))),
        open_bus(bus_config) as dispatcher_bus,
        open_bus(bus_config) as client_bus,
    ):
        store = Store(config.data_dir, policy=config.policy)
        dispatcher = Dispatcher(dispatcher_bus, store, config)
        dispatcher.start()
        client = Client(client_bus)
        camera = CameraModel.preset("paper")
        try:
            first = client.submit(part_source("cylinder", None), camera, FAST).job_id
            filler = _fill(small_disk)
            caplog.clear()
            with caplog.at_level(logging.ERROR, logger="vantage.dispatcher"):
                with pytest.raises(WireError) as refused:
                    client.submit(part_source("sphere", None), camera, FAST)
                time.sleep(1.0)  # twenty ticks, each meeting the full disk
                status = client.status(first)
            assert refused.value.reply.error == "storage_unavailable"
            assert "nothing was recorded" in refused.value.reply.message
            assert status.state == "running" and status.storage_error
            said = [r for r in caplog.records if "storage unavailable" in r.getMessage()]
            assert len(said) == 1, [r.getMessage() for r in said]
            filler.unlink()
            again = client.submit(part_source("sphere", None), camera, FAST)  # no restart
            assert client.status(again.job_id).state == "running"
            assert client.status(first).storage_error is None
        finally:
            dispatcher.stop()
            store.close()
