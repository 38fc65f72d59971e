"""Zenoh's refused-handshake log lines become notices that name the node, its ring and what to
do, at most once per node and reason per REPEAT_S (issue 26)."""

from __future__ import annotations

from pathlib import Path

from ground.tls_refusals import REPEAT_S, RefusalNotices, explain

RING = Path("/stack/keys")
# as Zenoh 1.x writes them (colours and all), seen on a listening node's stdout
FOREIGN = (
    "\x1b[2m2026-12-24T08:35:30.662288Z\x1b[0m \x1b[33m WARN\x1b[0m acc-0 ThreadId(05) "
    "\x1b[2mzenoh_link_tls::unicast\x1b[0m\x1b[2m:\x1b[0m invalid peer certificate: "
    "BadSignature. Hint: increase the system open file limit."
)
NO_CERT = FOREIGN.replace("invalid peer certificate: BadSignature", "peer sent no certificates")
PLAIN = FOREIGN.replace(
    "invalid peer certificate: BadSignature", "received corrupt message of type InvalidContentType"
)


def test_each_refusal_is_named_with_the_ring_and_what_to_do():
    key, said = explain("tandem-fc", FOREIGN, RING)
    assert key == "invalid peer certificate"
    assert said.startswith("tandem-fc refused a TLS link: its certificate is not signed by the key")
    assert "/stack/keys" in said and "(Zenoh: invalid peer certificate: BadSignature)" in said
    assert "TANDEM_KEYRING=/stack/keys" in said and "open file limit" not in said
    assert "presented no certificate" in explain("tandem-sim", NO_CERT, RING)[1]
    assert "does not speak TLS" in explain("the recorder", PLAIN, RING)[1]


def test_other_log_lines_are_not_refusals():
    assert explain("tandem-fc", "fc: armed", RING) is None
    assert explain("tandem-fc", "invalid peer certificate (not from zenoh)", RING) is None
    other = FOREIGN.replace("invalid peer certificate: BadSignature", "link closed")
    assert explain("tandem-fc", other, RING) is None


def test_a_flood_of_refusals_is_said_once_per_period_with_the_count_held_back():
    notices = RefusalNotices(RING)
    assert len(notices.notices("tandem-fc", [FOREIGN, FOREIGN, FOREIGN], now=100.0)) == 1
    assert notices.notices("tandem-fc", [FOREIGN], now=100.0 + REPEAT_S / 2) == []
    assert len(notices.notices("tandem-sim", [FOREIGN], now=101.0)) == 1  # another node
    assert len(notices.notices("tandem-fc", [NO_CERT], now=101.0)) == 1  # another reason
    later = notices.notices("tandem-fc", [FOREIGN], now=100.0 + REPEAT_S)
    assert len(later) == 1 and later[0].endswith("(3 more since the last notice)"), later
