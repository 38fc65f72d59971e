"""The lockstep truth buffer sends the same samples, in whole frames during a mission."""

from __future__ import annotations

import numpy as np

from messages.truth import SAMPLES_PER_MESSAGE
from sim.plant import TruthSamples
from sim.truth import TruthBuffer


def _tick(k: int, n: int = 10) -> TruthSamples:
    """``n`` samples of tick ``k`` (50 Hz), positions and quads numbered by sample."""
    t = (k * n + 1 + np.arange(n)) * 0.02
    return TruthSamples(t, np.column_stack([t, -t, 2 * t]), np.repeat(t, 6).reshape(n, 2, 3))


def test_whole_frames_then_the_rest_in_order():
    buf = TruthBuffer()
    taken = []
    for k in range(3):  # 30 samples: 8, 16 (8 + 8 of the next tick), then the rest at the end
        buf.add(_tick(k))
        out = buf.take(full_only=True)
        if out is not None:
            assert len(out.time_s) % SAMPLES_PER_MESSAGE == 0
            taken.append(out)
    rest = buf.take(full_only=False)
    assert rest is not None and len(rest.time_s) < SAMPLES_PER_MESSAGE
    taken.append(rest)
    assert buf.take(full_only=False) is None
    every = [_tick(k) for k in range(3)]
    for field in ("time_s", "payload_pos", "quad_pos"):
        got = np.concatenate([getattr(s, field) for s in taken])
        np.testing.assert_array_equal(got, np.concatenate([getattr(s, field) for s in every]))


def test_an_empty_buffer_gives_nothing():
    buf = TruthBuffer()
    assert buf.take(full_only=True) is None and buf.take(full_only=False) is None
    buf.add(_tick(0, n=3))
    assert buf.take(full_only=True) is None  # not a whole frame yet
    assert len(buf.take(full_only=False).time_s) == 3
