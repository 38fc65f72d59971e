"""Closed recordings merged in the background: the writer goes on with the next flight while
each closed file's last batch is sent and its segments merged (:meth:`FlightLog.close`)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

from recorder.segments import RecorderWriteError
from recorder.views import FlightLog


class BackgroundMerges:
    """One thread per closed file; ``merged(path)`` when one is done (RECORDED), ``failed()``
    when one could not be written (the error is the writer's to raise: :meth:`check`)."""

    def __init__(self, merged: Callable[[Path], None], failed: Callable[[], None]):
        self._merged, self._failed = merged, failed
        self._threads: list[threading.Thread] = []
        self._errors: list[str] = []

    def start(self, log: FlightLog, end: str) -> None:
        """Close ``log`` (``end``: why) in a thread of its own."""
        merge = threading.Thread(target=self._finish, args=(log, end), name="recorder-merge")
        self._threads = [m for m in self._threads if m.is_alive()] + [merge]
        merge.start()

    def _finish(self, log: FlightLog, end: str) -> None:
        try:
            path = log.close(end)
        except RecorderWriteError as exc:
            self._errors.append(str(exc))
            self._failed()
            return
        if path is not None:
            self._merged(path)

    def check(self, wait: bool = False) -> None:
        """Raise a merge's write error (RecorderWriteError; after waiting for every merge)."""
        if wait:
            for merge in self._threads:
                merge.join()
        if self._errors:
            raise RecorderWriteError(self._errors[0])
