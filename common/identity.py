"""Who is on the bus: identities by role and namespace, and the name each sends under.

An identity is a certificate's common name, ``<namespace>.<role>.<name>``. Every key a
process sends on ends in its identity, and on a secure cluster the router's access control
lets each certificate send only on keys ending in its own name, so the last key chunk of a
received message is the authenticated sender (see `common.acl`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal, cast, get_args

from common.errors import VantageError

__all__ = [
    "ANONYMOUS",
    "ROLES",
    "Identity",
    "IdentityError",
    "Role",
    "sender",
    "sent_by",
    "worker_name",
]

Role = Literal["client", "worker", "dispatcher", "bridge", "operator"]
ROLES: tuple[Role, ...] = get_args(Role)

#: The name an unauthenticated process sends under (a cluster without ``--secure``).
ANONYMOUS = "anonymous"

_WORD = re.compile(r"[a-z0-9][a-z0-9_-]{0,62}")


class IdentityError(VantageError):
    """Raised for a common name that is not ``<namespace>.<role>.<name>``."""


@dataclass(frozen=True)
class Identity:
    """A namespace, a role in it and a name unique within the role (a host, a person)."""

    namespace: str
    role: Role
    name: str

    def __post_init__(self) -> None:
        for what, word in (("namespace", self.namespace), ("name", self.name)):
            if not _WORD.fullmatch(word):
                raise IdentityError(
                    f"{what} {word!r} must be 1-63 of a-z 0-9 _ - (starting with a letter or digit)"
                )
        if self.role not in ROLES:
            raise IdentityError(f"role {self.role!r} is not one of {', '.join(ROLES)}")

    @property
    def cn(self) -> str:
        """The certificate common name, and the last chunk of every key it sends on."""
        return f"{self.namespace}.{self.role}.{self.name}"

    @classmethod
    def parse(cls, cn: str) -> Identity:
        """The identity a common name spells; `IdentityError` when it spells none."""
        parts = cn.split(".")
        if len(parts) != 3:
            raise IdentityError(f"{cn!r} is not <namespace>.<role>.<name>")
        namespace, role, name = parts
        return cls(namespace, cast(Role, role), name)

    def __str__(self) -> str:
        return self.cn


def sender(key: str) -> str:
    """The identity a key was sent under: its last chunk."""
    return key.rsplit("/", 1)[-1]


def worker_name(holder: str) -> str:
    """The configured name in a lease holder ``<identity>/<name>.<pid>`` (as events give it)."""
    return holder.rsplit("/", 1)[-1].rsplit(".", 1)[0]


def sent_by(key: str, namespace: str, roles: tuple[Role, ...]) -> bool:
    """Whether ``key`` was sent by an identity of ``namespace`` in one of ``roles``."""
    try:
        identity = Identity.parse(sender(key))
    except IdentityError:
        return False
    return identity.namespace == namespace and identity.role in roles
