"""ground.stack.wait_heard with real child processes: the one start-up rule of up, compare and
the campaign runner (a node's own exit ends the wait with its error, a silent node times out,
a stack heard returns at once)."""

from __future__ import annotations

import sys
import time

import pytest

from ground import launcher
from ground.stack import STACK_NODES, NodeExited, NodeSilent, wait_heard

SLEEPER = ["-c", "import time; time.sleep(60)"]


@pytest.fixture
def stack(tmp_path):
    s = launcher.Stack(tmp_path / "logs")
    try:
        yield s
    finally:
        s.stop(timeout_s=5.0)


def test_a_node_that_exits_first_ends_the_wait_with_its_own_error(stack):
    stack.start("sim", sys.executable, SLEEPER)
    stack.start("fc", sys.executable, ["-c", "raise SystemExit('fc: config error: bad key')"])
    waited: list[str] = []
    with pytest.raises(NodeExited) as caught:
        wait_heard(stack, lambda node: False, 30.0, on_wait=lambda node, left: waited.append(node))
    assert (caught.value.name, caught.value.code) == ("fc", 1)
    assert "bad key" in caught.value.error and "tandem-fc exited 1" in str(caught.value)
    assert waited and set(waited) <= set(STACK_NODES)


def test_a_silent_node_times_out_named_and_a_heard_stack_returns(stack):
    for node in STACK_NODES:
        stack.start(node, sys.executable, SLEEPER)
    heard = {"sim", "fc"}
    t0 = time.monotonic()
    with pytest.raises(NodeSilent) as caught:
        wait_heard(stack, lambda node: node in heard, 0.3)
    assert caught.value.name == "recorder" and time.monotonic() - t0 >= 0.3
    heard.add("recorder")
    assert wait_heard(stack, lambda node: node in heard, 0.3) < 0.3


def test_only_the_watched_children_end_the_wait(stack):
    """compare's stack is one `tandem-gcs up` child: its exit ends the wait, not a node's."""
    stack.start("viewer", sys.executable, ["-c", "raise SystemExit(3)"])  # not watched
    stack.start("up", sys.executable, ["-c", "import time; time.sleep(0.5); raise SystemExit(3)"])
    with pytest.raises(NodeExited) as caught:
        wait_heard(stack, lambda node: False, 30.0, children=("up",))
    assert caught.value.name == "up"
