"""Zenoh session security: mutual TLS between the nodes and access control per key owner.

The second wall behind frame signing (bus.toml ``[security] zenoh_tls``). Every link is
TLS with client certificates (``enable_mtls``): a session without a certificate of the
ring's CA cannot connect at all. Each session's access control (default deny) admits a
put on ``tandem/<sysid>/<compid>/**`` only from the session whose certificate common
name is ``tandem-<sysid>-<compid>`` (the key's owner, :func:`messages.keyring.common_name`),
so a session holding one identity's certificate cannot put on another's keys: Zenoh
drops the frame before the bus sees it. Declarations, queries and liveliness are
allowed between ring members; every put may leave (egress) but the kinds bus.toml's readers
table withholds from an identity (the simulator's truth from the fc flying on sensors): those
its session neither sends to that certificate nor, being that identity, takes in.

Locators written ``tcp/...`` are used as ``tls/...`` (same host and port), so bus.toml,
the environment and docker compose keep one spelling. Peers connect by address:
certificates are checked against the ring's CA, not against the host name
(``verify_name_on_connect`` off); identity comes from the common name.

Measured here (Zenoh 1.10, peer mode): without credentials no link opens; with a
CA-signed certificate of another identity the link opens and its puts on foreign keys
are refused in both directions of a peer-to-peer link (user/password authentication
identifies only the connecting side, so it cannot guard both ends of a mesh link).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path

import zenoh

from messages.keyring import check_tls, common_name
from messages.keys import PREFIX

OTHER_MESSAGES = (
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)


def tls_locator(locator: str) -> str:
    """``tcp/host:port`` -> ``tls/host:port``; other locators unchanged."""
    return "tls/" + locator[4:] if locator.startswith("tcp/") else locator


def access_control(
    owners: Iterable[tuple[int, int]],
    extra_subjects: Iterable[str] = (),
    withheld: Mapping[tuple[int, int], Iterable[str]] | None = None,
    refused: Iterable[str] = (),
) -> dict:
    """The ``access_control`` section: puts only by each key's owner, the rest among members;
    no put of a message named in ``withheld[identity]`` goes out to that identity, and none
    named in ``refused`` (this session's own withheld kinds) comes in (deny outranks allow)."""
    owners = sorted(set(owners))
    names = [common_name(o) for o in owners] + list(extra_subjects)
    rules = [
        {
            "id": "others",
            "messages": list(OTHER_MESSAGES),
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": ["**"],
        },
        {
            "id": "put-out",
            "messages": ["put"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [f"{PREFIX}/**"],
        },
    ]
    subjects = [{"id": n, "cert_common_names": [n]} for n in names]
    policies = [{"rules": ["others", "put-out"], "subjects": names}]
    for owner in owners:
        rule = f"put-in-{owner[0]}-{owner[1]}"
        rules.append(
            {
                "id": rule,
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [f"{PREFIX}/{owner[0]}/{owner[1]}/**"],
            }
        )
        policies.append({"rules": [rule], "subjects": [common_name(owner)]})
    for identity, kinds in sorted((withheld or {}).items()):
        kinds = sorted(set(kinds))
        if not kinds:
            continue
        rule = f"withhold-{identity[0]}-{identity[1]}"
        rules.append(_deny(rule, "egress", kinds))
        policies.append({"rules": [rule], "subjects": [common_name(identity)]})
    refused = sorted(set(refused))
    if refused:
        rules.append(_deny("refuse", "ingress", refused))
        policies.append({"rules": ["refuse"], "subjects": names})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _deny(rule_id: str, flow: str, names: list[str]) -> dict:
    return {
        "id": rule_id,
        "messages": ["put"],
        "flows": [flow],
        "permission": "deny",
        "key_exprs": [f"{PREFIX}/*/*/{n}/**" for n in names],  # addressed or not
    }


def secure_zenoh_config(
    zconf: zenoh.Config,
    keyring: Path,
    me: tuple[int, int] | str,
    owners: Iterable[tuple[int, int]],
    listen: Iterable[str],
    connect: Iterable[str],
    withheld: Mapping[tuple[int, int], Iterable[str]] | None = None,
    refused: Iterable[str] = (),
) -> None:
    """Put TLS endpoints, this identity's certificate and the access control into ``zconf``."""
    ca, crt, key = check_tls(keyring, me)
    zconf.insert_json5("listen/endpoints", json.dumps([tls_locator(e) for e in listen]))
    zconf.insert_json5("connect/endpoints", json.dumps([tls_locator(e) for e in connect]))
    tls = {
        "root_ca_certificate": str(ca),
        "listen_certificate": str(crt),
        "listen_private_key": str(key),
        "connect_certificate": str(crt),
        "connect_private_key": str(key),
        "enable_mtls": True,
        "verify_name_on_connect": False,
    }
    zconf.insert_json5("transport/link/tls", json.dumps(tls))
    zconf.insert_json5(
        "access_control",
        json.dumps(access_control(owners, [common_name("router")], withheld, refused)),
    )
