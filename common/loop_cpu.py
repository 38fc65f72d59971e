"""The lockstep loop's CPU: the simulator and the fc pinned to one core.

In lockstep the two take turns: each exchange (one per actuator period: 20 per 5 Hz tick with
the inner loop, 3,000 in a 30 s flight) wakes the other process. Left to the scheduler on two
cores they run on different CPUs, so every wake-up crosses cores (an inter-processor interrupt;
in a VM an exit to the hypervisor), and both processes spent ~30 % of their busy time in the
put's ``writev`` (py-spy, docs/BENCHMARKS.md "Session 21"). On one core the turn-taking costs
nothing in parallelism: the default stack's 30 s spiral took a median 2.66 s of wall instead
of 3.49 s. With one exchange per tick (the paper's held command) it gains nothing, so a node
pins itself only in lockstep with more than one command per tick.

Whoever starts a stack (:mod:`ground.launcher`, the tests' nodes) chooses the CPU
(:func:`claim_loop_cpu`: of the CPUs this process may use, the one the fewest running loops
hold) and hands it to both nodes in ``TANDEM_LOOP_CPU``; each node checks it at its start
(:func:`loop_cpu_for`) and pins its threads once it is built (:func:`pin_threads`; pinned from
the start, the two nodes' imports and set-up shared one core and the stack came up ~0.5 s
later). Set ``TANDEM_LOOP_CPU`` yourself to choose: a CPU number, or ``none``.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from common.config import ConfigError
from common.timing import TimingConfig

ENV = "TANDEM_LOOP_CPU"
OFF = "none"
PINNABLE = hasattr(os, "sched_setaffinity")  # Linux; elsewhere nothing is pinned


def parse_loop_cpu(value: str) -> int | None:
    """``TANDEM_LOOP_CPU``'s value: a CPU this process may use, or None (``none``, empty, or
    no CPU affinity on this system); ConfigError naming the variable otherwise."""
    text = value.strip()
    if text in ("", OFF) or not PINNABLE:
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if not text.isdigit() or int(text) not in allowed:
        raise ConfigError(f"{ENV}={value!r}: must be one of the CPUs {allowed} or {OFF!r}")
    return int(text)


def loop_cpu_for(timing: TimingConfig, environ: dict[str, str] | None = None) -> int | None:
    """The CPU a node of ``timing`` pins itself to: ``TANDEM_LOOP_CPU`` in lockstep with more
    than one command per tick, else None; ConfigError for a bad value (at the node's start)."""
    cpu = parse_loop_cpu((os.environ if environ is None else environ).get(ENV, ""))
    if timing.mode != "lockstep" or timing.actuator_steps < 2:
        return None
    return cpu


def pin_threads(cpu: int | None) -> None:
    """Pin every thread of this process to ``cpu`` (None: leave them); threads started later
    inherit it. A node calls it once built: its imports and model set-up run on every CPU."""
    if cpu is None:
        return
    for task in Path("/proc/self/task").iterdir():
        with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
            os.sched_setaffinity(int(task.name), {cpu})


def loops_per_cpu(proc: Path = Path("/proc")) -> Counter[int]:
    """Running processes of this user that were given ``TANDEM_LOOP_CPU=<n>``, per CPU n."""
    held: Counter[int] = Counter()
    prefix = f"{ENV}=".encode()
    for pid_dir in proc.glob("[0-9]*"):
        try:
            entries = (pid_dir / "environ").read_bytes().split(b"\0")
        except OSError:  # gone, or another user's
            continue
        for entry in entries:
            if entry.startswith(prefix) and entry[len(prefix) :].isdigit():
                held[int(entry[len(prefix) :])] += 1
    return held


def choose_loop_cpu() -> str:
    """The value to give a new stack's nodes: the caller's own ``TANDEM_LOOP_CPU`` when set;
    ``none`` with one CPU; else the allowed CPU the fewest running loops hold (ties: the
    highest, away from CPU 0's interrupts)."""
    if ENV in os.environ:
        return os.environ[ENV]
    if not PINNABLE:
        return OFF
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < 2:
        return OFF
    held = loops_per_cpu()
    return str(min(allowed, key=lambda cpu: (held[cpu], -cpu)))


@contextlib.contextmanager
def claim_loop_cpu() -> Iterator[str]:
    """:func:`choose_loop_cpu`'s value, under a lock held until the block ends: start the
    stack's simulator inside it, so that its environment shows the claim to the next chooser
    (two campaign workers starting their stacks at once get different CPUs)."""
    lock = Path(tempfile.gettempdir()) / f"tandem-loop-cpu-{os.getuid()}.lock"
    with open(lock, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield choose_loop_cpu()
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


class StackLoopCpu:
    """One stack's loop CPU: claimed when its first loop node starts, the same for the rest."""

    def __init__(self) -> None:
        self.value: str | None = None  # TANDEM_LOOP_CPU, once claimed

    @contextlib.contextmanager
    def environment(self, env: dict[str, str]) -> Iterator[dict[str, str]]:
        """``env`` with this stack's ``TANDEM_LOOP_CPU``: start the node inside the block (the
        first one under :func:`claim_loop_cpu`'s lock)."""
        if self.value is not None:
            yield {**env, ENV: self.value}
            return
        with claim_loop_cpu() as cpu:
            self.value = cpu
            yield {**env, ENV: cpu}
