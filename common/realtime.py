"""Ask the OS for real-time scheduling in real-time mode, and say what was granted.

A real-time node (tandem-sim's physics loop, tandem-fc's 5 Hz tick) sleeps most of the time
and must wake on time when the machine is busy: SCHED_FIFO (Linux, needs CAP_SYS_NICE or an
rtprio limit) puts it ahead of every normal process; where that is refused, a lower nice value
(-10, needs the same privilege) still helps; where both are refused the node runs as it is and
says so. Never in lockstep (an as-fast-as-possible FIFO loop would starve the machine).
``TANDEM_RT_PRIORITY``: the FIFO priority (1-99, default 10); 0 disables the request.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

ENV = "TANDEM_RT_PRIORITY"
DEFAULT_PRIORITY = 10
NICE_FALLBACK = -10


def request_realtime(env: Mapping[str, str] | None = None) -> str:
    """Try SCHED_FIFO, else a lower nice value, for the calling process; what happened (a line
    for the node's log)."""
    env = os.environ if env is None else env
    try:
        priority = int(env.get(ENV, DEFAULT_PRIORITY))
    except ValueError:
        return f"real-time priority: {ENV}={env.get(ENV)!r} is not an integer: not requested"
    if priority <= 0:
        return f"real-time priority: not requested ({ENV}=0)"
    priority = min(priority, 99)
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            return f"real-time priority: SCHED_FIFO {priority}"
        except OSError as exc:
            fifo_error = exc.strerror or str(exc)
    else:
        fifo_error = "not supported on this system"
    try:
        current = os.nice(0)
        if current > NICE_FALLBACK:
            os.nice(NICE_FALLBACK - current)
        return f"real-time priority: SCHED_FIFO refused ({fifo_error}); nice {os.nice(0)} instead"
    except OSError as exc:
        return (
            f"real-time priority: refused ({fifo_error}; nice: {exc.strerror}): running at normal "
            "priority (grant CAP_SYS_NICE or an rtprio limit to get it)"
        )
