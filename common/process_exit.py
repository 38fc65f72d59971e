"""A node process's exit without the interpreter's module teardown (issue 27).

Once a node's run is over (its bus closed, its files written and closed), Python's own exit
first runs the ``atexit`` handlers (logging's flush, rerun's shutdown: ~1 ms) and then
finalizes every module, which with numba and llvmlite loaded takes 0.4-0.7 s idle and over
1 s at load 12 (measured: tandem-sim exited 1.5 s after its SIGTERM, 0.5 s with
:func:`exit_now`); ``tandem-gcs demo`` and every stack stop wait for it. :func:`exit_now`
runs the handlers, flushes the standard streams and ends the process there.
:func:`dump_stacks_on_abort` makes a node that hangs tell where: a supervisor's SIGABRT (or
a crash) writes every thread's Python stack to stderr, the node's log.
"""

from __future__ import annotations

import atexit
import faulthandler
import os
import sys
import threading
from typing import NoReturn


def exit_now(code: int) -> NoReturn:
    """End the process with ``code`` after its ``atexit`` handlers and a flush of stdout and
    stderr, skipping module teardown (a file left open and unflushed would lose its buffer:
    call this only once every file is closed). While a non-daemon thread still runs, the
    ordinary exit (``SystemExit``), which waits for it."""
    if any(
        t.is_alive() and not t.daemon
        for t in threading.enumerate()
        if t is not threading.main_thread()
    ):
        raise SystemExit(code)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed, or its reader gone
            pass
    os._exit(code)


def dump_stacks_on_abort() -> None:
    """On SIGABRT, SIGSEGV, SIGFPE, SIGBUS or SIGILL, write every thread's Python stack to
    stderr before the process dies (a node's stderr is its log). Call it at a node's start,
    not where stderr is a Python stream without a file (an in-process config check)."""
    faulthandler.enable()


STALL_DUMP_S = 2.5  # a node loop silent this long (its 1 Hz heartbeat late by 1.5 s) tells where


def stall_dump(armed: bool = True, after_s: float = STALL_DUMP_S) -> None:
    """A node's stall watchdog, re-armed at each heartbeat: if it is not re-armed within
    ``after_s`` (the loop that sends the heartbeat stopped turning), every thread's Python
    stack goes to stderr, the node's log, once. ``armed=False``: off (a clean stop)."""
    if armed:
        faulthandler.dump_traceback_later(after_s, repeat=False, file=sys.stderr)
    else:
        faulthandler.cancel_dump_traceback_later()
