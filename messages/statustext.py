"""STATUSTEXT helpers: long texts as MAVLink 2 chunks (``id`` + ``chunk_seq``) and their reassembly."""

from __future__ import annotations

from messages.dialect import mavlink as mav

TEXT_LEN = 50  # bytes of text per STATUSTEXT frame


def statustext_messages(severity: int, text: str, text_id: int) -> list:
    """STATUSTEXT messages carrying ``text`` (UTF-8); one frame when it fits, else chunks.

    ``text_id`` (1..65535) ties the chunks of one text together; a text that fits one frame
    is sent with id 0 as the protocol asks.
    """
    data = text.encode("utf-8")
    if len(data) <= TEXT_LEN:
        return [mav.MAVLink_statustext_message(severity, data, 0, 0)]
    chunks = [data[i : i + TEXT_LEN] for i in range(0, len(data), TEXT_LEN)]
    if len(chunks[-1]) == TEXT_LEN:
        chunks.append(b"")
    return [
        mav.MAVLink_statustext_message(severity, chunk, text_id, seq)
        for seq, chunk in enumerate(chunks)
    ]


class StatustextIds:
    """A sender's STATUSTEXT ids: ``messages(severity, text)`` gives the frames of each text
    with the next id (1..65535, then 1 again; a text that fits one frame still uses one up and
    goes out with id 0)."""

    def __init__(self) -> None:
        self.last_id = 0  # the id given last (0: none yet)

    def next_id(self) -> int:
        self.last_id = self.last_id % 65535 + 1
        return self.last_id

    def messages(self, severity: int, text: str) -> list:
        return statustext_messages(severity, text, self.next_id())


class StatustextAssembler:
    """Reassembles chunked STATUSTEXT per sender; ``add(msg, sender)`` returns full texts."""

    def __init__(self):
        self._partial: dict[tuple, list[bytes]] = {}

    def add(self, msg, sender=None) -> str | None:
        raw = msg.text if isinstance(msg.text, bytes) else msg.text.encode("utf-8", "replace")
        raw = raw.split(b"\0", 1)[0]
        if msg.id == 0:
            return raw.decode("utf-8", "replace")
        key = (sender, msg.id)
        parts = self._partial.setdefault(key, [])
        if msg.chunk_seq != len(parts):
            self._partial.pop(key, None)
            return None  # a chunk was lost: drop the text rather than show it garbled
        parts.append(raw)
        if len(raw) < TEXT_LEN:
            return b"".join(self._partial.pop(key)).decode("utf-8", "replace")
        return None
