"""The hand-over from zenoh's callback threads to the recorder's writer thread.

A zenoh callback must return quickly (it runs on zenoh's own threads), so it only stamps the
arrival time and appends to this queue; compression and file I/O happen on the writer thread.
The writer takes what is queued on a timer rather than being woken by every sample: at a
thousand samples a second, a wake-up (and a GIL hand-over) per sample would cost more than
the writing itself.
The queue is bounded in payload bytes, not in items: images and joint states differ 2000-fold in
size. A sample that would overflow the bound is dropped and counted per key — a full queue
means the disk or the compressor cannot keep up, and dropping keeps memory bounded.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import NamedTuple


def receive_clock() -> Callable[[], int]:
    """Unix-epoch nanoseconds that never step backwards.

    The wall clock is read once and advanced by the monotonic clock, so an NTP step during a
    run cannot reorder or fold the log, while times stay readable as dates.
    """
    wall0 = time.time_ns()
    mono0 = time.monotonic_ns()
    return lambda: wall0 + time.monotonic_ns() - mono0


class Received(NamedTuple):
    key: str
    log_time: int  # ns, receive clock
    payload: bytes


class ReceiveQueue:
    """A FIFO of received samples bounded to ``capacity`` payload bytes."""

    def __init__(self, capacity: int, clock: Callable[[], int] | None = None) -> None:
        if capacity <= 0:
            raise ValueError("capacity must be positive")
        self.capacity = capacity
        self.clock = clock or receive_clock()
        self.queued_bytes = 0
        self.peak_bytes = 0
        self.received = 0
        self.dropped: dict[str, int] = {}
        self._items: list[Received] = []
        self._lock = threading.Lock()

    def put(self, key: str, payload: bytes) -> bool:
        """Stamp and enqueue one sample; False (and counted) when it would overflow."""
        with self._lock:
            # Stamped under the lock so that log times increase in queue (= file) order.
            log_time = self.clock()
            self.received += 1
            if self.queued_bytes + len(payload) > self.capacity:
                self.dropped[key] = self.dropped.get(key, 0) + 1
                return False
            self._items.append(Received(key, log_time, payload))
            self.queued_bytes += len(payload)
            if self.queued_bytes > self.peak_bytes:
                self.peak_bytes = self.queued_bytes
        return True

    def take(self) -> list[Received]:
        """Everything queued (oldest first), without waiting."""
        with self._lock:
            items, self._items = self._items, []
            self.queued_bytes = 0
        return items

    @property
    def total_dropped(self) -> int:
        with self._lock:
            return sum(self.dropped.values())
