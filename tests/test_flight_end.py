"""`fly`'s end of flight (ground.flight.FlightEnd): the summary waits for the frames it takes,
not for a timer, and a stream that lags at the end (a stalled simulator) is still waited for."""

from __future__ import annotations

import threading
import time

import numpy as np

from ground.flight import END_STREAMS_WAIT_S, FlightEnd
from ground.summary import FlightWindow, TickRow
from messages.truth import encode_truth_samples
from messages.vocabulary import Mode

PERIOD_US = 200_000  # the fc's control period
TRUTH_US = 20_000  # 50 Hz truth


def tick(time_us: int, mode: Mode) -> TickRow:
    return TickRow(time_us, int(mode), 0, 0, np.zeros(3), 0.0, 0.0, 0)


def truth_frames(first_us: int, n: int) -> list:
    """Real TANDEM_TRUTH_SAMPLES messages of ``n`` samples from ``first_us`` (8 per frame)."""
    t = (first_us + TRUTH_US * np.arange(n)) * 1e-6
    return encode_truth_samples(t, np.zeros((n, 3)), np.zeros((n, 4)), TRUTH_US)


def flown(end: FlightEnd, last_mission_us: int) -> FlightWindow:
    """A window of MISSION ticks from 0 to ``last_mission_us``, ended by a HOLD tick."""
    window = FlightWindow()
    for t in range(0, last_mission_us + PERIOD_US + 1, PERIOD_US):
        mode = Mode.MISSION if t <= last_mission_us else Mode.HOLD
        assert window.on_tick(tick(t, mode)) == (mode == Mode.HOLD)
        end.on_status(t)
    return window


def test_complete_only_once_the_truth_reaches_the_last_mission_tick():
    end = FlightEnd()
    window = flown(end, 1_000_000)
    end.on_state(1_000_000)
    frames = truth_frames(0, 51)  # 0 .. 1.0 s: 7 frames, the last one ending at 1.0 s
    for msg in frames[:-1]:
        end.on_truth(msg)
    assert not end.complete(window, PERIOD_US)  # the samples up to 0.96 s only
    end.on_truth(frames[-1])
    assert end.complete(window, PERIOD_US)


def test_a_stream_stalled_at_the_end_is_still_waited_for():
    """The last truth frame comes 0.6 s (wall) after the flight's end; the wait takes it (it
    gave up after 0.2 s before) and returns soon after, well before its fallback."""
    end = FlightEnd()
    window = flown(end, 1_000_000)
    end.on_state(1_000_000)
    frames = truth_frames(0, 51)
    for msg in frames[:-1]:
        end.on_truth(msg)

    def stalled_simulator():
        time.sleep(0.6)
        end.on_truth(frames[-1])

    feeder = threading.Thread(target=stalled_simulator)
    started = time.monotonic()
    feeder.start()
    end.wait(window, END_STREAMS_WAIT_S, PERIOD_US * 1e-6)
    waited = time.monotonic() - started
    feeder.join()
    assert end.complete(window, PERIOD_US)
    assert waited < END_STREAMS_WAIT_S  # returned on the frame, not on the fallback


def test_a_stream_that_never_completes_costs_the_fallback_only():
    end = FlightEnd()
    window = flown(end, 1_000_000)  # no state, no truth: the simulator died
    started = time.monotonic()
    end.wait(window, 0.3, PERIOD_US * 1e-6)
    assert not end.complete(window, PERIOD_US)
    assert time.monotonic() - started >= 0.3
