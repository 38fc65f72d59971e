"""STATUSTEXT ids (messages/statustext.py): one counter per sender ties a long text's chunks."""

from __future__ import annotations

from messages.dialect import mavlink as mav
from messages.statustext import StatustextAssembler, StatustextIds


def test_statustext_ids_tie_chunks_and_wrap_past_65535():
    ids = StatustextIds()
    short = ids.messages(mav.MAV_SEVERITY_INFO, "short")
    assert [m.id for m in short] == [0] and ids.last_id == 1  # one frame: id 0, an id used
    long_text = "x" * 120
    chunks = ids.messages(mav.MAV_SEVERITY_INFO, long_text)
    assert [(m.id, m.chunk_seq) for m in chunks] == [(2, 0), (2, 1), (2, 2)]
    joined = StatustextAssembler()
    assert [joined.add(m, "fc") for m in chunks][-1] == long_text
    ids.last_id = 65535
    assert ids.next_id() == 1  # never 0: 0 means a one-frame text
