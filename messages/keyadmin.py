"""Key ring administration behind ``tandem-gcs keys`` (list, create, rotate).

``tandem-gcs keys {list,create,rotate NAME...} [--config DIR]`` (also
``python -m messages.keyadmin ...``). Names are node
names (``sim``, ``fc``, ``gcs``, ``recorder``, ``bridge``) or ``SYSID/COMPID``. Rotation makes
a new signing key and, with Zenoh TLS on, a new key pair and certificate (the trust bundle
``ca.pem`` drops the old one); processes holding the old ones must restart. Exit status
0, or 2 with a message on stderr for bad names or a bad ring.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from common.config import ConfigError
from messages import keys
from messages.config import ensure_local_keyring, load_bus_config, node_identities
from messages.keyring import describe, ensure_tls, revoke_tls, rotate_key, tls_files

NAMES = {
    "sim": keys.SIMULATOR,
    "fc": keys.FLIGHT_CONTROLLER,
    "gcs": keys.GROUND_STATION,
    "recorder": keys.RECORDER,
    "bridge": keys.MAVLINK_BRIDGE,
}


def identity(name: str) -> keys.NodeId:
    """A node name or ``SYSID/COMPID`` as an identity; ValueError if neither."""
    if name in NAMES:
        return NAMES[name]
    parts = name.split("/")
    if len(parts) == 2 and all(p.isdigit() for p in parts):
        sysid, compid = (int(p) for p in parts)
        if 0 < sysid < 256 and 0 <= compid < 256:
            return keys.NodeId(sysid, compid)
    raise ValueError(f"unknown identity {name!r} (use {', '.join(NAMES)} or SYSID/COMPID)")


def list_lines(config_dir) -> list[str]:
    """One line per key: identity, node name, fingerprint, modified."""
    cfg = load_bus_config(config_dir, env=None)
    names = {v: k for k, v in NAMES.items()}
    lines = [f"key ring {cfg.keyring_path} (security {'on' if cfg.security.enabled else 'OFF'})"]
    for node, fp, mtime in describe(cfg.keyring_path):
        name = names.get(node, "-")
        tls = "tls" if tls_files(cfg.keyring_path, node)[1].exists() else "no tls"
        lines.append(f"  {node.sysid:>3}/{node.compid:<3} {name:9s} {fp}  {mtime}  {tls}")
    return lines


def owner_spec(text: str) -> tuple[int, int]:
    """``UID:GID`` as two non-negative ints (argparse type)."""
    parts = text.split(":")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise argparse.ArgumentTypeError(f"expected UID:GID (two numbers), got {text!r}")
    return int(parts[0]), int(parts[1])


def give_ring(ring: Path, state: Path, owner: tuple[int, int]) -> None:
    """Make ``state`` (0700) and give ``ring``, every file under it and ``state`` to
    ``owner``; a ConfigError when this user may not (chown needs root)."""
    state.mkdir(parents=True, exist_ok=True, mode=0o700)
    try:
        paths = dict.fromkeys([ring, *ring.rglob("*"), state, *state.rglob("*")])  # once each
        for path in paths:  # (the state directory may lie inside the ring)
            os.chown(path, *owner)
    except PermissionError:
        raise ConfigError(
            f"--owner {owner[0]}:{owner[1]}: this user (uid {os.geteuid()}) may not give "
            f"{ring} away (run as root, or leave --owner out)"
        ) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``keys`` arguments (``list``, ``create``, ``rotate NAME...``, each with --config)."""
    config = argparse.ArgumentParser(add_help=False)
    config.add_argument("--config", help="config directory (default: the project's config/)")
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    sub.add_parser("list", parents=[config], help="list the keys of the ring")
    create = sub.add_parser(
        "create", parents=[config], help="create the ring and every missing key / certificate"
    )
    create.add_argument(
        "--owner",
        metavar="UID:GID",
        type=owner_spec,
        help="then give the ring, its files and its state directory to UID:GID (as root: "
        "compose's `keys` service makes the ring its containers read)",
    )
    rot = sub.add_parser("rotate", parents=[config], help="replace the named identities' keys")
    rot.add_argument("names", nargs="+", help="sim, fc, gcs, recorder, bridge or SYSID/COMPID")


def run(args: argparse.Namespace) -> int:
    """Carry out parsed ``keys`` arguments; 0, or 2 with a message on stderr."""
    try:
        if args.action == "create":
            ring, created = ensure_local_keyring(args.config)
            print(f"created {len(created)} keys in {ring}" if created else f"{ring}: complete")
            if args.owner is not None:
                give_ring(ring, load_bus_config(args.config).state_path, args.owner)
                print(f"{ring}: owned by {args.owner[0]}:{args.owner[1]}")
        elif args.action == "rotate":
            nodes = [identity(n) for n in args.names]
            cfg = load_bus_config(args.config)
            known = set(node_identities(cfg.security))
            unknown = [f"{n.sysid}/{n.compid}" for n in nodes if n not in known]
            if unknown:
                raise ValueError(f"not in the role table: {', '.join(unknown)} (nothing rotated)")
            for node in nodes:
                rotate_key(cfg.keyring_path, node)
                if cfg.security.zenoh_tls:
                    revoke_tls(cfg.keyring_path, node)
                    ensure_tls(cfg.keyring_path, [node])
                print(f"rotated {node.sysid}/{node.compid}: restart the processes that use it")
        for line in list_lines(args.config):
            print(line)
    except (ConfigError, ValueError) as exc:
        print(f"tandem-gcs keys: error: {exc}", file=sys.stderr)
        return 2
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="tandem-gcs keys", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
