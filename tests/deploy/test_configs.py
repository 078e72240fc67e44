"""The deployment files under deploy/ load with the tools that will read them."""

from __future__ import annotations

import configparser
import json
import tomllib
from pathlib import Path
from typing import Any

import pytest
import zenoh

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
ZENOH_CONFIGS = sorted(DEPLOY.rglob("*.json5"))
UNITS = sorted((DEPLOY / "systemd").glob("*.service"))


def _get(config: zenoh.Config, key: str) -> Any:
    """A config value as Python; ``get_json`` returns JSON text, ``None`` when unset."""
    return json.loads(config.get_json(key))


def _for_mode(value: Any, mode: str) -> Any:
    """Resolve a per-mode value such as ``{"router": [...], "peer": [...]}``."""
    if isinstance(value, dict) and set(value) <= {"router", "peer", "client"}:
        return value.get(mode)
    return value


def _mode_from_name(path: Path) -> str:
    return "router" if path.stem.startswith("router") else "client"


def test_deploy_has_the_zenoh_configs() -> None:
    assert len(ZENOH_CONFIGS) >= 3
    assert {p.name for p in ZENOH_CONFIGS} >= {"router.json5", "client.json5", "local.json5"}


@pytest.mark.parametrize("path", ZENOH_CONFIGS, ids=lambda p: str(p.relative_to(DEPLOY)))
def test_zenoh_config(path: Path) -> None:
    config = zenoh.Config.from_file(str(path))
    mode = _mode_from_name(path)
    assert _get(config, "mode") == mode
    # Unset reads as null (zenoh's default, which is multicast on): it must be explicitly false.
    assert _get(config, "scouting/multicast/enabled") is False
    connect = _for_mode(_get(config, "connect/endpoints"), mode) or []
    listen = _for_mode(_get(config, "listen/endpoints"), mode) or []
    assert _get(config, "scouting/gossip/enabled") is True
    if mode == "router":
        assert listen == ["tcp/0.0.0.0:7447"]
    else:
        assert connect, f"{path.name} connects nowhere"
        assert all(e.startswith("tcp/") and e.endswith(":7447") for e in connect)
        assert not listen, f"a client does not listen: {listen}"


def test_local_zenoh_config_stays_on_loopback() -> None:
    config = zenoh.Config.from_file(str(DEPLOY / "zenoh" / "local.json5"))
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:7447"]


def test_an_invalid_zenoh_config_is_rejected(tmp_path: Path) -> None:
    bad = tmp_path / "router.json5"
    bad.write_text('{ mode: "router", scoutin: { multicast: { enabled: false } } }')
    with pytest.raises(zenoh.ZError):
        zenoh.Config.from_file(str(bad))


def test_local_toml() -> None:
    with (DEPLOY / "local.toml").open("rb") as f:
        local = tomllib.load(f)
    assert local == {
        "router_endpoint": "tcp/127.0.0.1:7447",
        "namespace": "default",
        "segmenters": 2,
        "viewpoint": 1,
        "lease_ttl_s": 30,
        "heartbeat_s": 1,
        "max_attempts": 3,
        "robot_bridge": 1,
        "speedup": 20,
    }
    assert local["heartbeat_s"] < local["lease_ttl_s"]


def test_systemd_has_the_units() -> None:
    assert {p.name for p in UNITS} == {
        "vantage-router.service",
        "vantage-dispatcher.service",
        "vantage-segmenter@.service",
        "vantage-viewpoint.service",
        "vantage-robot-bridge@.service",
    }


def _unit(path: Path) -> configparser.ConfigParser:
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str  # systemd keys are case-sensitive
    unit.read_string(path.read_text(), source=str(path))
    return unit


@pytest.mark.parametrize("path", UNITS, ids=lambda p: p.name)
def test_systemd_unit(path: Path) -> None:
    unit = _unit(path)
    assert {"Unit", "Service", "Install"} <= set(unit.sections())
    service = unit["Service"]
    exec_start = service.get("ExecStart", "")
    assert exec_start.startswith("/opt/vantage/.venv/bin/vantage ")
    assert service.get("Restart") == "on-failure"
    assert service.get("KillSignal") == "SIGTERM"
    assert service.get("TimeoutStopSec") == "60"
    assert service.get("User") == "vantage"
    assert unit["Install"].get("WantedBy")
    if "router" not in path.name:
        assert "--zenoh-config /etc/vantage/client.json5" in exec_start
        assert "--namespace default" in exec_start
        assert "OMP_NUM_THREADS=1" in service.get("Environment", "").split()


def test_dispatcher_unit_keeps_its_queue() -> None:
    service = _unit(DEPLOY / "systemd" / "vantage-dispatcher.service")["Service"]
    assert "--data-dir /var/lib/vantage/queue" in service["ExecStart"]
    assert service["StateDirectory"] == "vantage"


def test_worker_units_run_their_stage() -> None:
    seg = _unit(DEPLOY / "systemd" / "vantage-segmenter@.service")["Service"]["ExecStart"]
    view = _unit(DEPLOY / "systemd" / "vantage-viewpoint.service")["Service"]["ExecStart"]
    assert " worker segmenter " in seg
    assert " worker viewpoint " in view
    bridge = _unit(DEPLOY / "systemd" / "vantage-robot-bridge@.service")["Service"]
    assert " worker robot_bridge " in bridge["ExecStart"]
    assert "--state-dir /var/lib/vantage/robot/%i" in bridge["ExecStart"]
    assert bridge["StateDirectory"] == "vantage/robot/%i"
