"""Between zenoh's callbacks and the viewer's own thread: it never makes a callback wait.

A callback only puts the sample's bytes here (no decoding, no drawing); the viewer's thread
takes what is pending in one go. An image key keeps its latest frame only (an older one not
yet drawn is dropped, as dora's viewer does); other keys queue in arrival order up to
``capacity`` messages, beyond which the oldest is dropped. Drops are counted per key. The
small messages go first: the images are taken only when none is waiting, so that a state or
a belief never waits behind the drawing of a frame that a newer one will replace anyway.
"""

from __future__ import annotations

import threading
from collections import OrderedDict, deque
from collections.abc import Callable
from typing import NamedTuple


class Delivery(NamedTuple):
    key: str
    payload: bytes
    wall: float  #: when the callback saw it (s, time.time())


class Inbox:
    def __init__(self, latest_only: Callable[[str], bool], capacity: int = 4096) -> None:
        self._latest_only = latest_only
        self._queue: deque[Delivery] = deque()
        self._latest: OrderedDict[str, Delivery] = OrderedDict()
        self._capacity = capacity
        self._ready = threading.Condition()
        self.dropped: dict[str, int] = {}

    def put(self, delivery: Delivery) -> None:
        """Keep ``delivery`` (never blocks beyond a short lock)."""
        with self._ready:
            if self._latest_only(delivery.key):
                if delivery.key in self._latest:
                    self._drop(delivery.key)
                    del self._latest[delivery.key]
                self._latest[delivery.key] = delivery
            else:
                if len(self._queue) >= self._capacity:
                    self._drop(self._queue.popleft().key)
                self._queue.append(delivery)
            self._ready.notify()

    def take(self, timeout: float) -> list[Delivery]:
        """The queued messages, or when there are none each image key's latest, waiting up
        to ``timeout`` s for something to arrive."""
        with self._ready:
            if not self._queue and not self._latest:
                self._ready.wait(timeout)
            if self._queue:
                taken = list(self._queue)
                self._queue.clear()
            else:
                taken = list(self._latest.values())
                self._latest.clear()
            return taken

    def _drop(self, key: str) -> None:
        self.dropped[key] = self.dropped.get(key, 0) + 1
