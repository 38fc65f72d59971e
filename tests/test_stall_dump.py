"""A node's stall watchdog (common.process_exit.stall_dump), in a real child process: a loop
that stops re-arming it writes every thread's stack to stderr once; one that keeps re-arming
it, or disarms it at its stop, writes nothing."""

from __future__ import annotations

import subprocess
import sys

CHILD = """
import time
from common.process_exit import stall_dump
{body}
"""


def run_child(body: str) -> str:
    code = CHILD.format(body=body)
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=30, check=True
    )
    return done.stderr


def test_a_loop_that_stops_turning_writes_where_it_is():
    err = run_child(
        "stall_dump(after_s=0.3)\n"
        "def stuck_in_the_loop():\n"
        "    time.sleep(1.0)\n"
        "stuck_in_the_loop()\n"
    )
    assert "stuck_in_the_loop" in err and "most recent call first" in err
    assert err.count("stuck_in_the_loop") == 1  # once, not every 0.3 s


def test_a_loop_that_turns_or_stops_cleanly_writes_nothing():
    err = run_child(
        "for _ in range(10):\n"
        "    stall_dump(after_s=0.3)  # re-armed every 0.1 s\n"
        "    time.sleep(0.1)\n"
        "stall_dump(armed=False)\n"
        "time.sleep(0.6)\n"
    )
    assert err == ""
