"""``vantage certs``: make and manage a secure cluster's certificates (`vantage.certs`).

``init`` creates the CA, the router's pair and a local identity of every role; ``issue`` adds
one identity, ``revoke`` withdraws one, ``list`` shows the registry. The router builds its
access control from the registry when it starts, so issuing and revoking take effect when it
restarts.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from common.identity import ROLES, Identity, IdentityError
from vantage import certs as library
from vantage.commands.errors import CommandError

if TYPE_CHECKING:
    _Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]

__all__ = ["add_certs_parser", "certs"]

_DIR_HELP = "the cluster's certificate directory, as `vantage certs init` made it"
_DAYS_HELP = f"days the certificate is valid (default: {library.DEFAULT_DAYS})"
_RESTART = "restart the router {what}: it builds its access control from registry.json at start"


def add_certs_parser(sub: _Subparsers) -> None:
    """``vantage certs init|issue|revoke|list``."""
    parser = sub.add_parser(
        "certs", help="make and manage the certificates of a secure cluster (mutual TLS)"
    )
    commands = parser.add_subparsers(dest="certs_command", required=True)
    init = commands.add_parser(
        "init", help="create a CA, the router's certificate and a local identity of every role"
    )
    init.add_argument(
        "directory", metavar="DIR", type=Path, help="directory to create them in (mode 0700)"
    )
    init.add_argument(
        "--namespace",
        dest="namespaces",
        metavar="NS",
        action="append",
        default=None,
        help="namespace to issue local identities in, repeatable (default: default)",
    )
    init.add_argument(
        "--host",
        dest="hosts",
        metavar="HOST",
        action="append",
        default=[],
        help="DNS name or IP address clients reach the router at, repeatable (always: "
        "localhost, 127.0.0.1, ::1)",
    )
    init.add_argument(
        "--days", type=int, metavar="N", default=library.DEFAULT_DAYS, help=_DAYS_HELP
    )
    _add_issue(commands)
    revoke = commands.add_parser("revoke", help="revoke an identity and delete its key")
    revoke.add_argument("directory", metavar="DIR", type=Path, help=_DIR_HELP)
    revoke.add_argument("cn", metavar="CN", help="the identity, <namespace>.<role>.<name>")
    listing = commands.add_parser("list", help="the identities issued, revoked ones included")
    listing.add_argument("directory", metavar="DIR", type=Path, help=_DIR_HELP)
    listing.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _add_issue(commands: _Subparsers) -> None:
    """``vantage certs issue DIR ROLE NAME``."""
    issue = commands.add_parser("issue", help="issue a certificate for one more identity")
    issue.add_argument("directory", metavar="DIR", type=Path, help=_DIR_HELP)
    issue.add_argument("role", metavar="ROLE", choices=ROLES, help=f"one of {', '.join(ROLES)}")
    issue.add_argument(
        "name", metavar="NAME", help="unique within the role and namespace: a host, a person"
    )
    issue.add_argument(
        "--namespace",
        metavar="NS",
        default="default",
        help="the identity's namespace (default: default)",
    )
    issue.add_argument(
        "--days", type=int, metavar="N", default=library.DEFAULT_DAYS, help=_DAYS_HELP
    )


def certs(args: argparse.Namespace) -> int:
    """Run ``vantage certs <command>``."""
    handler = {"init": _init, "issue": _issue, "revoke": _revoke, "list": _list}
    try:
        handler[args.certs_command](args)
    except IdentityError as exc:  # a namespace or name given on the command line
        raise CommandError(str(exc), usage=True) from None
    return 0


def _init(args: argparse.Namespace) -> None:
    """Create the CA and print what was made."""
    directory: Path = args.directory
    identities = library.init(directory, args.namespaces or ("default",), args.hosts, args.days)
    print(
        f"made {directory}: {library.CA_CERT} and {library.CA_KEY} (the CA), "
        f"{library.ROUTER_CERT} and {library.ROUTER_KEY} (the router)"
    )
    rows = [(i.cn, i.role, i.namespace, str(directory / f"{i.cn}.pem")) for i in identities]
    print(_table(("cn", "role", "namespace", "file"), rows))
    print(f"keep {library.CA_KEY} offline: anyone holding it can mint certificates")


def _issue(args: argparse.Namespace) -> None:
    """Issue one identity and say which files its host needs."""
    directory: Path = args.directory
    identity = Identity(args.namespace, args.role, args.name)
    cert = library.issue(directory, identity, args.days)
    print(f"issued {identity.cn}; copy to its host:")
    for path in (directory / library.CA_CERT, cert, cert.with_suffix(".key")):
        print(f"  {path}")
    print(_RESTART.format(what=f"to let {identity.cn} on"))


def _revoke(args: argparse.Namespace) -> None:
    """Revoke one identity."""
    library.revoke(args.directory, args.cn)
    print(f"revoked {args.cn} and deleted its key")
    print(_RESTART.format(what="for the revocation to take effect"))


def _list(args: argparse.Namespace) -> None:
    """Print the registry as a table or JSON."""
    issued = library.registry(args.directory)
    if args.json:
        entries = [
            {
                "cn": i.identity.cn,
                "role": i.identity.role,
                "namespace": i.identity.namespace,
                "serial": i.serial,
                "not_after": i.not_after,
                "revoked_at": i.revoked_at,
            }
            for i in issued
        ]
        print(json.dumps(entries, indent=2))
        return
    rows = [
        (i.identity.cn, i.identity.role, i.identity.namespace, i.not_after, i.revoked_at or "-")
        for i in issued
    ]
    print(_table(("cn", "role", "namespace", "expires", "revoked"), rows))


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """Plain columns, each as wide as its widest cell."""
    lines = [header, *rows]
    widths = [max(len(line[c]) for line in lines) for c in range(len(header))]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(line, widths, strict=True)).rstrip()
        for line in lines
    )
