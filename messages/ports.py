"""Stacks side by side: one offset moves every port of a stack (issue 26).

``tandem-gcs up --port-offset N`` (or ``TANDEM_PORT_OFFSET=N`` in the environment of ``up`` and
of every later command) adds N to each bus endpoint of bus.toml ``[nodes]`` (and to explicit
``listen`` / ``connect`` ones), to tandem-mavlink's two bound UDP ports and to the viewer's
ports. The config files are not edited: the nodes get their endpoints from the environment
(``TANDEM_BUS_LISTEN`` / ``TANDEM_BUS_CONNECT``, messages/config.py) and tandem-mavlink from
its flags, so a campaign's case ids (digests of the config files) do not change.
"""

from __future__ import annotations

import os

from messages.config import CONNECT_ENV, LISTEN_ENV, BusConfig, load_bus_config

PORT_OFFSET_ENV = "TANDEM_PORT_OFFSET"
MAX_OFFSET = 10000
# node role in bus.toml -> the launcher's name of its process
ROLES = {"simulator": "sim", "flight": "fc", "recorder": "recorder", "ground": "gcs"}


class PortOffsetError(ValueError):
    """A port offset that is not a whole number in [0, MAX_OFFSET], or moves a port past 65535."""


def port_offset(value: int | None = None) -> int:
    """``value`` (``--port-offset``) if given, else ``$TANDEM_PORT_OFFSET``, else 0."""
    if value is None:
        raw = os.environ.get(PORT_OFFSET_ENV, "").strip()
        if not raw:
            return 0
        try:
            value = int(raw)
        except ValueError:
            raise PortOffsetError(f"{PORT_OFFSET_ENV}={raw!r}: not a whole number") from None
    if not 0 <= value <= MAX_OFFSET:
        raise PortOffsetError(f"port offset {value}: must be in 0..{MAX_OFFSET}")
    return value


def shift(endpoint: str, offset: int) -> str:
    """``proto/host:port`` with ``port + offset`` (endpoints without a port as they are)."""
    if not offset:
        return endpoint
    head, sep, port = endpoint.rpartition(":")
    if not sep or not port.isdigit():
        return endpoint
    moved = int(port) + offset
    if moved > 65535:
        raise PortOffsetError(f"{endpoint} + {offset}: port {moved} is past 65535")
    return f"{head}:{moved}"


def shifted(cfg: BusConfig, offset: int) -> BusConfig:
    """``cfg`` with every listen and connect endpoint moved by ``offset``."""
    if not offset:
        return cfg
    return cfg.with_endpoints(
        listen=tuple(shift(e, offset) for e in cfg.listen),
        connect=tuple(shift(e, offset) for e in cfg.connect),
    )


def node_env(config_dir, role: str | None, offset: int) -> dict[str, str] | None:
    """The environment that gives node ``role`` (None: a process that listens nowhere, as
    tandem-mavlink) its moved endpoints; None without an offset."""
    if not offset:
        return None
    cfg = shifted(load_bus_config(config_dir, node=role, verify_keyring=False), offset)
    return {
        LISTEN_ENV: ",".join(cfg.listen),
        CONNECT_ENV: ",".join(cfg.connect),
        PORT_OFFSET_ENV: str(offset),
    }
