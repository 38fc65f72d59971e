"""Starts the stack's processes by their console scripts and stops them all, leaving no orphans.

Each child gets PR_SET_PDEATHSIG=SIGTERM (Linux), so it ends even if the launcher is killed
outright (util-linux's ``setpriv`` sets it and execs the child: no Python runs between fork
and exec, which can deadlock a process with threads); ``stop()`` sends SIGTERM, waits, then
SIGKILLs what is left. Every child's output goes to ``<log dir>/<name>.log`` (a temporary
folder, removed at stop, when no log dir is given), so a node that fails can be quoted
(:meth:`Stack.log_tail`). A child is *required*
(its death ends the stack: :meth:`Stack.dead`), *restartable* (restarted with a growing delay,
at most ``MAX_RESTARTS`` times: the recorder, whose failure must never stop a flight) or
*optional* (its death is reported once and forgotten: tandem-mavlink, whose UDP ports may be
taken). :meth:`Stack.supervise` applies those rules and says what it did.
"""

from __future__ import annotations

import functools
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from common.loop_cpu import StackLoopCpu

MAX_RESTARTS = 5
RESTART_DELAY_S = (1.0, 2.0, 4.0, 8.0, 16.0)  # before restart 1, 2, ...
REQUIRED, RESTART, OPTIONAL = "required", "restart", "optional"
LOG_TAIL_BYTES = 16384  # of a child's log read to quote it
STOP_TIMEOUT_S = 10.0  # SIGTERM -> SIGKILL; the recorder drains (stop_drain_s) and merges its file


@functools.cache
def _setpriv() -> str | None:
    return shutil.which("setpriv")


def with_parent_death_signal(argv: list[str]) -> list[str]:
    """``argv`` run so that it gets SIGTERM when this process dies: ``setpriv --pdeathsig``
    (util-linux, on every Debian) sets PR_SET_PDEATHSIG and execs it, as the same process;
    ``argv`` as it is where there is no setpriv. Not ``preexec_fn``: Python code between fork
    and exec can deadlock in a process with threads (a recorder's merge hung in its Popen)."""
    setpriv = _setpriv()
    return [setpriv, "--pdeathsig", "TERM", "--", *argv] if setpriv else list(argv)


def console_script(name: str) -> str:
    """Path of console script ``name``: next to this interpreter first, then on PATH."""
    local = Path(sys.executable).parent / name
    if local.exists():
        return str(local)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"console script {name!r} not found (is tandem installed?)")
    return found


@dataclass
class _Child:
    script: str
    args: list[str]
    policy: str
    proc: subprocess.Popen
    env: dict[str, str] | None = None
    restarts: int = 0
    restart_at: float | None = None  # monotonic time of the pending restart
    stop_last: bool = False  # stopped once the others have exited (one they stream to)
    terminated: bool = False  # sent its SIGTERM (Stack.terminate or stop)


class Stack:
    """A set of child processes (context manager: ``stop()`` on exit)."""

    def __init__(self, log_dir: Path | None = None):
        self._temp_logs = log_dir is None
        self.log_dir = Path(tempfile.mkdtemp(prefix="tandem-logs-")) if log_dir is None else log_dir
        self.children: dict[str, _Child] = {}
        self._logs: list[IO[bytes]] = []
        self._read_to: dict[str, int] = {}  # name -> bytes of its log :meth:`new_lines` has read
        self._loop_cpu = StackLoopCpu()  # its loop nodes' TANDEM_LOOP_CPU

    @property
    def procs(self) -> dict[str, subprocess.Popen]:
        return {n: c.proc for n, c in self.children.items()}

    def _spawn(
        self, name: str, script: str, args: list[str], env: dict[str, str] | None = None
    ) -> subprocess.Popen:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        out = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 (closed in stop)
        self._logs.append(out)
        program = script if os.path.isabs(script) else console_script(script)
        return subprocess.Popen(
            with_parent_death_signal([program, *args]),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=None if env is None else {**os.environ, **env},
        )

    def start(
        self,
        name: str,
        script: str,
        args: list[str],
        policy: str = REQUIRED,
        env: dict[str, str] | None = None,
        stop_last: bool = False,
        loop: bool = False,
    ):
        """Start ``script args`` as child ``name`` under ``policy`` (required/restart/optional);
        ``script``: a console script's name, or an executable's absolute path; ``env``:
        variables added to this process's environment; ``stop_last``: :meth:`stop` stops it
        after the others (a viewer the recorder streams to: stopped first, it leaves the
        recorder's last flush hanging until the SIGKILL); ``loop``: a node of the lockstep
        loop (the simulator, the fc), given this stack's loop CPU (common.loop_cpu)."""
        if not loop:
            return self._start(name, script, args, policy, env, stop_last)
        with self._loop_cpu.environment(env or {}) as loop_env:
            return self._start(name, script, args, policy, loop_env, stop_last)

    def _start(self, name, script, args, policy, env, stop_last) -> subprocess.Popen:
        proc = self._spawn(name, script, args, env)
        self.children[name] = _Child(script, list(args), policy, proc, env=env, stop_last=stop_last)
        return proc

    def dead(self) -> dict[str, int]:
        """Required children that have exited, with their exit codes."""
        return {
            n: c.proc.returncode
            for n, c in self.children.items()
            if c.policy == REQUIRED and c.proc.poll() is not None
        }

    def exited(self) -> dict[str, int]:
        """Every child that has exited (any policy), with its exit code."""
        return {n: c.proc.returncode for n, c in self.children.items() if c.proc.poll() is not None}

    def supervise(self) -> list[str]:
        """Restart exited restartable children (growing delay), forget exited optional ones;
        one line per thing done or decided."""
        said = []
        now = time.monotonic()
        for name, c in list(self.children.items()):
            if c.policy == REQUIRED or c.proc.poll() is None:
                continue
            code = c.proc.returncode
            if c.policy == OPTIONAL:
                said.append(
                    f"{name} exited {code}: continuing without it ({self.log_tail(name, 1)})"
                )
                del self.children[name]
            elif c.restarts >= MAX_RESTARTS:
                said.append(f"{name} exited {code} after {c.restarts} restarts: not restarted")
                del self.children[name]
            elif c.restart_at is None:
                c.restart_at = now + RESTART_DELAY_S[min(c.restarts, len(RESTART_DELAY_S) - 1)]
                said.append(
                    f"{name} exited {code} ({self.log_tail(name, 1)}): restarting in "
                    f"{c.restart_at - now:.0f} s"
                )
            elif now >= c.restart_at:
                c.restarts += 1
                c.restart_at = None
                c.proc, c.terminated = self._spawn(name, c.script, c.args, c.env), False
                said.append(f"{name} restarted (pid {c.proc.pid}, restart {c.restarts})")
        return said

    def log_tail(self, name: str, lines: int = 8) -> str:
        """The last ``lines`` non-empty lines a child wrote (its own error, if it failed),
        whole lines only."""
        kept = [ln for ln in self._log_lines(name) if ln.strip()]
        return "\n".join(kept[-lines:])

    def new_lines(self, name: str, most_bytes: int = LOG_TAIL_BYTES) -> list[str]:
        """The whole lines child ``name`` wrote since the last call (at most ``most_bytes``
        of them: a flood is skipped over, not read)."""
        path = self.log_dir / f"{name}.log"
        try:
            with path.open("rb") as fh:
                size = fh.seek(0, os.SEEK_END)
                start = max(self._read_to.get(name, 0), size - most_bytes)
                if start >= size:
                    return []
                fh.seek(start)
                raw = fh.read(size - start)
        except OSError:
            return []
        complete = raw.rfind(b"\n") + 1  # a line still being written waits for the next call
        self._read_to[name] = start + complete
        return raw[:complete].decode("utf-8", "replace").splitlines()

    def log_error(self, name: str, lines: int = 8) -> str:
        """What a child that failed said, quoted cleanly: the exception of its last Python
        traceback (``Type: message``, with the file and line it was raised at) when it ended in
        one, else its last ``lines`` lines; ``(no output)`` when it wrote nothing."""
        return error_quote(self._log_lines(name), lines) or "(no output)"

    def _log_lines(self, name: str) -> list[str]:
        path = self.log_dir / f"{name}.log"
        try:
            with path.open("rb") as fh:
                size = fh.seek(0, os.SEEK_END)
                fh.seek(max(0, size - LOG_TAIL_BYTES))
                raw = fh.read()
        except OSError:
            return []
        lines = raw.decode("utf-8", "replace").splitlines()
        return lines[1:] if size > LOG_TAIL_BYTES else lines  # the first one is cut

    def terminate(self) -> None:
        """SIGTERM every running child but the ``stop_last`` ones, without waiting: the first
        step of :meth:`stop`, begun early (``demo``: while it computes its summary)."""
        for c in self.children.values():
            if not c.stop_last and not c.terminated and c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
                c.terminated = True

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> dict[str, int]:
        """SIGTERM every child (once: not again after :meth:`terminate`), wait up to
        ``timeout_s``, SIGKILL the rest; then the same for the ``stop_last`` children; exit
        codes (in start order)."""
        codes = {}
        for last in (False, True):
            group = {n: c for n, c in self.children.items() if c.stop_last == last}
            for c in group.values():
                if c.proc.poll() is None and not c.terminated:
                    c.proc.send_signal(signal.SIGTERM)
                    c.terminated = True
            deadline = time.monotonic() + timeout_s
            for name, c in group.items():
                try:
                    codes[name] = c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    c.proc.kill()
                    codes[name] = c.proc.wait()
        codes = {n: codes[n] for n in self.children}
        for fh in self._logs:
            fh.close()
        self._logs = []
        if self._temp_logs:
            shutil.rmtree(self.log_dir, ignore_errors=True)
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


TRACEBACK_HEAD = "Traceback (most recent call last):"


def error_quote(lines: list[str], keep: int = 8) -> str:
    """The error in a process's last output ``lines``: after a Python traceback, its last
    frame (``at FILE, line N, in F``) and the exception line(s) that follow the frames, so
    a quote never starts inside a frame (at a ``^^^^`` marker line); else the last ``keep``
    non-empty lines."""
    starts = [i for i, ln in enumerate(lines) if ln.startswith(TRACEBACK_HEAD)]
    if starts:
        tb = lines[starts[-1] + 1 :]
        frames = [i for i, ln in enumerate(tb) if ln.startswith("  File ")]
        after = frames[-1] + 1 if frames else 0
        while after < len(tb) and tb[after].startswith((" ", "\t")):
            after += 1  # the frame's source line and its ^^^ markers
        exception = [ln for ln in tb[after:] if ln.strip()]
        if exception:
            where = tb[frames[-1]].strip().removeprefix("File ") if frames else ""
            text = "\n".join(exception[:keep])
            return f"{text}\n  (raised at {where})" if where else text
    kept = [ln for ln in lines if ln.strip()]
    return "\n".join(kept[-keep:])
