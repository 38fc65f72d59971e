"""Four node processes started in reverse order form a mesh from the default scheme (no router).

Run as a script, this file is one node (``python test_bus_mesh.py <config_dir> <role>``).
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from common.config import default_config_dir
from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import NODE_ROLES, ensure_local_keyring, free_local_endpoint, load_bus_config
from messages.dialect import mavlink

IDENTITY = {
    "simulator": keys.SIMULATOR,
    "flight": keys.FLIGHT_CONTROLLER,
    "ground": keys.GROUND_STATION,
    "recorder": keys.RECORDER,
}
TIMEOUT_S = 60.0


def node(config_dir: str, role: str) -> None:
    """Heartbeat until every other node is heard, keep beating 1 s more, then exit."""
    me = IDENTITY[role]
    others = {v for r, v in IDENTITY.items() if r != role}
    with Bus(load_bus_config(config_dir, node=role, env={}), Codec(*me)) as bus:
        heard: set[tuple[int, int]] = set()
        bus.subscribe(
            ["HEARTBEAT"], lambda m, k: heard.add((m.get_srcSystem(), m.get_srcComponent()))
        )
        deadline = time.monotonic() + TIMEOUT_S
        all_heard_at = None
        while time.monotonic() < deadline:
            bus.publish(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
            if all_heard_at is None and others <= heard:
                all_heard_at = time.monotonic()
            if all_heard_at is not None and time.monotonic() - all_heard_at > 1.0:
                print(f"{role} heard {len(heard & others)}", flush=True)
                return
            time.sleep(0.1)
    sys.exit(f"{role} heard only {sorted(heard)}")


@pytest.mark.slow
def test_four_nodes_started_in_reverse_order_all_hear_each_other(tmp_path):
    src = (default_config_dir() / "bus.toml").read_text()
    for role in NODE_ROLES:  # the default scheme, on ports free on this machine now
        old = getattr(load_bus_config(env={}, verify_keyring=False).nodes, role)
        src = src.replace(f'{role} = "{old}"', f'{role} = "{free_local_endpoint()}"')
    (tmp_path / "bus.toml").write_text(src)
    ensure_local_keyring(tmp_path, env={})  # with security on, the nodes sign and use TLS
    procs = []
    try:
        for role in reversed(NODE_ROLES):
            cmd = [sys.executable, __file__, str(tmp_path), role]
            procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True))
            time.sleep(0.3)
        outs = [p.communicate(timeout=TIMEOUT_S + 10)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert [p.returncode for p in procs] == [0] * 4, outs
    assert sorted(o.split()[0] for o in outs) == sorted(NODE_ROLES)
    assert all(o.split()[-1] == "3" for o in outs)


if __name__ == "__main__":
    node(sys.argv[1], sys.argv[2])
