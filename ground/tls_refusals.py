"""What a node's refused TLS handshakes mean, read from its log (issue 26: a mismatch named by
whichever side sees it).

Zenoh reports a handshake it refused only in its own log: no API of the session sees it. A node
that listens with Zenoh TLS logs those refusals (:data:`messages.bus.TLS_REFUSAL_LOG`), and
``tandem-gcs up``, which holds every node's log, turns each into one line that names the node,
its key ring and what to do. (Zenoh's own hint on these lines, "increase the system open file
limit", does not apply to them.)
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path

ANSI = re.compile(r"\x1b\[[0-9;]*m")
REPEAT_S = 10.0  # the same node's same refusal is said at most once per this many seconds

# (what Zenoh's rustls error starts with, what it means, what to do); ``{ring}`` is the ring
REASONS = (
    (
        "invalid peer certificate",
        "its certificate is not signed by the key ring {ring} this stack runs with (a client "
        "with another key ring, or a ring rotated after the stack started)",
        "give the client this stack's config directory (--config DIR) or its ring "
        "(TANDEM_KEYRING={ring}); after `tandem-gcs keys rotate`, restart the stack",
    ),
    (
        "peer sent no certificates",
        "it presented no certificate (every link needs one of the key ring {ring}: bus.toml "
        "[security] zenoh_tls)",
        "connect with a tandem tool given this stack's config directory (--config DIR)",
    ),
    (
        "received corrupt message",
        "it does not speak TLS (a plain TCP client: this stack's bus is Zenoh over TLS)",
        "use a tls/ endpoint with a certificate of the key ring {ring}, or a tandem tool "
        "given this stack's config directory (--config DIR)",
    ),
)


def explain(node_label: str, line: str, ring: Path) -> tuple[str, str] | None:
    """(reason key, one line for the user) when ``line`` of a node's log is Zenoh refusing a
    TLS handshake, else None. ``node_label``: e.g. "tandem-fc"; ``ring``: its key ring."""
    text = ANSI.sub("", line)
    if "zenoh_link_tls" not in text:
        return None
    for start, meaning, todo in REASONS:
        at = text.find(start)
        if at < 0:
            continue
        zenoh_said = text[at:].split(". Hint:")[0].strip()
        said = (
            f"{node_label} refused a TLS link: {meaning.format(ring=ring)} (Zenoh: "
            f"{zenoh_said}). {todo.format(ring=ring)}"
        )
        return start, said
    return None


@dataclass
class RefusalNotices:
    """Turns new node log lines into refusal notices, each node's same reason at most once per
    :data:`REPEAT_S` (the count of those held back is said with the next one)."""

    ring: Path
    last_said: dict[tuple[str, str], float] = field(default_factory=dict)
    held_back: dict[tuple[str, str], int] = field(default_factory=dict)

    def notices(self, node_label: str, lines: list[str], now: float | None = None) -> list[str]:
        """The lines to print for ``lines`` newly written by ``node_label``."""
        now = time.monotonic() if now is None else now
        out = []
        for line in lines:
            found = explain(node_label, line, self.ring)
            if found is None:
                continue
            key = (node_label, found[0])
            if now - self.last_said.get(key, -REPEAT_S) < REPEAT_S:
                self.held_back[key] = self.held_back.get(key, 0) + 1
                continue
            more = self.held_back.pop(key, 0)
            out.append(found[1] + (f" ({more} more since the last notice)" if more else ""))
            self.last_said[key] = now
        return out
