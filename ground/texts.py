"""The nodes' STATUSTEXT as a command shows them: ``[node] text`` on stderr, without the
ground's own protocol texts and the fc's GCS-link notices between two commands."""

from __future__ import annotations

import sys
from collections.abc import Callable

from ground.link import GroundLink
from messages import keys
from messages.announce import parse_announcement
from messages.dialect import mavlink as mav
from messages.vocabulary import Mode

# The fc's notices about the ground station's heartbeat. Each CLI command is a session of its
# own that sends the heartbeat while it lives, so between two commands the link is always
# "lost" and at every command "back": news only when a mission runs (the only mode the
# failsafe acts on). "GCS heartbeat lost: HOLD" (it acted) is always shown.
GCS_LINK_NOTICES = ("fc: GCS link back", "fc: GCS heartbeat lost: continuing")
NODE_BY_COMPID = {
    keys.MAVLINK_BRIDGE.compid: "mavlink",
    keys.FLIGHT_CONTROLLER.compid: "fc",
    keys.SIMULATOR.compid: "sim",
    keys.RECORDER.compid: "recorder",
    keys.GROUND_STATION.compid: "gcs",
}


def eprint(*args) -> None:
    """A line on stderr, flushed (progress, texts, refusals: stdout stays the result)."""
    print(*args, file=sys.stderr, flush=True)


def mission_running(link: GroundLink | None) -> bool:
    """Whether the fc's latest heartbeat says armed, in MISSION."""
    hb = None if link is None else link.fc_heartbeat()
    return bool(
        hb is not None
        and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        and hb.custom_mode == Mode.MISSION
    )


class TextPrinter:
    """A node's STATUSTEXT on stderr as ``[node] text``. Not shown: flight announcements (the
    ground's protocol text to the recorder, this command's own heard back among them) and the
    fc's GCS-link notices (:data:`GCS_LINK_NOTICES`) unless a mission runs (``link``: the
    session's, None: never)."""

    def __init__(self, link: GroundLink | None = None, show: Callable[[str], None] = eprint):
        self.link = link
        self.show = show

    def __call__(self, compid, severity, text) -> None:
        if parse_announcement(text) is not None:
            return
        if text in GCS_LINK_NOTICES and not mission_running(self.link):
            return
        self.show(f"[{NODE_BY_COMPID.get(compid, compid)}] {text}")
