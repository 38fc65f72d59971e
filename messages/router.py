"""tandem-router: a Zenoh session in router mode, the rendezvous of the container stack.

The nodes of ``docker-compose.yml`` connect to it by service name
(``tcp/router:7447``) beside connecting to one another on their fixed ports (a full
mesh: Zenoh >= 1.9 routers no longer broker data between peers, and a link learnt
from the router's gossip can come too late); other Zenoh tools find the stack here.
It is the package's own entry point, so it speaks exactly the installed Zenoh
version and needs no image registry. Ends cleanly on SIGTERM / SIGINT (it is PID 1 in its container).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

import zenoh

from common.config import ConfigError
from messages.config import BusConfig, load_bus_config, role_table
from messages.keyring import ROUTER, check_tls
from messages.zenoh_auth import secure_zenoh_config


def router_config(listen: tuple[str, ...], cfg: BusConfig) -> zenoh.Config:
    """Zenoh config of a router listening on ``listen`` (locators), connecting nowhere.

    With security and Zenoh TLS on, the router presents the ring's ``router`` certificate,
    admits only ring members, and itself puts nothing (the access control of the nodes)."""
    zconf = zenoh.Config()
    zconf.insert_json5("mode", json.dumps("router"))
    zconf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    zconf.insert_json5("connect/endpoints", json.dumps([]))
    zconf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    if cfg.security.enabled and cfg.security.zenoh_tls:
        members = role_table(cfg.security).identities
        secure_zenoh_config(zconf, cfg.keyring_path, ROUTER, members, listen, ())
    return zconf


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tandem-router",
        description="Zenoh router for the tandem stack (containers: every node connects to it).",
        epilog="examples:\n  tandem-router --listen tcp/0.0.0.0:7447\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", help="config directory (default: the project's config/)")
    p.add_argument(
        "--listen",
        help="Zenoh endpoints to listen on, comma-separated (default: TANDEM_BUS_LISTEN)",
    )
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = load_bus_config(args.config, verify_keyring=False)
        if cfg.security.enabled and cfg.security.zenoh_tls:
            check_tls(cfg.keyring_path, ROUTER)
    except ConfigError as exc:
        print(f"tandem-router: config error: {exc}", file=sys.stderr)
        return 2
    listen = tuple(args.listen.split(",")) if args.listen else cfg.listen
    if not listen:
        print(
            "tandem-router: error: no listen endpoint (--listen or TANDEM_BUS_LISTEN)",
            file=sys.stderr,
        )
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = zenoh.open(router_config(listen, cfg))
    print(f"tandem-router: zid {session.info.zid()} listening on {', '.join(listen)}", flush=True)
    while not stop.wait(0.5):
        pass
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
