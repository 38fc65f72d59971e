"""A node's bus drop counters on the wire: TANDEM_BUS_DROPS, one per (key, reason) with a count.

Every node publishes its non-zero counts (``Bus.drops``, plus any of its own) once per
``DROPS_PERIOD_S`` so ``tandem-gcs status`` and the recording see them; the sender is the node
that dropped.
"""

from __future__ import annotations

import time

from messages.dialect import mavlink as mav

DROPS_PERIOD_S = 1.0
KEY_LEN, REASON_LEN = 64, 16  # the message's char field sizes


def drops_messages(counts: dict[str, dict[str, int]]) -> list:
    """TANDEM_BUS_DROPS messages for ``{key: {reason: count}}`` (zero counts left out)."""
    now_us = int(time.time() * 1e6)
    return [
        mav.MAVLink_tandem_bus_drops_message(
            now_us, min(int(n), 2**32 - 1), reason.encode()[:REASON_LEN], key.encode()[:KEY_LEN]
        )
        for key, reasons in sorted(counts.items())
        for reason, n in sorted(reasons.items())
        if n
    ]
