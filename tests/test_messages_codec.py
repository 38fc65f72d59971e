"""Codec: exact round trips, per-sender sequence, signed-frame parsing, and a decoder that only raises DecodeError."""

from __future__ import annotations

import random

import numpy as np
import pytest

from messages.codec import DECODE_REASONS, Codec, DecodeError
from messages.dialect import TANDEM_MESSAGE_IDS, mavlink
from messages.signing import sign_frame, signature_matches

KEY = bytes(range(32))
FMT_RANGES = {
    "B": (0, 255),
    "b": (-128, 127),
    "H": (0, 2**16 - 1),
    "h": (-(2**15), 2**15 - 1),
    "I": (0, 2**32 - 1),
    "i": (-(2**31), 2**31 - 1),
    "Q": (0, 2**64 - 1),
    "q": (-(2**63), 2**63 - 1),
}


def random_value(fmt: str, length: int, rng: random.Random):
    def one():
        if fmt in "fd":
            return rng.uniform(-1e4, 1e4)
        lo, hi = FMT_RANGES[fmt]
        return rng.randint(lo, hi)

    if fmt in "cs":
        return bytes(rng.randint(1, 127) for _ in range(length))
    return [one() for _ in range(length)] if length > 1 else one()


def random_message(cls, rng: random.Random):
    values = {}
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        length = lengths[name]
        fmt = {
            "float": "f",
            "double": "d",
            "char": "s",
            "uint8_t": "B",
            "int8_t": "b",
            "uint16_t": "H",
            "int16_t": "h",
            "uint32_t": "I",
            "int32_t": "i",
            "uint64_t": "Q",
            "int64_t": "q",
        }[ftype.replace("_mavlink_version", "")]
        values[name] = random_value(fmt, max(length, 1), rng)
    return cls(**values)


def zero_message(cls):
    """A ``cls`` message with every field zero (its payload is one byte on the wire)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return cls(
        **{
            n: b"" if t == "char" else [0] * lengths[n] if lengths[n] else 0
            for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)
        }
    )


def assert_same_fields(a, b):
    for name, ftype in zip(a.fieldnames, a.fieldtypes, strict=True):
        va, vb = getattr(a, name), getattr(b, name)
        if ftype == "float":
            np.testing.assert_array_equal(np.float32(va), np.float32(vb), err_msg=name)
        elif ftype == "char":
            as_bytes = [v.encode() if isinstance(v, str) else v for v in (va, vb)]
            assert as_bytes[0].rstrip(b"\0") == as_bytes[1], name
        else:
            assert va == vb, name


@pytest.mark.parametrize("msg_id", TANDEM_MESSAGE_IDS)
def test_custom_messages_round_trip_exactly(msg_id):
    rng = random.Random(msg_id)
    tx, rx = Codec(1, 25), Codec(1, 1)
    cls = mavlink.mavlink_map[msg_id]
    for _ in range(200):
        msg = random_message(cls, rng)
        back = rx.decode(tx.encode(msg))
        assert back.get_type() == cls.msgname
        assert (back.get_srcSystem(), back.get_srcComponent()) == (1, 25)
        assert_same_fields(msg, back)


def test_standard_messages_used_by_the_stack_round_trip():
    rng = random.Random(7)
    tx, rx = Codec(255, 190), Codec(1, 1)
    for name in (
        "HEARTBEAT",
        "COMMAND_LONG",
        "COMMAND_ACK",
        "HIL_ACTUATOR_CONTROLS",
        "MISSION_ITEM_INT",
        "SET_POSITION_TARGET_LOCAL_NED",
        "STATUSTEXT",
    ):
        cls = next(c for c in mavlink.mavlink_map.values() if c.msgname == name)
        for _ in range(20):
            msg = random_message(cls, rng)
            assert_same_fields(msg, rx.decode(tx.encode(msg)))


def test_sequence_numbers_count_per_sender_and_wrap():
    a, b = Codec(1, 1), Codec(1, 25)
    hb = mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 0, 3)
    seqs_a = [a.decode(a.encode(hb)).get_seq() for _ in range(300)]
    assert seqs_a == [i % 256 for i in range(300)]
    assert b.decode(b.encode(hb)).get_seq() == 0


def test_signed_frames_decode_without_a_verdict_on_the_signature():
    """The codec parses signed frames (length includes the 13 signature bytes) but does not
    judge them: that is the bus's job (tests/test_security_signing.py)."""
    msg = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    frame = sign_frame(Codec(1, 25).encode(msg), KEY, link_id=3, timestamp=12345)
    assert frame[2] & mavlink.MAVLINK_IFLAG_SIGNED and frame[-13] == 3
    assert Codec(1, 1).decode(frame).get_srcComponent() == 25
    with pytest.raises(DecodeError) as err:
        Codec(1, 1).decode(frame[:-1])
    assert err.value.reason == "truncated"


def test_typed_errors_for_each_kind_of_broken_frame():
    codec = Codec(1, 1)
    frame = bytearray(codec.encode(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)))

    def reason(data) -> str:
        with pytest.raises(DecodeError) as err:
            codec.decode(bytes(data))
        return err.value.reason

    assert reason(b"") == "truncated"
    assert reason(b"\xfe" + frame[1:]) == "bad_magic"
    assert reason(frame[:5]) == "truncated"
    assert reason(frame[:-1]) == "truncated"
    assert reason(frame + b"\x00") == "trailing_bytes"
    flipped = bytearray(frame)
    flipped[12] ^= 0x10
    assert reason(flipped) == "bad_crc"
    flags = bytearray(frame)
    flags[2] = 0x02
    assert reason(flags) == "bad_flags"
    unknown = bytearray(frame)
    unknown[7:10] = (52519).to_bytes(3, "little")
    assert reason(unknown) == "unknown_id"
    too_long = bytearray(frame[:10]) + bytes(20) + bytes(2)
    too_long[1] = 20  # HEARTBEAT payload is 9 bytes
    assert reason(too_long) == "bad_length"


def mutate(frame: bytes, rng: random.Random) -> bytes:
    data = bytearray(frame)
    kind = rng.randrange(6)
    if kind == 0:  # one byte changed
        i = rng.randrange(len(data))
        data[i] = (data[i] + rng.randint(1, 255)) % 256
    elif kind == 1:  # one bit flipped
        i = rng.randrange(len(data))
        data[i] ^= 1 << rng.randrange(8)
    elif kind == 2:  # truncated
        data = data[: rng.randrange(len(data))]
    elif kind == 3:  # garbage appended
        data += bytes(rng.randint(0, 255) for _ in range(rng.randint(1, 20)))
    elif kind == 4:  # byte inserted
        data.insert(rng.randrange(len(data)), rng.randint(0, 255))
    else:  # byte removed
        del data[rng.randrange(len(data))]
    return bytes(data)


def garbage(n: int, seed: int) -> list[bytes]:
    """n byte strings that are not valid frames: half random, half mutated valid frames."""
    rng = random.Random(seed)
    tx = Codec(1, 25)
    plain = Codec(1, 1)
    msgs = [random_message(mavlink.mavlink_map[i], rng) for i in TANDEM_MESSAGE_IDS]
    msgs.append(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
    out = []
    for k in range(n):
        if k % 2:
            head = b"\xfd" if rng.random() < 0.7 else b""
            out.append(head + bytes(rng.randint(0, 255) for _ in range(rng.randint(0, 300))))
        else:
            codec = tx if k % 4 == 0 else plain
            frame = codec.encode(rng.choice(msgs))
            if codec is tx:
                frame = sign_frame(frame, KEY, link_id=0, timestamp=k)
            out.append(mutate(frame, rng))
    return out


def test_ten_thousand_random_and_mutated_inputs_raise_only_decode_errors():
    """Every input raises DecodeError, except signed frames mutated only in their 13
    signature bytes: those parse, and their signature no longer verifies (the bus drops
    them as bad_signature)."""
    rx = Codec(1, 1)
    reasons = dict.fromkeys(DECODE_REASONS, 0)
    forged_signatures = 0
    for data in garbage(10_000, seed=4):
        try:
            rx.decode(data)
        except DecodeError as err:
            reasons[err.reason] += 1
            continue
        assert data[2] & mavlink.MAVLINK_IFLAG_SIGNED and not signature_matches(data, KEY)
        forged_signatures += 1
    assert sum(reasons.values()) + forged_signatures == 10_000
    for r in ("truncated", "bad_magic", "trailing_bytes", "unknown_id", "bad_crc"):
        assert reasons[r] > 10, reasons  # each kind of damage occurs (mix depends on the dialect)
    assert forged_signatures > 0


def test_decode_builds_exactly_the_message_pymavlink_decodes():
    """Codec.decode unpacks the checked frame itself: the same fields, header, buffers and CRC
    as pymavlink's MAVLink.decode, for every message of the dialect, signed or not, with the
    trailing zero bytes MAVLink 2 drops."""
    rng = random.Random(11)
    tx, rx, reference = Codec(1, 25), Codec(1, 1), mavlink.MAVLink(None)

    def state(m):
        d = dict(vars(m))
        d["_header"] = vars(d["_header"])
        return d

    for cls in mavlink.mavlink_map.values():
        for i in range(6):
            msg = random_message(cls, rng)
            if i == 0:  # all zeros: the payload is truncated to one byte on the wire
                msg = zero_message(cls)
            frame = tx.encode(msg)
            if i % 2:
                frame = sign_frame(frame, KEY, 3, 10**9 + i)
            assert state(rx.decode(frame)) == state(reference.decode(bytearray(frame))), cls
