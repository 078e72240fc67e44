"""A real dispatcher on loopback for the submit tests: a router and a `vantage dispatcher`
process (default limits, namespace ``default``), plus in-process dispatchers with their own
config and SQLite directory in namespaces of their own on the same router."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

from common.bus import BusConfig, open_bus
from core.admission import AdmissionLimits
from services.dispatcher.service import Dispatcher, DispatcherConfig
from services.dispatcher.store import Store
from vantage.client import Client
from vantage.cluster import GroupSpec, LocalCluster, free_port


class Loopback:
    """The running router and dispatchers, and clients of their namespaces."""

    def __init__(self, root: Path, cluster: LocalCluster, stack: ExitStack) -> None:
        self.root, self.cluster, self._stack = root, cluster, stack
        self.endpoint = cluster.spec.endpoint

    def client(self, namespace: str) -> Client:
        """A client of ``namespace`` on its own bus session, closed with the harness."""
        bus = open_bus(BusConfig(namespace=namespace, connect=(self.endpoint,)))
        self._stack.callback(bus.close)
        return Client(bus)

    def dispatcher(self, namespace: str, limits: AdmissionLimits) -> Client:
        """Start an in-process dispatcher of ``namespace`` with ``limits``; a client of it."""
        bus_config = BusConfig(namespace=namespace, connect=(self.endpoint,))
        config = DispatcherConfig(bus=bus_config, data_dir=self.root / namespace, limits=limits)
        store = Store(config.data_dir, policy=config.policy)
        self._stack.callback(store.close)
        bus = open_bus(bus_config)
        self._stack.callback(bus.close)
        dispatcher = Dispatcher(bus, store, config)
        dispatcher.start()
        self._stack.callback(dispatcher.stop)
        return self.client(namespace)


@contextmanager
def running_loopback(root: Path) -> Iterator[Loopback]:
    """A router and a dispatcher process on a free port; everything stopped on exit."""
    port = free_port()
    cluster = LocalCluster(
        GroupSpec(
            port=port,
            data_dir=root / "queue",
            log_dir=root / "logs",
            segmenters=0,
            viewpoints=0,
            bridges=0,
            robot_dir=root / "robot",
        )
    )
    cluster.start()
    with ExitStack() as stack:
        stack.callback(cluster.stop)
        yield Loopback(root, cluster, stack)
