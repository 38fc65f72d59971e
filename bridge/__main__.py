"""tandem-mavlink: the MAVLink bridge process, and ``probe`` (is the vehicle visible over UDP?).

tandem-mavlink [--config DIR] [--bind-host H] [--gcs-port P] [--gcs-remote H:P]
               [--api-port P] [--api-remote H:P] [--signing auto|on|off]
tandem-mavlink probe [--host H] [--port 18570] [--timeout 5] [--passphrase P] [--link L]
tandem-mavlink signing show|set [--link gcs|api] [PASSPHRASE]
"""

from __future__ import annotations

import argparse
import logging
import signal
import socket
import sys
import time

from common.config import ConfigError
from common.process_exit import dump_stacks_on_abort, exit_now


def _serve(args) -> int:
    from bridge.config import load_settings
    from bridge.node import BRIDGE_ID, MavlinkBridge
    from messages.bus import Bus
    from messages.codec import Codec
    from messages.config import load_bus_config

    try:
        settings = load_settings(
            args.config,
            bind_host=args.bind_host,
            gcs_port=args.gcs_port,
            gcs_remote=args.gcs_remote,
            api_port=args.api_port,
            api_remote=args.api_remote,
            signing=args.signing,
            mode=args.mode,
            speed=args.speed,
        )
        bus_cfg = load_bus_config(args.config, node=None)
    except (ConfigError, ValueError) as exc:
        print(f"tandem-mavlink: {exc}", file=sys.stderr)
        return 2
    bus = Bus(bus_cfg, Codec(*BRIDGE_ID))
    bridge = None
    try:
        bridge = MavlinkBridge(settings, bus, bus_cfg.keyring_path)
        bridge.open_links()
    except (OSError, ValueError) as exc:
        print(f"tandem-mavlink: {exc}", file=sys.stderr)
        if bridge is not None:
            bridge.close()
        bus.close()
        return 2
    signal.signal(signal.SIGTERM, lambda *_: bridge.stop())
    signal.signal(signal.SIGINT, lambda *_: bridge.stop())
    ports = ", ".join(f"{link.name} UDP {link.port}" for link in bridge.links)
    print(f"tandem-mavlink: vehicle 1/1 on {ports}; bus identity 255/240", flush=True)
    pace = settings.mavlink.lockstep.client_pace
    if settings.lockstep and pace > 0:
        print(
            f"tandem-mavlink: lockstep: while a UDP client is connected the simulator steps at "
            f"most {pace:g}x the wall clock (mavlink.toml [lockstep] client_pace)",
            flush=True,
        )
    elif settings.lockstep:
        print(
            "tandem-mavlink: lockstep: the vehicle flies at timing.toml's pace, not in real time "
            "(clients polling at a fixed rate may miss short modes; [lockstep] client_pace = 1)",
            flush=True,
        )
    try:
        bridge.run()
    finally:
        bridge.close()
        bus.close()
    return 0


def _probe_key(args) -> bytes | None:
    """The probe's signing key: from ``--passphrase``, else the link's key in the key ring
    when it can be read (as in compose), else None (unsigned)."""
    from bridge import udp_signing
    from messages.config import load_bus_config

    if args.passphrase:
        return udp_signing.passphrase_key(args.passphrase)
    try:
        ring = load_bus_config(args.config, node=None, verify_keyring=False).keyring_path
        found = udp_signing.find_key(ring, args.link)
    except (ConfigError, OSError, ValueError):
        return None
    return None if found is None else found[0]


def _probe(args) -> int:
    """Exit 0 when a PX4-identified HEARTBEAT from 1/1 answers within the timeout."""
    from messages.dialect import mavlink as mav

    sender = mav.MAVLink(None, srcSystem=254, srcComponent=mav.MAV_COMP_ID_ONBOARD_COMPUTER)
    key = _probe_key(args)
    if key is not None:  # a signing link drops unsigned frames; an open one takes signed ones
        from bridge.udp_signing import Signer

        Signer(sender, key, 0).before_pack()
    # not a GCS heartbeat: a health probe must not feed the fc's GCS-loss failsafe
    hello = mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    ).pack(sender)
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    deadline = time.monotonic() + args.timeout
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(0.5)
        while time.monotonic() < deadline:
            sock.sendto(hello, (args.host, args.port))
            try:
                data, _ = sock.recvfrom(65536)
            except TimeoutError:
                continue
            for msg in parser.parse_buffer(data) or []:
                if (
                    msg.get_type() == "HEARTBEAT"
                    and (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1)
                    and msg.autopilot == mav.MAV_AUTOPILOT_PX4
                ):
                    print("vehicle 1/1 visible")
                    return 0
    print(f"no vehicle HEARTBEAT from {args.host}:{args.port} in {args.timeout} s", file=sys.stderr)
    return 1


def _signing(args) -> int:
    """Show a link's signing key (and how clients use it), or set it from a passphrase."""
    from bridge import udp_signing
    from bridge.config import load_settings
    from bridge.links import is_loopback
    from messages.config import load_bus_config

    try:
        settings = load_settings(args.config)
        ring = load_bus_config(args.config, node=None, verify_keyring=False).keyring_path
    except (ConfigError, ValueError) as exc:
        print(f"tandem-mavlink: {exc}", file=sys.stderr)
        return 2
    cfg = settings.mavlink
    link = cfg.gcs_link if args.link == "gcs" else cfg.api_link
    if args.action == "set":
        if not args.passphrase:
            print("tandem-mavlink: signing set needs a PASSPHRASE", file=sys.stderr)
            return 2
        path = udp_signing.store_key(ring, args.link, udp_signing.passphrase_key(args.passphrase))
        print(f"{args.link} link: key stored in {path} (restart tandem-mavlink)")
        return 0
    on = link.signing == "on" or (link.signing == "auto" and not is_loopback(cfg.bind_host))
    try:
        key, source = udp_signing.load_key(ring, args.link)
    except (OSError, ValueError) as exc:
        print(f"tandem-mavlink: {exc}", file=sys.stderr)
        return 2
    phrase = udp_signing.derived_passphrase(ring, args.link)
    print(f"{args.link} link (UDP {link.port}): signing {'on' if on else 'off'} "
          f"(signing = {link.signing!r}, bind_host {cfg.bind_host})")  # fmt: skip
    print(f"key: {key.hex()} ({source})")
    if not udp_signing.key_file(ring, args.link).exists() and phrase is not None:
        print(f"passphrase: {phrase}")
        print(f"  MAVProxy:  signing key {phrase}")
        print(f"  pymavlink: conn.setup_signing(hashlib.sha256(b'{phrase}').digest())")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tandem-mavlink", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="config directory (default: the project's config/)")
    parser.add_argument("--bind-host", help="address both UDP links bind")
    parser.add_argument("--gcs-port", type=int, help="GCS link UDP port (PX4 SITL: 18570)")
    parser.add_argument("--gcs-remote", help="HOST:PORT the GCS link sends to ('' = none)")
    parser.add_argument("--api-port", type=int, help="API link UDP port (PX4 SITL: 14580)")
    parser.add_argument("--api-remote", help="HOST:PORT the API link sends to ('' = none)")
    parser.add_argument(
        "--signing", choices=["auto", "on", "off"], help="MAVLink 2 signing on both links"
    )
    parser.add_argument("--mode", choices=["lockstep", "realtime"], help="override timing.toml")
    parser.add_argument("--speed", type=float, help="lockstep mission pace, as tandem-sim's")
    parser.add_argument("--log-level", default="INFO")
    parser.add_argument(
        "--check-config",
        action="store_true",
        help="load and check mavlink.toml and the files it needs, then exit (0 good, 2 bad)",
    )
    sub = parser.add_subparsers(dest="command")
    probe = sub.add_parser("probe", help="exit 0 if the vehicle answers over UDP")
    probe.add_argument("--host", default="127.0.0.1")
    probe.add_argument("--port", type=int, default=18570)
    probe.add_argument("--timeout", type=float, default=5.0)
    probe.add_argument(
        "--passphrase", help="sign with this passphrase (default: the link's key in the ring)"
    )
    probe.add_argument("--link", choices=["gcs", "api"], default="gcs", help="whose ring key")
    signing = sub.add_parser("signing", help="show or set a UDP link's signing key")
    signing.add_argument("action", choices=["show", "set"])
    signing.add_argument("passphrase", nargs="?", help="set: the new key's passphrase")
    signing.add_argument("--link", choices=["gcs", "api"], default="gcs")
    args = parser.parse_args(argv)
    if args.check_config:
        from bridge.config import load_settings

        try:
            load_settings(args.config)
        except ConfigError as exc:
            print(f"tandem-mavlink: config error: {exc}", file=sys.stderr)
            return 2
        return 0
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(message)s")
    if args.command == "probe":
        return _probe(args)
    if args.command == "signing":
        return _signing(args)
    dump_stacks_on_abort()
    exit_now(_serve(args))  # closed: no module teardown


if __name__ == "__main__":
    sys.exit(main())
