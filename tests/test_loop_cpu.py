"""The lockstep loop's CPU (common.loop_cpu): the value's checks, who pins, and the choice of
a CPU no other loop holds. The stacks `up` starts are checked in tests/test_operations_up.py."""

from __future__ import annotations

import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from common.config import ConfigError
from common.loop_cpu import ENV, StackLoopCpu, choose_loop_cpu, loops_per_cpu, parse_loop_cpu
from tests.sil import make_config_dir

BIN = Path(sys.executable).parent
CPUS = sorted(os.sched_getaffinity(0))


def test_the_value_is_an_allowed_cpu_or_none():
    assert parse_loop_cpu("none") is None and parse_loop_cpu("") is None
    assert parse_loop_cpu(f" {CPUS[-1]} ") == CPUS[-1]
    for bad in ("banana", "-1", "1.5", str(max(CPUS) + 1)):
        with pytest.raises(ConfigError, match=ENV):
            parse_loop_cpu(bad)


PINNED = """
import dataclasses, os, sys
from common.loop_cpu import loop_cpu_for, pin_threads
from common.timing import load_timing
timing = load_timing(None, sys.argv[1] or None)
if sys.argv[2] == "realtime":
    timing = dataclasses.replace(timing, mode="realtime")
cpu = loop_cpu_for(timing)
pin_threads(cpu)
print(cpu, sorted(os.sched_getaffinity(0)))
"""


@pytest.mark.parametrize(
    "preset, mode, pinned",
    [("", "lockstep", True), ("", "realtime", False), ("paper", "lockstep", False)],
    ids=["lockstep inner loop", "real time", "paper preset (one command per tick)"],
)
def test_a_node_pins_itself_only_in_lockstep_with_the_inner_loop(preset, mode, pinned):
    cpu = CPUS[-1]
    env = {**os.environ, ENV: str(cpu)}
    out = subprocess.run(
        [sys.executable, "-c", PINNED, preset, mode], env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split(" ", 1) == (
        [str(cpu), f"[{cpu}]\n"] if pinned else ["None", f"{CPUS}\n"]
    )


def test_the_loops_are_counted_from_their_processes_environments(tmp_path):
    for pid, environ in (
        ("101", b"A=1\0TANDEM_LOOP_CPU=1\0"),
        ("102", b"TANDEM_LOOP_CPU=1\0B=2\0"),
        ("103", b"TANDEM_LOOP_CPU=none\0"),
        ("104", b"TANDEM_LOOP_CPU=0\0"),
        ("self", b"TANDEM_LOOP_CPU=0\0"),  # not a pid
    ):
        (tmp_path / pid).mkdir()
        (tmp_path / pid / "environ").write_bytes(environ)
    (tmp_path / "105").mkdir()  # gone meanwhile: no environ
    assert loops_per_cpu(tmp_path) == Counter({1: 2, 0: 1})


def test_a_new_stack_gets_a_cpu_no_running_loop_holds(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    if len(CPUS) < 2:
        assert choose_loop_cpu() == "none"
        return
    # the highest CPU (the choice among equals) held by more loops than any stack has
    crowded = str(CPUS[-1])
    holders = [
        subprocess.Popen(["sleep", "30"], env={**os.environ, ENV: crowded}) for _ in range(8)
    ]
    try:
        chosen = choose_loop_cpu()
        assert chosen != crowded and int(chosen) in CPUS, (chosen, loops_per_cpu())
    finally:
        for holder in holders:
            holder.kill()
            holder.wait()
    monkeypatch.setenv(ENV, "none")
    assert choose_loop_cpu() == "none"  # the caller's own choice wins


@pytest.mark.parametrize("node", [["tandem-sim", "--check-config"], ["tandem-fc", "run"]])
def test_a_bad_value_stops_a_node_with_exit_2_naming_it(node, tmp_path):
    config = make_config_dir(tmp_path)  # with its key ring: nothing else to refuse
    env = {**os.environ, ENV: "banana"}
    out = subprocess.run(
        [str(BIN / node[0]), *node[1:], "--config", str(config)],
        env=env, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert ENV in out.stderr and "Traceback" not in out.stderr


def test_a_stacks_loop_nodes_get_the_cpu_its_first_one_claimed(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    stack = StackLoopCpu()
    with stack.environment({"A": "1"}) as sim_env:
        assert sim_env["A"] == "1" and sim_env[ENV] == choose_loop_cpu()
    with stack.environment({}) as fc_env:
        assert fc_env == {ENV: sim_env[ENV]}
