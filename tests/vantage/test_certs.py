"""A secure cluster's certificates: real keys and certificates, checked as TLS would check them,
and used by real zenoh sessions over mutual TLS."""

from __future__ import annotations

import contextlib
import ipaddress
import json
import queue
import shutil
import socket
import stat
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from common.bus import TlsFiles
from common.identity import ROLES, Identity
from vantage import certs
from vantage.cli import main

BOTH_AUTH = {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _cn(cert: x509.Certificate) -> str:
    return str(cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def ca_dir(tmp_path: Path) -> Path:
    directory = tmp_path / "certs"
    certs.init(directory, hosts=("vantage.example", "10.0.0.7"))
    return directory


def _host_dir(tmp_path: Path, ca_dir: Path, *cns: str) -> Path:
    """A worker host's directory: the CA certificate and the pairs given, nothing else."""
    host = tmp_path / "host"
    host.mkdir()
    shutil.copy(ca_dir / "ca.pem", host)
    for cn in cns:
        shutil.copy(ca_dir / f"{cn}.pem", host)
        shutil.copy(ca_dir / f"{cn}.key", host)
    return host


def test_init_issues_a_local_identity_of_every_role_per_namespace(tmp_path: Path) -> None:
    made = certs.init(tmp_path / "c", namespaces=("default", "lab"))
    assert made == [Identity(ns, role, "local") for ns in ("default", "lab") for role in ROLES]
    for identity in made:
        assert (tmp_path / "c" / f"{identity.cn}.pem").is_file()
        assert (tmp_path / "c" / f"{identity.cn}.key").is_file()


def test_the_ca_is_self_signed_and_signs_only_leaves(ca_dir: Path) -> None:
    ca = _cert(ca_dir / "ca.pem")
    assert _cn(ca) == "Vantage CA"
    ca.verify_directly_issued_by(ca)
    constraints = ca.extensions.get_extension_for_class(x509.BasicConstraints)
    assert constraints.critical
    assert constraints.value.ca and constraints.value.path_length == 0
    usage = ca.extensions.get_extension_for_class(x509.KeyUsage).value
    assert usage.key_cert_sign and usage.crl_sign
    lifetime = ca.not_valid_after_utc - ca.not_valid_before_utc
    assert timedelta(days=3649) < lifetime < timedelta(days=3651)


def test_the_router_certificate_names_localhost_and_the_hosts_given(ca_dir: Path) -> None:
    router = _cert(ca_dir / "router.pem")
    router.verify_directly_issued_by(_cert(ca_dir / "ca.pem"))
    assert _cn(router) == "router"
    san = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "vantage.example"}
    assert set(san.get_values_for_type(x509.IPAddress)) == {
        ipaddress.ip_address("127.0.0.1"),
        ipaddress.ip_address("::1"),
        ipaddress.ip_address("10.0.0.7"),
    }
    assert set(router.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value) == (
        BOTH_AUTH
    )
    assert not router.extensions.get_extension_for_class(x509.BasicConstraints).value.ca


def test_an_identity_certificate_is_signed_by_the_ca_for_its_common_name(ca_dir: Path) -> None:
    path = certs.issue(ca_dir, Identity("default", "worker", "gpu-3"), days=30)
    assert path == ca_dir / "default.worker.gpu-3.pem"
    cert = _cert(path)
    cert.verify_directly_issued_by(_cert(ca_dir / "ca.pem"))
    assert _cn(cert) == "default.worker.gpu-3"
    assert set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value) == BOTH_AUTH
    assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    with pytest.raises(x509.ExtensionNotFound):
        cert.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    lifetime = cert.not_valid_after_utc - datetime.now(UTC)
    assert timedelta(days=29) < lifetime <= timedelta(days=30)


def test_keys_are_private_to_the_owner_and_so_is_the_directory(ca_dir: Path) -> None:
    assert _mode(ca_dir) == 0o700
    keys = sorted(ca_dir.glob("*.key"))
    assert len(keys) == 2 + len(ROLES)  # the CA, the router, one per role
    assert {_mode(key) for key in keys} == {0o600}
    assert not list(ca_dir.glob(".*.tmp"))


def test_the_registry_records_each_certificate_issued(ca_dir: Path) -> None:
    data = json.loads((ca_dir / "registry.json").read_text())
    assert data["version"] == 1
    assert [e["cn"] for e in data["identities"]] == [f"default.{role}.local" for role in ROLES]
    for entry in data["identities"]:
        cert = _cert(ca_dir / f"{entry['cn']}.pem")
        assert entry["serial"] == format(cert.serial_number, "x")
        assert datetime.fromisoformat(entry["not_after"]) == cert.not_valid_after_utc
        assert entry["revoked_at"] is None
    assert certs.active(ca_dir) == [Identity("default", role, "local") for role in ROLES]


def test_init_refuses_a_directory_that_holds_a_ca(ca_dir: Path) -> None:
    ca = (ca_dir / "ca.pem").read_bytes()
    with pytest.raises(certs.CertsError, match=r"already holds a CA.*vantage certs issue"):
        certs.init(ca_dir)
    assert (ca_dir / "ca.pem").read_bytes() == ca


def test_init_refuses_a_host_that_is_no_name_before_writing(tmp_path: Path) -> None:
    with pytest.raises(certs.CertsError, match="neither an IP address nor a DNS name"):
        certs.init(tmp_path / "c", hosts=("tls/10.0.0.1:7447",))
    assert not (tmp_path / "c").exists()


def test_a_name_is_issued_once_even_after_it_is_revoked(ca_dir: Path) -> None:
    identity = Identity("default", "worker", "local")
    with pytest.raises(certs.CertsError, match=r"already issued.*names are used once"):
        certs.issue(ca_dir, identity)
    certs.revoke(ca_dir, identity.cn)
    # the router's ACL knows names only: issued again, the revoked key would be let back in
    with pytest.raises(certs.CertsError, match=r"already issued in .* and revoked"):
        certs.issue(ca_dir, identity)
    certs.issue(ca_dir, Identity("default", "worker", "local-2"))
    entries = [i for i in certs.registry(ca_dir) if i.identity.name.startswith("local")]
    assert [
        (i.identity.name, i.revoked_at is None) for i in entries if i.identity.role == "worker"
    ] == [
        ("local", False),
        ("local-2", True),
    ]


def test_issue_needs_the_ca_key(tmp_path: Path, ca_dir: Path) -> None:
    host = _host_dir(tmp_path, ca_dir)
    with pytest.raises(certs.CertsError, match=f"{host} holds no CA"):
        certs.issue(host, Identity("default", "worker", "gpu-3"))


def test_revoke_marks_the_registry_and_deletes_the_key(ca_dir: Path) -> None:
    cn = "default.bridge.local"
    certs.revoke(ca_dir, cn)
    (revoked,) = [i for i in certs.registry(ca_dir) if i.identity.cn == cn]
    assert revoked.revoked_at is not None
    assert abs(datetime.fromisoformat(revoked.revoked_at) - datetime.now(UTC)) < timedelta(
        minutes=1
    )
    assert not (ca_dir / f"{cn}.key").exists()
    assert (ca_dir / f"{cn}.pem").exists()
    assert Identity.parse(cn) not in certs.active(ca_dir)
    with pytest.raises(certs.CertsError, match="already revoked"):
        certs.revoke(ca_dir, cn)
    with pytest.raises(certs.CertsError, match="never issued"):
        certs.revoke(ca_dir, "default.bridge.nobody")


def test_credentials_find_the_one_pair_of_a_role(ca_dir: Path) -> None:
    files, identity = certs.credentials(ca_dir, "dispatcher", "default")
    assert identity == Identity("default", "dispatcher", "local")
    assert files == TlsFiles(
        ca=ca_dir / "ca.pem",
        cert=ca_dir / "default.dispatcher.local.pem",
        key=ca_dir / "default.dispatcher.local.key",
    )


def test_credentials_prefer_the_local_identity_of_several(ca_dir: Path) -> None:
    certs.issue(ca_dir, Identity("default", "worker", "gpu-3"))
    _, identity = certs.credentials(ca_dir, "worker", "default")
    assert identity.name == "local"
    files, identity = certs.credentials(ca_dir, "worker", "default", cn="default.worker.gpu-3")
    assert identity.name == "gpu-3"
    assert files.cert == ca_dir / "default.worker.gpu-3.pem"


def test_credentials_list_several_identities_without_a_local_one(
    tmp_path: Path, ca_dir: Path
) -> None:
    for name in ("gpu-3", "gpu-4"):
        certs.issue(ca_dir, Identity("default", "worker", name))
    host = _host_dir(tmp_path, ca_dir, "default.worker.gpu-3", "default.worker.gpu-4")
    with pytest.raises(
        certs.CertsError,
        match=r"several.*default\.worker\.gpu-3, default\.worker\.gpu-4.*--identity",
    ):
        certs.credentials(host, "worker", "default")


def test_credentials_read_the_common_name_from_the_certificate(
    tmp_path: Path, ca_dir: Path
) -> None:
    host = _host_dir(tmp_path, ca_dir)
    shutil.copy(ca_dir / "default.operator.local.pem", host / "mine.pem")
    shutil.copy(ca_dir / "default.operator.local.key", host / "mine.key")
    files, identity = certs.credentials(host, "operator", "default")
    assert identity == Identity("default", "operator", "local")
    assert files.cert == host / "mine.pem"
    with pytest.raises(certs.CertsError, match=r"no certificate and key of a worker.*certs issue"):
        certs.credentials(host, "worker", "default")


def test_credentials_refuse_an_identity_of_another_role_or_namespace(ca_dir: Path) -> None:
    with pytest.raises(certs.CertsError, match="is a client of namespace default, not a worker"):
        certs.credentials(ca_dir, "worker", "default", cn="default.client.local")
    with pytest.raises(certs.CertsError, match="not a client of namespace lab"):
        certs.credentials(ca_dir, "client", "lab", cn="default.client.local")
    with pytest.raises(
        certs.CertsError, match="no certificate and key of a client in namespace lab"
    ):
        certs.credentials(ca_dir, "client", "lab")


def test_credentials_refuse_a_revoked_identity(tmp_path: Path, ca_dir: Path) -> None:
    cn = "default.worker.local"
    key = (ca_dir / f"{cn}.key").read_bytes()
    certs.revoke(ca_dir, cn)
    with pytest.raises(certs.CertsError, match=f"lacks {cn}.key"):
        certs.credentials(ca_dir, "worker", "default", cn=cn)
    (ca_dir / f"{cn}.key").write_bytes(key)  # a copy of the key kept elsewhere
    with pytest.raises(certs.CertsError, match=f"{cn} was revoked at"):
        certs.credentials(ca_dir, "worker", "default", cn=cn)
    with pytest.raises(certs.CertsError, match=f"{cn} was revoked at"):
        certs.credentials(ca_dir, "worker", "default")


def test_credentials_on_a_host_with_only_the_ca_and_its_pair(tmp_path: Path, ca_dir: Path) -> None:
    host = _host_dir(tmp_path, ca_dir, "default.worker.local")
    files, identity = certs.credentials(host, "worker", "default")
    assert identity == Identity("default", "worker", "local")
    assert files == TlsFiles(
        host / "ca.pem", host / "default.worker.local.pem", host / "default.worker.local.key"
    )
    (host / "ca.pem").unlink()
    with pytest.raises(certs.CertsError, match=r"ca\.pem is missing"):
        certs.credentials(host, "worker", "default")


def test_credentials_refuse_a_pair_of_another_ca(tmp_path: Path, ca_dir: Path) -> None:
    certs.init(tmp_path / "other")
    host = _host_dir(tmp_path, tmp_path / "other", "default.worker.local")
    shutil.copy(ca_dir / "ca.pem", host)
    with pytest.raises(certs.CertsError, match="was not issued by"):
        certs.credentials(host, "worker", "default")


def test_router_credentials(tmp_path: Path, ca_dir: Path) -> None:
    assert certs.router_credentials(ca_dir) == TlsFiles(
        ca_dir / "ca.pem", ca_dir / "router.pem", ca_dir / "router.key"
    )
    with pytest.raises(certs.CertsError, match=r"lacks router\.pem, router\.key.*certs init"):
        certs.router_credentials(_host_dir(tmp_path, ca_dir))


def test_the_cli_inits_issues_lists_and_revokes(tmp_path: Path, capsys: Any) -> None:
    directory = tmp_path / "c"
    assert main(["certs", "init", str(directory), "--namespace", "lab", "--host", "h1"]) == 0
    out = capsys.readouterr().out
    assert "lab.worker.local" in out and "keep ca.key offline" in out
    assert main(["certs", "init", str(directory)]) == 1
    assert "already holds a CA" in capsys.readouterr().err

    assert main(["certs", "issue", str(directory), "worker", "gpu-3", "--namespace", "lab"]) == 0
    out = capsys.readouterr().out
    for name in ("ca.pem", "lab.worker.gpu-3.pem", "lab.worker.gpu-3.key"):
        assert str(directory / name) in out
    assert "restart the router" in out
    assert main(["certs", "issue", str(directory), "worker", "gpu-3", "--namespace", "lab"]) == 1
    assert "already issued" in capsys.readouterr().err
    assert main(["certs", "issue", str(directory), "worker", "GPU 3"]) == 2
    assert "name 'GPU 3'" in capsys.readouterr().err

    assert main(["certs", "revoke", str(directory), "lab.worker.gpu-3"]) == 0
    assert "restart the router for the revocation" in capsys.readouterr().out
    assert main(["certs", "list", str(directory), "--json"]) == 0
    listed = {e["cn"]: e for e in json.loads(capsys.readouterr().out)}
    assert set(listed) == {f"lab.{role}.local" for role in ROLES} | {"lab.worker.gpu-3"}
    assert listed["lab.worker.gpu-3"]["revoked_at"] is not None
    assert listed["lab.worker.local"]["role"] == "worker"
    assert listed["lab.worker.local"]["revoked_at"] is None
    assert main(["certs", "list", str(directory)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split() == ["cn", "role", "namespace", "expires", "revoked"]
    assert len(table) == 1 + len(listed)
    assert main(["certs", "revoke", str(directory), "lab.worker.gpu-3"]) == 1


# --- zenoh over mutual TLS, with the files init made ------------------------------------------


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _zenoh_config(mode: str, endpoint: str, tls: dict[str, str]) -> Any:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if mode == "router":
        conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    else:
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("connect/timeout_ms", "2000")
        conf.insert_json5("connect/exit_on_failure", "true")
    for key, value in {**tls, "enable_mtls": True}.items():
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    return conf


@contextlib.contextmanager
def _router(directory: Path, endpoint: str) -> Iterator[Any]:
    import zenoh

    files = certs.router_credentials(directory)
    tls = {
        "root_ca_certificate": str(files.ca),
        "listen_certificate": str(files.cert),
        "listen_private_key": str(files.key),
    }
    with zenoh.open(_zenoh_config("router", endpoint, tls)) as session:
        yield session


def _client(files: TlsFiles, endpoint: str) -> Any:
    import zenoh

    tls = {
        "root_ca_certificate": str(files.ca),
        "connect_certificate": str(files.cert),
        "connect_private_key": str(files.key),
    }
    return zenoh.open(_zenoh_config("client", endpoint, tls))


def test_zenoh_sessions_talk_over_mutual_tls_with_the_certificates_made(
    tmp_path: Path, ca_dir: Path
) -> None:
    endpoint = f"tls/127.0.0.1:{_free_port()}"
    received: queue.Queue[str] = queue.Queue()
    files, _ = certs.credentials(ca_dir, "client", "default")
    with _router(ca_dir, endpoint) as router, _client(files, endpoint) as client:
        router.declare_subscriber("vantage/test/**", lambda s: received.put(s.payload.to_string()))
        deadline = time.monotonic() + 10
        got = None
        while got is None and time.monotonic() < deadline:  # until the subscription propagates
            client.put("vantage/test/hello", "over mTLS")
            with contextlib.suppress(queue.Empty):
                got = received.get(timeout=0.2)
        assert got == "over mTLS"


def test_zenoh_refuses_a_client_of_another_ca(tmp_path: Path, ca_dir: Path) -> None:
    import zenoh

    certs.init(tmp_path / "other")
    foreign, _ = certs.credentials(tmp_path / "other", "client", "default")
    # the client trusts the router; the router must refuse the client's certificate
    files = TlsFiles(ca=ca_dir / "ca.pem", cert=foreign.cert, key=foreign.key)
    endpoint = f"tls/127.0.0.1:{_free_port()}"
    with _router(ca_dir, endpoint), pytest.raises(zenoh.ZError):
        _client(files, endpoint).close()
