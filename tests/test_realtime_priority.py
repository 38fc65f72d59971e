"""common.realtime: what a real-time node asks of the scheduler and what it says (issue 13).

Each case runs in a child process (the test runner's own scheduling is never changed).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

CHILD = (
    "import os; from common.realtime import request_realtime; "
    "print(request_realtime()); print(os.sched_getscheduler(0) == os.SCHED_FIFO)"
)


def child(env: dict, prefix=()) -> tuple[str, bool]:
    out = subprocess.run(
        [*prefix, sys.executable, "-c", CHILD],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout.splitlines()
    return out[0], out[1] == "True"


def test_disabled_by_env():
    line, fifo = child({"TANDEM_RT_PRIORITY": "0"})
    assert "not requested" in line and not fifo


@pytest.mark.skipif(os.geteuid() != 0, reason="granting SCHED_FIFO needs root here")
def test_granted_where_allowed_and_said():
    line, fifo = child({"TANDEM_RT_PRIORITY": "3"})
    assert line == "real-time priority: SCHED_FIFO 3" and fifo


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="needs util-linux setpriv")
def test_refused_without_the_privilege_and_said():
    # the child loses CAP_SYS_NICE (bounding set): FIFO and a lower nice are both refused
    line, fifo = child(
        {"TANDEM_RT_PRIORITY": "3"}, prefix=("setpriv", "--bounding-set", "-sys_nice")
    )
    assert not fifo
    assert line.startswith("real-time priority: refused (Operation not permitted")
    assert "running at normal priority" in line
