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
from messages import keys
from messages.config import ensure_local_keyring, load_bus_config
from messages.keyring import ROUTER, key_path, tls_files
from messages.router import build_parser as router_parser
from recorder.__main__ import build_parser as recorder_parser
from sim.__main__ import build_parser as sim_parser
from tests.sil import BIN

ROOT = Path(__file__).resolve().parent.parent
PARSERS = {
    "tandem-gcs": gcs_parser,
    "tandem-fc": fc_parser,
    "tandem-sim": sim_parser,
    "tandem-router": router_parser,
    "tandem-recorder": recorder_parser,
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
DEPENDENCY_SCRIPTS = {"rerun", "dask"}  # console scripts of dependencies (rerun-sdk, dask)
CAMPAIGN = ("dask-scheduler", "dask-worker", "campaign")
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
    if argv[0] in DEPENDENCY_SCRIPTS:  # installed with the package's dependencies
        assert (BIN / argv[0]).is_file(), f"{argv[0]}: no such console script in {BIN}"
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
    assert set(svcs) == {
        "keys", "router", "sim", "fc", "recorder", "mavlink", "viewer", "live", "gcs",
        "dask-scheduler", "dask-worker", "campaign",
    }  # fmt: skip
    assert svcs["gcs"]["profiles"] == svcs["keys"]["profiles"] == ["tools"]
    assert svcs["viewer"]["profiles"] == svcs["live"]["profiles"] == ["viewer"]
    for name in CAMPAIGN:
        assert svcs[name]["profiles"] == ["campaign"]
    optional = ("keys", "gcs", "viewer", "live", *CAMPAIGN)
    assert all("profiles" not in s for n, s in svcs.items() if n not in optional)
    for name in ("sim", "fc", "recorder", "mavlink"):  # a recorder failure never stops a flight
        assert svcs[name]["restart"] in ("always", "unless-stopped", "on-failure")
    for name in ("sim", "fc", "recorder"):
        args = parse(svcs[name]["healthcheck"]["test"][1:])
        assert (args.command, args.node, args.as_identity) == ("ping", name, name)
        # the ping gives up before the engine's healthcheck timeout kills it
        assert args.timeout < int(svcs[name]["healthcheck"]["timeout"].rstrip("s"))


@pytest.mark.parametrize("env, mode", [({}, "realtime"), ({"TANDEM_MODE": "lockstep"}, "lockstep")])
def test_clock_mode_real_time_by_default_lockstep_by_env(env, mode):
    svcs = services(env)
    assert parse(svcs["sim"]["command"]).mode == mode
    assert parse(svcs["fc"]["command"]).mode == mode


def test_endpoints_and_ports_agree():
    """A full mesh by service name: each node listens on its own fixed port and connects to
    the router and every other node; one-off sessions listen nowhere and connect to all; a
    healthcheck pings its own node over loopback."""
    svcs = services()
    router, listen = router_service(svcs)
    (endpoint,) = listen.split(",")
    assert endpoint.startswith("tcp/0.0.0.0:")
    published = [p.rsplit(":", 1)[1] for p in svcs[router]["ports"]]
    assert published == [str(port(endpoint))]
    resolved = {
        name: load_bus_config(
            ROOT / "config", node=role, env=svcs[name]["environment"], verify_keyring=False
        )
        for name, role in NODE_ROLES.items()
    }
    listening = {name: cfg.listen for name, cfg in resolved.items() if cfg.listen}
    assert set(listening) == {"sim", "fc", "recorder", "mavlink"}
    own_port = {}
    for name, endpoints in listening.items():
        (own,) = endpoints
        assert own.startswith("tcp/0.0.0.0:") and port(own) != 0, name
        own_port[name] = port(own)
    assert len(set(own_port.values()) | {port(endpoint)}) == len(own_port) + 1  # no clash
    for name, cfg in resolved.items():
        peers = {f"tcp/{n}:{p}" for n, p in own_port.items() if n != name}
        assert set(cfg.connect) == peers | {f"tcp/{router}:{port(endpoint)}"}, name
        assert len(cfg.connect) == len(set(cfg.connect)), name
        assert router in svcs[name]["depends_on"]
    for name in ("sim", "fc", "recorder"):
        args = parse(svcs[name]["healthcheck"]["test"][1:])
        assert args.connect == f"tcp/127.0.0.1:{own_port[name]}", name


def test_mounts_exist_and_match_the_image():
    dockerfile = (ROOT / "Dockerfile").read_text()
    config_dir = re.search(r"TANDEM_CONFIG_DIR=(\S+)", dockerfile).group(1)
    recorder_out = parse(services()["recorder"]["command"]).out
    state = services()["sim"]["environment"]["TANDEM_SECURITY_STATE"]
    writable = []
    for name, svc in services().items():
        mounts = [v.split(":") for v in svc.get("volumes", [])]
        if name in ("viewer", "dask-scheduler"):  # they read no config
            assert mounts == []
            continue
        assert ["./config", config_dir, "ro"] in mounts, name
        for host, target, *mode in mounts:
            path = ROOT / host
            assert path.resolve().is_relative_to(ROOT), host
            if mode == ["ro"]:
                assert path.is_dir(), f"{name}: {host} does not exist"
            else:  # an output directory: made by compose on up, or by the keys service
                writable.append((name, host, target))
    nodes = ("router", "recorder", "keys", *CAMPAIGN)  # ./keys/state: replay windows
    assert sorted(writable) == sorted(
        [("recorder", "./recordings", recorder_out), ("keys", "./keys", "/keys")]
        + [(n, "./keys/state", state) for n in services() if n not in ("viewer", *nodes)]
        + [("recorder", "./keys/state", state)]
        + [(n, "./campaign_store", "/data/store") for n in ("dask-worker", "campaign")]
    )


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


SERVICE_IDENTITY = {
    "router": ROUTER,
    "sim": keys.SIMULATOR,
    "fc": keys.FLIGHT_CONTROLLER,
    "recorder": keys.RECORDER,
    "live": keys.RECORDER,
    "gcs": keys.GROUND_STATION,
    "mavlink": keys.MAVLINK_BRIDGE,
}


def test_security_is_on_and_each_service_gets_the_ring_as_secrets(tmp_path):
    """The `keys` service's ring (made here by the same `keys create` in a scratch ./keys) holds
    every secret file compose names; each node gets every signing key and the CA certificate
    but only its own TLS certificate and key; ca.key reaches no container; nobody turns
    security off; each node's bus config, resolved from its environment, finds the ring."""
    raw = interpolate(yaml.safe_load((ROOT / "docker-compose.yml").read_text()), {})
    svcs, declared = raw["services"], raw["secrets"]
    keyring_svc = svcs["keys"]
    assert parse(keyring_svc["command"]).owner == (1000, 1000)
    ring = tmp_path / "keys"
    env = {**keyring_svc["environment"], "TANDEM_KEYRING": str(ring)}
    env["TANDEM_SECURITY_STATE"] = str(ring / "state")
    ensure_local_keyring(ROOT / "config", env=env)
    for name, secret in declared.items():
        if name != "pipca":
            assert secret["file"].startswith("./keys/"), name
            assert (tmp_path / secret["file"]).is_file(), f"keys create makes no {secret['file']}"
            assert not secret["file"].endswith("ca.key")
    signing = {f"keys/{key_path(ring, n).name}" for n in SERVICE_IDENTITY.values() if n != ROUTER}
    assert len(signing) == 5 and all((tmp_path / s).is_file() for s in signing)
    for name, identity in SERVICE_IDENTITY.items():
        svc = svcs[name]
        env = svc["environment"]
        assert "TANDEM_BUS_SECURITY" not in env, name
        targets = {s["target"]: declared[s["source"]]["file"] for s in svc["secrets"]}
        for target, file in targets.items():
            assert file == f"./{target}", (name, target, file)  # the ring's own file names
        ca, crt, key = (f"keys/{p.name}" for p in tls_files(ring, identity))
        own_tls = {ca, crt, key}
        expected = own_tls if name == "router" else signing | own_tls
        assert set(targets) == expected, name
        assert env["TANDEM_KEYRING"] == "/run/secrets/keys", name
        role = NODE_ROLES.get(name)
        cfg = load_bus_config(ROOT / "config", node=role, env=env, verify_keyring=False)
        assert cfg.security.enabled and cfg.security.zenoh_tls, name
        assert cfg.keyring_path == Path("/run/secrets/keys"), name
        assert cfg.state_path == Path(env["TANDEM_SECURITY_STATE"]), name
        assert svc["user"] == "1000:1000" or name == "recorder", name


def test_campaign_profile_is_a_scheduler_its_workers_and_a_client_of_the_same_image():
    svcs = services()
    image = svcs["sim"]["image"]
    assert all(svcs[n]["image"] == image for n in CAMPAIGN)
    scheduler = svcs["dask-scheduler"]["command"]
    assert scheduler[:2] == ["dask", "scheduler"] and "8786" in scheduler
    worker = svcs["dask-worker"]
    assert worker["command"][:3] == ["dask", "worker", "tcp://dask-scheduler:8786"]
    assert worker["command"][worker["command"].index("--nthreads") + 1] == "1"  # one case each
    assert worker["deploy"]["replicas"] == "2"
    assert services({"TANDEM_DASK_WORKERS": "6"})["dask-worker"]["deploy"]["replicas"] == "6"
    # the README's campaign run parses, and its --store is the workers' shared mount
    client = parse([
        "tandem-gcs", "campaign", "/data/campaigns/smoke.toml",
        "--scheduler", "tcp://dask-scheduler:8786", "--store", "/data/store",
        "--out", "/data/store/smoke",
    ])  # fmt: skip
    assert client.scheduler == "tcp://dask-scheduler:8786" and client.store == "/data/store"
    assert (ROOT / "campaigns" / "smoke.toml").is_file()
    for name in ("dask-worker", "campaign"):  # no compose bus: each case makes its own stack
        assert "TANDEM_BUS_CONNECT" not in (svcs[name].get("environment") or {}), name


def test_only_the_two_loops_may_raise_their_priority_and_they_weigh_more():
    """sim and fc (the real-time loops) get CAP_SYS_NICE (common/realtime.py's nice -10) and 4x
    the CPU weight of the other containers; no other service gets a capability."""
    svcs = services()
    for name, svc in svcs.items():
        if name in ("sim", "fc"):
            assert svc["cap_add"] == ["SYS_NICE"], name
            assert int(svc["cpu_shares"]) == 4096, name
        else:
            assert "cap_add" not in svc and "cpu_shares" not in svc, name
