"""The certificates of a secure cluster: its CA, the router's pair and one pair per identity.

A CA directory (`init`) holds ``ca.pem`` and ``ca.key``, ``router.pem`` and ``router.key``, one
``<cn>.pem`` and ``<cn>.key`` per identity (`issue`) and ``registry.json``, the identities issued
and revoked, from which the router builds its access control when it starts (`active`). A
worker host's directory needs only ``ca.pem`` and its own pair (`credentials`). Keys are EC
P-256, written with mode 0600 from the start; every file is replaced atomically.
``cryptography`` is imported only by the functions that make or read certificates.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import TYPE_CHECKING, Any

from common.bus import TlsFiles
from common.errors import VantageError
from common.identity import ROLES, Identity, IdentityError, Role

if TYPE_CHECKING:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric.ec import EllipticCurvePrivateKey

__all__ = [
    "CA_CERT",
    "CA_KEY",
    "DEFAULT_DAYS",
    "REGISTRY",
    "ROUTER_CERT",
    "ROUTER_KEY",
    "CertsError",
    "Issued",
    "active",
    "credentials",
    "init",
    "issue",
    "registry",
    "revoke",
    "router_credentials",
]

CA_CERT, CA_KEY = "ca.pem", "ca.key"
ROUTER_CERT, ROUTER_KEY = "router.pem", "router.key"
REGISTRY = "registry.json"
#: What each registry entry records.
_FIELDS = {"cn", "serial", "not_after", "revoked_at"}
#: How long a router or identity certificate is valid, in days (the CA: ten years).
DEFAULT_DAYS = 825
_CA_DAYS = 3650
_CA_NAME = "Vantage CA"
_ROUTER_NAME = "router"
#: Where a process on the CA's own host reaches the router, always in its certificate.
_LOCAL_HOSTS = ("localhost", "127.0.0.1", "::1")
#: A certificate is valid from a few minutes back, so hosts with a slow clock accept it.
_CLOCK_SKEW = timedelta(minutes=5)


class CertsError(VantageError):
    """Raised when a certificate directory cannot do what was asked; the message says what to do."""


@dataclass(frozen=True)
class Issued:
    """One entry of the registry: an identity, its certificate's serial and expiry, revocation."""

    identity: Identity
    serial: str  # hex
    not_after: str  # ISO 8601, UTC
    revoked_at: str | None


def init(
    directory: Path,
    namespaces: Sequence[str] = ("default",),
    hosts: Sequence[str] = (),
    days: int = DEFAULT_DAYS,
) -> list[Identity]:
    """Create a cluster's CA, the router's pair and a ``local`` identity of every role per
    namespace in ``directory``; return the identities issued."""
    if (directory / CA_CERT).exists():
        raise CertsError(
            f"{directory} already holds a CA ({CA_CERT}): issue more identities with "
            f"`vantage certs issue {directory} ROLE NAME`, or init another directory"
        )
    identities = [Identity(ns, role, "local") for ns in namespaces for role in ROLES]
    _checked_days(days)
    routes = _router_names([*_LOCAL_HOSTS, *hosts])  # a bad --host before any file is written
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    directory.chmod(0o700)
    ca_key = _new_key()
    ca = _ca_certificate(ca_key)
    _write(directory / CA_KEY, _key_pem(ca_key), secret=True)
    _write(directory / CA_CERT, _cert_pem(ca))
    router_key = _new_key()
    router = _leaf_certificate(_ROUTER_NAME, router_key, ca, ca_key, days, routes)
    _write(directory / ROUTER_KEY, _key_pem(router_key), secret=True)
    _write(directory / ROUTER_CERT, _cert_pem(router))
    for identity in identities:
        issue(directory, identity, days)
    return identities


def issue(directory: Path, identity: Identity, days: int = DEFAULT_DAYS) -> Path:
    """Issue a CA-signed pair ``<cn>.pem``/``<cn>.key`` for ``identity`` and register it;
    return the certificate's path."""
    _checked_days(days)
    ca, ca_key = _load_ca(directory)
    entries = _read_registry(directory) if (directory / REGISTRY).exists() else []
    cn = identity.cn
    # a name is used once: the router's access control knows names, not serials, so a name
    # issued again would give its revoked certificate back every right
    if any(e["cn"] == cn for e in entries):
        revoked = any(e["cn"] == cn and e["revoked_at"] is not None for e in entries)
        raise CertsError(
            f"{cn} was already issued in {directory}"
            + (" and revoked" if revoked else "")
            + ": names are used once (a revoked certificate would get the new one's rights); "
            "choose another name, e.g. with a -2 suffix"
        )
    key = _new_key()
    cert = _leaf_certificate(cn, key, ca, ca_key, days, None)
    _write(directory / f"{cn}.key", _key_pem(key), secret=True)
    path = directory / f"{cn}.pem"
    _write(path, _cert_pem(cert))
    entries.append(
        {
            "cn": cn,
            "serial": _serial(cert),
            "not_after": cert.not_valid_after_utc.isoformat(),
            "revoked_at": None,
        }
    )
    _write_registry(directory, entries)
    return path


def revoke(directory: Path, cn: str) -> None:
    """Mark ``cn`` revoked in the registry and delete its key; the router refuses it once it
    restarts."""
    entries = _read_registry(directory)
    current = [e for e in entries if e["cn"] == cn and e["revoked_at"] is None]
    if not current:
        done = [e["revoked_at"] for e in entries if e["cn"] == cn]
        if done:
            raise CertsError(f"{cn} was already revoked at {done[-1]}")
        raise CertsError(
            f"{cn} was never issued in {directory}: `vantage certs list {directory}` lists "
            "the identities issued"
        )
    now = _now().isoformat(timespec="seconds")
    for entry in current:
        entry["revoked_at"] = now
    _write_registry(directory, entries)
    (directory / f"{cn}.key").unlink(missing_ok=True)


def registry(directory: Path) -> list[Issued]:
    """Every identity issued in ``directory``, revoked ones included, in the order issued."""
    return [
        Issued(Identity.parse(e["cn"]), e["serial"], e["not_after"], e["revoked_at"])
        for e in _read_registry(directory)
    ]


def active(directory: Path) -> list[Identity]:
    """The identities issued in ``directory`` and not revoked: whom the router lets on."""
    return [i.identity for i in registry(directory) if i.revoked_at is None]


def credentials(
    directory: Path, role: Role, namespace: str, cn: str | None = None
) -> tuple[TlsFiles, Identity]:
    """The CA, certificate and key a process of ``role`` in ``namespace`` uses, and its
    identity: the pair of ``cn``, or the one pair of that role and namespace in ``directory``."""
    ca_path = directory / CA_CERT
    if not ca_path.is_file():
        raise CertsError(
            f"{ca_path} is missing: copy the cluster's {CA_CERT} here from the directory "
            "`vantage certs init` made"
        )
    pem, identity = _named(directory, cn) if cn else _found(directory, role, namespace)
    if (identity.role, identity.namespace) != (role, namespace):
        raise CertsError(
            f"{identity.cn} is a {identity.role} of namespace {identity.namespace}, not a "
            f"{role} of namespace {namespace}: pass the identity of a {role} of {namespace}"
        )
    ca = _load_cert(ca_path)
    cert = _load_cert(pem)
    _check_usable(directory, pem, cert, ca)
    return TlsFiles(ca=ca_path, cert=pem, key=pem.with_suffix(".key")), identity


def router_credentials(directory: Path) -> TlsFiles:
    """The CA, certificate and key the router of a secure cluster listens with."""
    files = TlsFiles(
        ca=directory / CA_CERT, cert=directory / ROUTER_CERT, key=directory / ROUTER_KEY
    )
    missing = [p.name for p in (files.ca, files.cert, files.key) if not p.is_file()]
    if missing:
        raise CertsError(
            f"{directory} lacks {', '.join(missing)}: the router runs on the host where "
            f"`vantage certs init {directory}` made them"
        )
    return files


def _named(directory: Path, cn: str) -> tuple[Path, Identity]:
    """The pair named ``<cn>.pem``/``<cn>.key``, checked to be the certificate of ``cn``."""
    pem = directory / f"{cn}.pem"
    missing = [p.name for p in (pem, pem.with_suffix(".key")) if not p.is_file()]
    if missing:
        raise CertsError(
            f"{directory} lacks {' and '.join(missing)}: copy them from the host that "
            f"issued {cn} (`vantage certs issue`)"
        )
    subject = _common_name(_load_cert(pem))
    if subject != cn:
        raise CertsError(f"{pem} is the certificate of {subject!r}, not of {cn}: reissue it")
    return pem, _identity(subject, pem)


def _found(directory: Path, role: Role, namespace: str) -> tuple[Path, Identity]:
    """The one pair in ``directory`` of ``role`` in ``namespace``; the ``local`` one of several."""
    found = _pairs(directory, role, namespace)
    if len(found) > 1:
        found = [(pem, i) for pem, i in found if i.name == "local"] or found
    if len(found) == 1:
        return found[0]
    if found:
        names = ", ".join(sorted(i.cn for _, i in found))
        raise CertsError(
            f"{directory} holds several identities of a {role} in namespace {namespace} "
            f"({names}): pass the one to use with --identity"
        )
    raise CertsError(
        f"{directory} holds no certificate and key of a {role} in namespace {namespace}: make "
        f"one with `vantage certs issue CA_DIR {role} NAME --namespace {namespace}` where the "
        f"CA is, then copy {CA_CERT}, <cn>.pem and <cn>.key here"
    )


def _pairs(directory: Path, role: Role, namespace: str) -> list[tuple[Path, Identity]]:
    """The certificates in ``directory`` with a key beside them, of ``role`` in ``namespace``."""
    found = []
    for pem in sorted(directory.glob("*.pem")):
        if pem.name in (CA_CERT, ROUTER_CERT) or not pem.with_suffix(".key").is_file():
            continue
        try:
            identity = Identity.parse(_common_name(_load_cert(pem)))
        except (CertsError, IdentityError):
            continue  # not an identity's certificate
        if (identity.role, identity.namespace) == (role, namespace):
            found.append((pem, identity))
    return found


def _check_usable(directory: Path, pem: Path, cert: x509.Certificate, ca: x509.Certificate) -> None:
    """Refuse a certificate the router would refuse: another CA's, expired, revoked, or
    with a key that is not its own."""
    from cryptography.exceptions import InvalidSignature

    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise CertsError(
            f"{pem} was not issued by {directory / CA_CERT}: copy the {CA_CERT} of the cluster "
            "that issued it, or issue a new identity"
        ) from None
    if cert.not_valid_after_utc <= _now():
        raise CertsError(
            f"{pem} expired at {cert.not_valid_after_utc.isoformat()}: revoke it and issue a "
            "new one (`vantage certs revoke`, `vantage certs issue`)"
        )
    if (directory / REGISTRY).exists():
        serial = _serial(cert)
        for entry in _read_registry(directory):
            if entry["serial"] == serial and entry["revoked_at"] is not None:
                raise CertsError(
                    f"{entry['cn']} was revoked at {entry['revoked_at']}: issue a new identity "
                    "with `vantage certs issue` and use it instead"
                )
    key = _load_key(pem.with_suffix(".key"))
    if key.public_key() != cert.public_key():
        raise CertsError(f"{pem.with_suffix('.key')} is not the key of {pem}: copy the pair again")


def _identity(cn: str, pem: Path) -> Identity:
    """The identity a certificate's common name spells, or a `CertsError` naming the file."""
    try:
        return Identity.parse(cn)
    except IdentityError as exc:
        raise CertsError(f"{pem} is not a Vantage identity's certificate: {exc}") from None


def _checked_days(days: int) -> None:
    """Refuse a validity that is not a positive number of days."""
    if days < 1:
        raise CertsError(f"a certificate must be valid for at least a day (--days), not {days}")


def _now() -> datetime:
    """The current time, in UTC."""
    return datetime.now(UTC)


def _new_key() -> EllipticCurvePrivateKey:
    """A new EC P-256 private key."""
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _ca_certificate(key: EllipticCurvePrivateKey) -> x509.Certificate:
    """The self-signed CA: it signs certificates and CRLs, and no intermediate CA below it."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    name = x509.Name([x509.NameAttribute(x509.NameOID.COMMON_NAME, _CA_NAME)])
    public = key.public_key()
    return (
        _validity(x509.CertificateBuilder(), _CA_DAYS)
        .subject_name(name)
        .issuer_name(name)
        .public_key(public)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(public), critical=False)
        .sign(key, hashes.SHA256())
    )


def _leaf_certificate(
    cn: str,
    key: EllipticCurvePrivateKey,
    ca: x509.Certificate,
    ca_key: EllipticCurvePrivateKey,
    days: int,
    san: x509.SubjectAlternativeName | None,
) -> x509.Certificate:
    """A CA-signed certificate of ``cn`` for TLS servers and clients alike."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    public = key.public_key()
    eku = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
    builder = (
        _validity(x509.CertificateBuilder(), days)
        .subject_name(x509.Name([x509.NameAttribute(x509.NameOID.COMMON_NAME, cn)]))
        .issuer_name(ca.subject)
        .public_key(public)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage(eku), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(public), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
            critical=False,
        )
    )
    if san is not None:
        builder = builder.add_extension(san, critical=False)
    return builder.sign(ca_key, hashes.SHA256())


def _validity(builder: x509.CertificateBuilder, days: int) -> x509.CertificateBuilder:
    """A builder with a random serial, valid from a few minutes ago for ``days`` days."""
    from cryptography import x509

    now = _now()
    return (
        builder.serial_number(x509.random_serial_number())
        .not_valid_before(now - _CLOCK_SKEW)
        .not_valid_after(now + timedelta(days=days))
    )


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    """A CA signs certificates and CRLs; a leaf signs TLS handshakes."""
    from cryptography import x509

    return x509.KeyUsage(
        digital_signature=not ca,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _router_names(hosts: Sequence[str]) -> x509.SubjectAlternativeName:
    """The router's subject alternative names: each host as an IP address if it is one, else
    as a DNS name."""
    from cryptography import x509

    names: list[x509.GeneralName] = []
    for host in dict.fromkeys(hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            if not host or any(c in host for c in "/: *"):
                raise CertsError(
                    f"--host {host!r} is neither an IP address nor a DNS name"
                ) from None
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def _load_ca(directory: Path) -> tuple[x509.Certificate, EllipticCurvePrivateKey]:
    """The CA certificate and key of ``directory``."""
    from cryptography.hazmat.primitives.asymmetric import ec

    if not ((directory / CA_CERT).is_file() and (directory / CA_KEY).is_file()):
        raise CertsError(
            f"{directory} holds no CA ({CA_CERT} and {CA_KEY}): create one with "
            f"`vantage certs init {directory}`, or issue on the host that keeps {CA_KEY}"
        )
    key = _load_key(directory / CA_KEY)
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertsError(f"{directory / CA_KEY} is not an EC key: recreate the CA with init")
    return _load_cert(directory / CA_CERT), key


def _load_cert(path: Path) -> x509.Certificate:
    """The PEM certificate at ``path``."""
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except ValueError:
        raise CertsError(f"{path} is not a PEM certificate") from None


def _load_key(path: Path) -> Any:
    """The unencrypted PEM private key at ``path``."""
    from cryptography.hazmat.primitives import serialization

    try:
        return serialization.load_pem_private_key(path.read_bytes(), password=None)
    except (ValueError, TypeError):
        raise CertsError(f"{path} is not an unencrypted PEM private key") from None


def _common_name(cert: x509.Certificate) -> str:
    """A certificate's subject common name ('' when it has none)."""
    from cryptography import x509

    names = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)
    return str(names[0].value) if names else ""


def _serial(cert: x509.Certificate) -> str:
    """A certificate's serial number, in hex."""
    return format(cert.serial_number, "x")


def _key_pem(key: EllipticCurvePrivateKey) -> bytes:
    """A private key as unencrypted PKCS#8 PEM (the file's mode protects it)."""
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _cert_pem(cert: x509.Certificate) -> bytes:
    """A certificate as PEM."""
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _read_registry(directory: Path) -> list[dict[str, Any]]:
    """The entries of ``directory``'s registry."""
    path = directory / REGISTRY
    if not path.is_file():
        raise CertsError(
            f"{directory} has no {REGISTRY}: use the directory `vantage certs init` made"
        )
    try:
        data = json.loads(path.read_text())
        if data["version"] != 1:
            raise CertsError(f"{path} is of version {data['version']}; this Vantage reads 1")
        entries: list[dict[str, Any]] = data["identities"]
        complete = all(entry.keys() >= _FIELDS for entry in entries)
    except (ValueError, KeyError, TypeError, AttributeError):
        complete = False
    if not complete:
        raise CertsError(f"{path} is not a Vantage certificate registry: restore it from a backup")
    return entries


def _write_registry(directory: Path, entries: list[dict[str, Any]]) -> None:
    """Replace ``directory``'s registry with ``entries``."""
    text = json.dumps({"version": 1, "identities": entries}, indent=2) + "\n"
    _write(directory / REGISTRY, text.encode())


def _write(path: Path, data: bytes, *, secret: bool = False) -> None:
    """Replace ``path`` with ``data`` atomically; a secret is never readable by others."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if secret else 0o644)
    try:
        with os.fdopen(fd, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
