"""The router's access control: which identity may send and receive what, by certificate name.

Zenoh's ``access_control`` (default deny) is built from the identities a cluster has issued.
Each identity may send only on keys of its namespace that end in its own common name, and only
the message kinds of its role; it receives only what its role needs. So the last chunk of a
key is the authenticated sender, one namespace never sees another, and a lease id or a plan
travels only between the worker or client that asked and the dispatcher that answered.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from common.identity import Identity, Role

__all__ = ["access_control", "role_rules"]

#: Queries each role may send, by verb: ``vantage/<ns>/<verb>/<cn>``.
_QUERIES: dict[Role, tuple[str, ...]] = {
    "client": ("submit", "status", "result", "cancel"),
    "worker": ("heartbeat", "complete", "fail", "blob-put", "lease", "blob/*"),
    "bridge": ("heartbeat", "complete", "fail", "blob-put", "lease", "blob/*", "status"),
    "operator": ("status", "result", "cancel", "dead-letters", "redrive"),
    "dispatcher": (),
}
#: Every verb the dispatcher serves.
_SERVED = (
    *("submit", "status", "result", "cancel", "dead-letters", "redrive"),
    *("heartbeat", "complete", "fail", "blob-put", "lease", "blob/*"),
)

#: The robot channels a bridge publishes.
_TELEMETRY = ("command", "ack", "capture", "image", "tf")

#: Keys each role may publish on (their last chunk is the publisher's name).
_PUTS: dict[Role, tuple[str, ...]] = {
    "client": (),
    "worker": (),
    # a bridge's telemetry only: stop and resume are the operators' and the dispatcher's
    "bridge": ("events/*", *(f"robot/*/{channel}" for channel in _TELEMETRY)),
    "operator": ("robot/*/stop", "robot/*/resume"),
    "dispatcher": ("events/*", "robot/*/stop"),
}
#: Keys each role may subscribe to (whoever published them).
_SUBSCRIBES: dict[Role, tuple[str, ...]] = {
    "client": ("events/**",),
    "worker": (),
    "bridge": ("events/**", "robot/*/stop/*", "robot/*/resume/*"),
    "operator": ("events/**", "robot/**"),
    "dispatcher": (),
}


def role_rules(identity: Identity) -> list[dict[str, Any]]:
    """The ACL rules of one identity: what it may send (ingress at the router) and receive
    (egress)."""
    root = f"vantage/{identity.namespace}"
    me = identity.cn
    role = identity.role
    queries = [f"{root}/{verb}/{me}" for verb in _QUERIES[role]]
    puts = [f"{root}/{key}/{me}" for key in _PUTS[role]]
    subscribed = [f"{root}/{key}" for key in _SUBSCRIBES[role]]
    rules: list[tuple[str, str, list[str]]] = [
        ("query", "ingress", queries),
        ("reply", "egress", queries),
        ("put", "ingress", puts),
        ("declare_subscriber", "ingress", subscribed),
        ("put", "egress", subscribed),
        # declarations reach everyone in the namespace: they name keys, never carry data
        ("declare_subscriber", "egress", [f"{root}/**"]),
        ("declare_queryable", "egress", [f"{root}/**"]),
    ]
    if role in ("worker", "bridge"):
        rules.append(("liveliness_token", "ingress", [f"{root}/alive/*/{me}/*"]))
    if role == "dispatcher":
        served = [f"{root}/{verb}/*" for verb in _SERVED]
        rules += [
            ("declare_queryable", "ingress", served),
            ("query", "egress", served),
            ("reply", "ingress", served),
            ("declare_liveliness_subscriber", "ingress", [f"{root}/alive/**"]),
            ("liveliness_token", "egress", [f"{root}/alive/**"]),
        ]
    return [
        {
            "id": f"{me}:{message}:{flow}",
            "messages": [message],
            "flows": [flow],
            "permission": "allow",
            "key_exprs": keys,
        }
        for message, flow, keys in rules
        if keys
    ]


def access_control(identities: Iterable[Identity]) -> dict[str, Any]:
    """Zenoh's ``access_control`` section for a router serving ``identities``; anything not
    allowed, including every certificate not named, is denied."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for identity in sorted(set(identities), key=lambda i: i.cn):
        own = role_rules(identity)
        rules += own
        subjects.append({"id": identity.cn, "cert_common_names": [identity.cn]})
        policies.append({"rules": [r["id"] for r in own], "subjects": [identity.cn]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
