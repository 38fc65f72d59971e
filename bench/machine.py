"""What the benches record about the machine and read off its processes (Linux /proc).

``cpu_model()`` is the CPU as ``lscpu`` names it ("Model name"), for the figures in
docs/BENCHMARKS.md; ``process_cpu_s(pid)`` the user + system CPU seconds of a process (all
threads, or only its main thread), from ``/proc/<pid>/stat``.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")  # /proc stat's time unit, ticks per second


def cpu_model() -> str:
    """The CPU's model name as ``lscpu`` prints it ("?" when it does not say)."""
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    return next(
        (ln.split(":", 1)[1].strip() for ln in lscpu.splitlines() if "Model name" in ln), "?"
    )


def process_cpu_s(pid: int, main_thread: bool = False) -> float:
    """User + system CPU seconds of process ``pid``: all its threads, or its main thread."""
    path = f"/proc/{pid}/task/{pid}/stat" if main_thread else f"/proc/{pid}/stat"
    fields = Path(path).read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime
