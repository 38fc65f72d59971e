"""Waiting for a started stack: one rule for ``up``, ``compare`` and the campaign runner.

A node counts as up when its heartbeat is heard (``alive(node)``, from the caller's bus
session) while the stack's own process for it still runs: a node that exits first ends the
wait with its own error (:class:`NodeExited`), a node still silent at the deadline with
:class:`NodeSilent`. Each caller words these for its users (``up``: exit 2 or 3; a campaign
row: its error; ``compare``: a failed pair).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from ground.launcher import Stack

STACK_NODES = ("sim", "fc", "recorder")
"""The nodes a stack cannot fly without, by their launcher names."""


class NodeExited(Exception):
    """A child of the stack exited during start-up: ``name``, exit ``code`` and ``error`` (its
    own last error, :meth:`ground.launcher.Stack.log_error`)."""

    def __init__(self, name: str, code: int, error: str) -> None:
        super().__init__(f"tandem-{name} exited {code} during start-up: {error}")
        self.name, self.code, self.error = name, code, error


class NodeSilent(Exception):
    """Node ``name`` was not heard within ``timeout_s``; ``log`` is the end of its log."""

    def __init__(self, name: str, timeout_s: float, log: str) -> None:
        super().__init__(f"tandem-{name} not heard within {timeout_s:g} s")
        self.name, self.timeout_s, self.log = name, timeout_s, log


def wait_heard(
    stack: Stack,
    alive: Callable[[str], bool],
    timeout_s: float,
    nodes: Iterable[str] = STACK_NODES,
    children: Iterable[str] | None = None,
    stop=None,
    on_wait: Callable[[str, float], None] | None = None,
    poll_s: float = 0.01,
) -> float:
    """Wait until every one of ``nodes`` is heard; the seconds it took.

    ``children``: the stack's children whose exit ends the wait (default: ``nodes``; a
    stack started through ``tandem-gcs up`` passes its one child, ``("up",)``). ``stop`` (an
    Event) ends the wait early; ``on_wait(node, seconds left)`` is called while a node is still
    silent. Raises NodeExited or NodeSilent."""
    nodes = tuple(nodes)
    watched = set(nodes if children is None else children)
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    while stop is None or not stop.is_set():
        exited = {n: c for n, c in stack.exited().items() if n in watched}
        if exited:
            name, code = next(iter(exited.items()))
            raise NodeExited(name, code, stack.log_error(name))
        silent = [n for n in nodes if not alive(n)]
        if not silent:
            break
        now = time.monotonic()
        if now > deadline:
            raise NodeSilent(silent[0], timeout_s, stack.log_tail(silent[0]))
        if on_wait is not None:
            on_wait(silent[0], deadline - now)
        time.sleep(poll_s)
    return time.monotonic() - t0
