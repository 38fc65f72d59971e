"""The flight announcement between the ground and the recorder (STATUSTEXT, no rerun import).

Before starting a flight the ground sends ``FLIGHT <trajectory> <controller> <duration_s>
<blend_s>``; the recorder opens that flight's file and answers ``RECORDING <path>``, and says
``RECORDED <path>`` when the file is closed (complete, merged from its segments).
"""

from __future__ import annotations

from messages import keys

ANNOUNCE_PREFIX = "FLIGHT "
RECORDING_PREFIX = "RECORDING "
RECORDED_PREFIX = "RECORDED "
REPLY_TIMEOUT_S = 2.0  # the ground waits this long for the recorder to name its file


def announcement_text(trajectory: str, controller: str, duration_s: float, blend_s: float) -> str:
    """STATUSTEXT the ground sends before a flight (floats exact through repr)."""
    return f"{ANNOUNCE_PREFIX}{trajectory} {controller} {float(duration_s)!r} {float(blend_s)!r}"


def parse_announcement(text: str) -> dict | None:
    """{trajectory, controller, duration_s, blend_s} of an announcement; None for other text."""
    if not text.startswith(ANNOUNCE_PREFIX):
        return None
    parts = text[len(ANNOUNCE_PREFIX) :].split()
    if len(parts) != 4:
        return None
    try:
        duration_s, blend_s = float(parts[2]), float(parts[3])
    except ValueError:
        return None
    return {
        "trajectory": parts[0],
        "controller": parts[1],
        "duration_s": duration_s,
        "blend_s": blend_s,
    }


def recording_text(path: str) -> str:
    """The recorder's answer naming its file."""
    return f"{RECORDING_PREFIX}{path}"


def recording_path_from_text(compid: int, text: str) -> str | None:
    """The file named in a ``RECORDING <path>`` STATUSTEXT from the recorder, else None (also
    for a recorder that writes no file, ``record --no-file``, whose answer names none)."""
    if compid != keys.RECORDER.compid or not text.startswith(RECORDING_PREFIX):
        return None
    return text[len(RECORDING_PREFIX) :] or None


def recorded_text(path: str) -> str:
    """The recorder's word that ``path`` is closed and complete."""
    return f"{RECORDED_PREFIX}{path}"


def recorded_path_from_text(compid: int, text: str) -> str | None:
    """The file named in a ``RECORDED <path>`` STATUSTEXT from the recorder, else None."""
    if compid != keys.RECORDER.compid or not text.startswith(RECORDED_PREFIX):
        return None
    return text[len(RECORDED_PREFIX) :]
