"""A node's bus opened on a thread of its own while the node builds.

Zenoh's open waits up to its scouting delay (0.5 s) for every configured peer to connect, and
at a stack's start the peers are still importing and building: each node waited the whole
delay before it began to build (docs/BENCHMARKS.md, "Start-up"). Opened here, the wait runs
beside the node's imports and model set-up (the open releases the GIL). Nothing is received
for the node before it subscribes, as before: a frame that arrives first has no subscriber.
"""

from __future__ import annotations

import threading

from messages.bus import Bus


class BusOpening:
    """``Bus(*args, **kwargs)`` being opened on a thread; :meth:`result` waits for it.

    A context manager: leaving it closes the bus once it is open, also when the build
    beside it failed::

        with BusOpening(config, codec) as opening:
            model = build()  # the open's wait runs meanwhile
            run(model, opening.result())
    """

    def __init__(self, *args, **kwargs) -> None:
        self._bus: Bus | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(
            target=self._open, args=args, kwargs=kwargs, name="bus-open", daemon=True
        )
        self._thread.start()

    def _open(self, *args, **kwargs) -> None:
        try:
            self._bus = Bus(*args, **kwargs)
        except BaseException as exc:  # re-raised by result(), in the node's thread
            self._error = exc

    def __enter__(self) -> BusOpening:
        return self

    def __exit__(self, *exc) -> None:
        self._thread.join()
        if self._bus is not None:
            self._bus.close()

    def result(self) -> Bus:
        """The open bus (closed when the ``with`` block ends); raises what opening it raised."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._bus is not None
        return self._bus
