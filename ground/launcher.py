"""Starts the stack's processes by their console scripts and stops them all, leaving no orphans.

Each child gets PR_SET_PDEATHSIG=SIGTERM (Linux), so it ends even if the launcher is killed
outright; ``stop()`` sends SIGTERM, waits, then SIGKILLs what is left.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def console_script(name: str) -> str:
    """Path of console script ``name``: next to this interpreter first, then on PATH."""
    local = Path(sys.executable).parent / name
    if local.exists():
        return str(local)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"console script {name!r} not found (is tandem installed?)")
    return found


class Stack:
    """A set of child processes (context manager: ``stop()`` on exit)."""

    def __init__(self, log_dir: Path | None = None):
        self.procs: dict[str, subprocess.Popen] = {}
        self.log_dir = log_dir
        self._logs = []

    def start(self, name: str, script: str, args: list[str]) -> subprocess.Popen:
        out = subprocess.DEVNULL
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 (closed in stop)
            self._logs.append(out)
        proc = subprocess.Popen(
            [console_script(script), *args],
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            preexec_fn=_die_with_parent,
        )
        self.procs[name] = proc
        return proc

    def dead(self) -> dict[str, int]:
        """Children that have exited, with their exit codes."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def stop(self, timeout_s: float = 5.0) -> dict[str, int]:
        """SIGTERM every child, wait up to ``timeout_s``, SIGKILL the rest; exit codes."""
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        codes = {}
        for name, proc in self.procs.items():
            try:
                codes[name] = proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[name] = proc.wait()
        for fh in self._logs:
            fh.close()
        return codes

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def node_args(config_dir: str | None, mode: str | None, speed: float | None) -> list[str]:
    """Arguments every node takes: ``--config DIR``, ``--mode``, ``--speed``."""
    args = []
    if config_dir:
        args += ["--config", os.fspath(config_dir)]
    if mode:
        args += ["--mode", mode]
    if speed is not None:
        args += ["--speed", str(speed)]
    return args
