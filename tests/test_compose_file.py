"""docker-compose.yml against the package: commands, mounts, endpoints, profiles (fast).

Commands are parsed by the real argparse parsers of the console scripts they name; the
bus environment of each node is resolved by ``messages.config.load_bus_config``.
``${VAR:-default}`` is interpolated as compose does (defaults, then TANDEM_MODE=lockstep).
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
import yaml

from flight.__main__ import build_parser as fc_parser
from ground.cli import build_parser as gcs_parser
from messages.config import load_bus_config
from messages.router import build_parser as router_parser
from sim.__main__ import build_parser as sim_parser

ROOT = Path(__file__).resolve().parent.parent
PARSERS = {
    "tandem-gcs": gcs_parser,
    "tandem-fc": fc_parser,
    "tandem-sim": sim_parser,
    "tandem-router": router_parser,
}
NODE_ROLES = {
    "sim": "simulator",
    "fc": "flight",
    "recorder": "recorder",
    "live": "recorder",
    "gcs": None,
    "mavlink": None,
}
UNPARSED = {"tandem-mavlink", "rerun"}  # no importable parser: checked to be console scripts
VAR = re.compile(r"\$\{(\w+)(?::-([^}]*))?\}")


def interpolate(value, env: dict[str, str]):
    """Compose's ``${VAR}`` / ``${VAR:-default}`` substitution, recursively."""
    if isinstance(value, str):
        return VAR.sub(lambda m: env.get(m.group(1)) or (m.group(2) or ""), value)
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    return value


def services(env=None) -> dict:
    raw = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    return interpolate(raw, env or {})["services"]


def parse(argv: list[str]):
    """Parse ``argv`` with the parser of its console script; fails on bad arguments."""
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    if argv[0] == "rerun":  # rerun-sdk's console script (a dependency), the web viewer
        return None
    assert argv[0] in scripts, f"{argv[0]} is not a console script of this package"
    if argv[0] in UNPARSED:
        return None
    try:
        return PARSERS[argv[0]]().parse_args(argv[1:])
    except SystemExit as exc:
        raise AssertionError(f"invalid arguments {argv}") from exc


def port(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


def router_service(svcs) -> tuple[str, str]:
    """(service name, listen endpoint) of the one service running tandem-router."""
    routers = [(n, s) for n, s in svcs.items() if s["command"][0] == "tandem-router"]
    assert len(routers) == 1
    name, svc = routers[0]
    return name, parse(svc["command"]).listen


def test_every_command_and_healthcheck_parses():
    for svc in services().values():
        parse(svc["command"])
        if "healthcheck" in svc:
            kind, *argv = svc["healthcheck"]["test"]
            assert kind == "CMD"
            parse(argv)
    parse(["tandem-gcs", "fly", "spiral"])  # the README's `docker compose run --rm gcs ...`


def test_services_profiles_restart_and_healthchecks():
    svcs = services()
    assert set(svcs) == {"router", "sim", "fc", "recorder", "mavlink", "viewer", "live", "gcs"}
    assert svcs["gcs"]["profiles"] == ["tools"]
    assert svcs["viewer"]["profiles"] == svcs["live"]["profiles"] == ["viewer"]
    assert all("profiles" not in s for n, s in svcs.items() if n not in ("gcs", "viewer", "live"))
    for name in ("sim", "fc", "recorder", "mavlink"):  # a recorder failure never stops a flight
        assert svcs[name]["restart"] in ("always", "unless-stopped", "on-failure")
    for name in ("sim", "fc", "recorder"):
        args = parse(svcs[name]["healthcheck"]["test"][1:])
        assert (args.command, args.node) == ("ping", name)


@pytest.mark.parametrize("env, mode", [({}, "realtime"), ({"TANDEM_MODE": "lockstep"}, "lockstep")])
def test_clock_mode_real_time_by_default_lockstep_by_env(env, mode):
    svcs = services(env)
    assert parse(svcs["sim"]["command"]).mode == mode
    assert parse(svcs["fc"]["command"]).mode == mode


def test_endpoints_and_ports_agree():
    svcs = services()
    router, listen = router_service(svcs)
    (endpoint,) = listen.split(",")
    assert endpoint.startswith("tcp/0.0.0.0:")
    published = [p.rsplit(":", 1)[1] for p in svcs[router]["ports"]]
    assert published == [str(port(endpoint))]
    for name, role in NODE_ROLES.items():
        cfg = load_bus_config(
            ROOT / "config", node=role, env=svcs[name]["environment"], verify_keyring=False
        )
        assert cfg.connect == (f"tcp/{router}:{port(endpoint)}",), name
        assert [port(e) for e in cfg.listen] == [0], name  # ephemeral: healthchecks never clash
        assert router in svcs[name]["depends_on"]


def test_mounts_exist_and_match_the_image():
    dockerfile = (ROOT / "Dockerfile").read_text()
    config_dir = re.search(r"TANDEM_CONFIG_DIR=(\S+)", dockerfile).group(1)
    recorder_out = parse(services()["recorder"]["command"]).out
    writable = []
    for name, svc in services().items():
        mounts = [v.split(":") for v in svc.get("volumes", [])]
        if name == "viewer":  # rerun's web viewer reads no config
            assert mounts == []
            continue
        assert ["./config", config_dir, "ro"] in mounts, name
        for host, target, *mode in mounts:
            path = ROOT / host
            assert path.resolve().is_relative_to(ROOT), host
            if mode == ["ro"]:
                assert path.is_dir(), f"{name}: {host} does not exist"
            else:  # output directory, created by compose on up
                assert path.parent.is_dir()
                writable.append((name, host, target))
    assert writable == [("recorder", "./recordings", recorder_out)]


def test_recordings_folder_owner_and_host_paths():
    rec = services()["recorder"]
    assert rec["user"] == "0:0"  # starts as root to own the folder, then drops (recorder.run_as)
    assert rec["environment"]["TANDEM_RECORDER_USER"] == "1000:1000"
    assert (
        services({"TANDEM_UID": "1234", "TANDEM_GID": "99"})["recorder"]["environment"][
            "TANDEM_RECORDER_USER"
        ]
        == "1234:99"
    )
    host = services({"PWD": "/home/u/tandem"})["recorder"]["environment"]
    assert host["TANDEM_RECORDINGS_HOST_DIR"] == "/home/u/tandem/recordings"


def test_build_secret_defaults_to_an_empty_bundle_and_viewer_serves_on_localhost():
    text = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    raw = interpolate(text, {})
    assert raw["secrets"]["pipca"]["file"] == "./docker/empty-ca.pem"
    assert (ROOT / "docker" / "empty-ca.pem").read_bytes() == b""  # pip keeps its own CAs
    proxied = interpolate(text, {"TANDEM_PIP_CA": "/etc/ca.crt"})
    assert proxied["secrets"]["pipca"]["file"] == "/etc/ca.crt"
    for name in raw["services"]:
        if "build" in raw["services"][name]:
            assert raw["services"][name]["build"]["secrets"] == ["pipca"]
    viewer = raw["services"]["viewer"]
    assert viewer["ports"] == ["127.0.0.1:9090:9090", "127.0.0.1:9876:9876"]
    live = parse(raw["services"]["live"]["command"])
    assert live.no_file and live.connect == "rerun+http://viewer:9876/proxy"
