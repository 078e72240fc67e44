"""The bridge acts on stop, resume and cancel only from operators and the dispatcher, even if
the router let a forged message through (its access control misconfigured or off): the
bridge's own check, on real TLS sessions whose router enforces nothing."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from common.bus import Bus, BusConfig, open_bus
from services.robot_bridge.worker import _only_from
from vantage.certs import credentials, init, router_credentials
from vantage.cluster import free_port


def _bus(certs: Path, endpoint: str, role: str) -> Bus:
    tls, identity = credentials(certs, role, "default")  # type: ignore[arg-type]
    return open_bus(
        BusConfig(namespace="default", connect=(endpoint,), identity=identity.cn, tls=tls)
    )


def test_the_bridge_ignores_a_stop_not_sent_by_an_operator(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    init(certs)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = BusConfig(mode="router", connect=(), listen=(endpoint,), tls=router_credentials(certs))
    heard: list[str] = []
    lock = threading.Lock()

    def obey(key: str, _: bytes) -> None:
        with lock:
            heard.append(key)

    with open_bus(router), _bus(certs, endpoint, "bridge") as bridge:
        bridge.subscribe(
            bridge.keys.robot_from("cell-0", "stop"), _only_from(bridge, ("operator",), obey)
        )
        with _bus(certs, endpoint, "client") as client, _bus(certs, endpoint, "operator") as op:
            time.sleep(0.5)
            client.put(client.keys.robot("cell-0", "stop"), b"")
            client.put("vantage/default/robot/cell-0/stop/not-an-identity", b"")
            op.put(op.keys.robot("cell-0", "stop"), b"")
            time.sleep(1.0)
    assert heard == ["vantage/default/robot/cell-0/stop/default.operator.local"]
