"""ground.launcher with real child processes: policies, restarts, a node's own error (issue 13)."""

from __future__ import annotations

import time

from ground import launcher
from tests.sil import make_config_dir


def test_required_restart_and_optional_children(tmp_path):
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")

    def record(name: str) -> list[str]:  # exits 4 (write error); own ports per child
        (tmp_path / name).mkdir()
        cfg = make_config_dir(tmp_path / name)
        return ["record", "--config", str(cfg), "--out", str(blocked)]

    stack = launcher.Stack()  # temporary logs, removed at stop
    try:
        stack.start("recorder", "tandem-gcs", record("r"), policy=launcher.RESTART)
        stack.start("mavlink", "tandem-gcs", record("m"), policy=launcher.OPTIONAL)
        stack.start("fc", "tandem-gcs", record("f"))  # required
        said: list[str] = []
        deadline = time.monotonic() + 120

        def settled() -> bool:  # each child met its fate (slow on a loaded machine)
            restarted = any("restarted" in s for s in said)
            return restarted and bool(stack.dead()) and "mavlink" not in stack.children

        while not settled() and time.monotonic() < deadline:
            said += stack.supervise()
            time.sleep(0.1)
        assert stack.dead() == {"fc": 4}
        assert any(s.startswith("mavlink exited 4: continuing without it") for s in said), said
        assert "mavlink" not in stack.children
        assert any(s.startswith("recorder exited 4") and "restarting in 1 s" in s for s in said)
        assert any(s.startswith("recorder restarted (pid") for s in said), said
        assert "write error" in stack.log_tail("fc") and str(blocked) in stack.log_tail("fc")
        logs = stack.log_dir
    finally:
        codes = stack.stop()
    assert codes["fc"] == 4 and "recorder" in codes
    assert not logs.exists()  # temporary logs go with the stack


def test_a_stop_last_child_is_stopped_once_the_others_have_exited(tmp_path):
    """The viewer a recorder streams to (`up --viewer`) is stopped after the recorder: here
    a "recorder" that takes 0.5 s to finish after SIGTERM, and a "viewer" that exits 1 if its
    SIGTERM comes before that."""
    done = tmp_path / "recorder-done"
    recorder = (
        "import signal, time, pathlib\n"
        "def stop(*_):\n"
        f"    time.sleep(0.5); pathlib.Path({str(done)!r}).write_text('x'); raise SystemExit(0)\n"
        "signal.signal(signal.SIGTERM, stop)\n"
        "time.sleep(60)\n"
    )
    viewer = (
        "import signal, time, pathlib\n"
        f"signal.signal(signal.SIGTERM, lambda *_: exit(0 if pathlib.Path({str(done)!r}).exists() else 1))\n"
        "time.sleep(60)\n"
    )
    python = launcher.sys.executable
    stack = launcher.Stack(tmp_path / "logs")
    stack.start("viewer", python, ["-c", viewer], policy=launcher.OPTIONAL, stop_last=True)
    stack.start("recorder", python, ["-c", recorder], policy=launcher.RESTART)
    time.sleep(1.0)  # both have set their handlers
    assert stack.stop() == {"viewer": 0, "recorder": 0}


def test_terminate_signals_once_without_waiting_and_stop_waits_for_the_exit(tmp_path):
    """`demo` SIGTERMs its nodes while it computes its summary (Stack.terminate), then waits
    in stop(): each node gets one SIGTERM (a second would cut a recorder's drain), the
    stop_last viewer none until the others are gone."""
    count = (
        "import signal, sys, time\n"
        "def stop(*_):\n"
        "    print('SIGTERM', flush=True)\n"
        "    time.sleep(0.3)\n"
        "    raise SystemExit(0)\n"
        "signal.signal(signal.SIGTERM, stop)\n"
        "time.sleep(60)\n"
    )
    python = launcher.sys.executable
    stack = launcher.Stack(tmp_path / "logs")
    stack.start("viewer", python, ["-c", count], policy=launcher.OPTIONAL, stop_last=True)
    stack.start("sim", python, ["-c", count])
    time.sleep(1.0)  # both have set their handlers
    t0 = time.monotonic()
    stack.terminate()
    assert time.monotonic() - t0 < 0.2  # it does not wait for the exit
    time.sleep(0.1)
    assert stack.exited() == {}  # (the sim is in its 0.3 s stop)
    assert stack.stop() == {"viewer": 0, "sim": 0}
    assert stack.log_tail("sim") == "SIGTERM" and stack.log_tail("viewer") == "SIGTERM"


def test_new_lines_gives_each_whole_line_once(tmp_path):
    import sys

    script = (
        "import sys, time\n"
        "sys.stdout.write('one\\ntwo\\nthr'); sys.stdout.flush(); time.sleep(1.0)\n"
        "sys.stdout.write('ee\\n'); sys.stdout.flush(); time.sleep(30)\n"
    )
    stack = launcher.Stack(tmp_path / "logs")
    try:
        stack.start("talker", sys.executable, ["-c", script])
        deadline = time.monotonic() + 30
        first: list[str] = []
        while not first and time.monotonic() < deadline:
            first = stack.new_lines("talker")
            time.sleep(0.05)
        assert first == ["one", "two"]  # "thr" is still being written
        later: list[str] = []
        while not later and time.monotonic() < deadline:
            later = stack.new_lines("talker")
            time.sleep(0.05)
        assert later == ["three"] and stack.new_lines("talker") == []
    finally:
        stack.stop()


def test_a_child_ends_when_its_launcher_is_killed_outright(tmp_path):
    """SIGKILL to a launcher that runs threads (as every node's bus does): its child gets
    SIGTERM (PR_SET_PDEATHSIG, set by setpriv before the child's exec: no Python between
    fork and exec, which can deadlock a threaded parent) and is gone within a second."""
    import os
    import signal
    import subprocess
    import sys

    program = (
        "import pathlib, threading, time\n"
        "from ground import launcher\n"
        "threading.Thread(target=time.sleep, args=(60,), daemon=True).start()\n"
        f"stack = launcher.Stack(pathlib.Path({str(tmp_path)!r}))\n"
        "child = stack.start('sleeper', '/bin/sleep', ['60'])\n"
        "print(child.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", program], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())

        def argv() -> list[bytes]:
            with open(f"/proc/{child}/cmdline", "rb") as f:
                return f.read().split(b"\0")[:2]

        deadline = time.monotonic() + 5.0  # setpriv execs the child as the same process
        while argv() != [b"/bin/sleep", b"60"] and time.monotonic() < deadline:
            time.sleep(0.02)
        assert argv() == [b"/bin/sleep", b"60"]
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()

    def state() -> str | None:  # None: gone; "Z": ended, not yet reaped by init
        try:
            with open(f"/proc/{child}/status") as f:
                return f.read().split("State:")[1].split()[0]
        except FileNotFoundError:
            return None

    deadline = time.monotonic() + 5.0
    while state() not in (None, "Z") and time.monotonic() < deadline:
        time.sleep(0.05)
    ended = state()
    if ended not in (None, "Z"):
        os.kill(child, signal.SIGKILL)
    assert ended in (None, "Z"), f"the child outlived its launcher (state {ended})"
