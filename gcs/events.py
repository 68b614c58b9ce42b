"""A flight's event source: the vehicle's episode events (start, impact, end) as they arrive on
the bus, for the flight to wait on. The recorder hands them over (Recorder(on_episode=...));
it only writes the log."""
from __future__ import annotations

import threading
import time


class EpisodeEvents:
    def __init__(self) -> None:
        self._events: list[dict] = []
        self._cv = threading.Condition()

    def feed(self, sample: dict) -> None:
        with self._cv:
            self._events.append(sample)
            self._cv.notify_all()

    def _find(self, event: str, episode: int | None, newest: bool) -> dict | None:
        seq = reversed(self._events) if newest else self._events
        for e in seq:
            if e.get("event") == event and episode in (None, e.get("episode")):
                return e
        return None

    def wait(self, event: str, timeout: float, episode: int | None = None) -> dict | None:
        """The first such event, waiting up to `timeout` [s] for it; None if it did not come."""
        end = time.monotonic() + timeout
        with self._cv:
            while True:
                e = self._find(event, episode, newest=False)
                left = end - time.monotonic()
                if e is not None or left <= 0:
                    return e
                self._cv.wait(left)

    def latest(self, event: str, episode: int | None = None) -> dict | None:
        with self._cv:
            return self._find(event, episode, newest=True)
