"""The recorder's core: a receive queue drained by one writer thread into rotating MCAP files.

Bus callbacks call :meth:`Recorder.submit` (enqueue only). The writer thread takes everything
queued every :data:`TAKE_INTERVAL` seconds, writes it, and every ``flush_interval`` seconds
closes the chunk and flushes the file, so that a killed recorder loses at most about that long
(what is taken but not flushed is in memory either way, so the take interval adds nothing).
:meth:`Recorder.close` drains the queue and writes the summary. No bus here: the process
wraps this around a zenoh session.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping
from typing import Any

from components.recorder.queue import ReceiveQueue
from components.recorder.writer import RotatingWriter, liveliness_payload
from components.records.layout import LIVELINESS_TOPIC, META_RECORDER

log = logging.getLogger("aicub.recorder")

#: Seconds between the writer thread's takes from the queue: a batch of about a hundred
#: messages at the system's rate, and 1.4 MB of queue, instead of a wake-up per message.
TAKE_INTERVAL = 0.1


class Recorder:
    """Owns the queue, the files and the writer thread. Start with :meth:`start`; as a
    context manager (``with recorder.start():``) it is closed on leaving the block."""

    def __init__(
        self,
        files: RotatingWriter,
        queue_bytes: int = 256 * 1024 * 1024,
        flush_interval: float = 0.5,
    ) -> None:
        if flush_interval <= 0:
            raise ValueError("flush_interval must be positive")
        self.files = files
        self.queue = ReceiveQueue(queue_bytes)
        self.flush_interval = flush_interval
        self.error: BaseException | None = None
        self.failed = threading.Event()
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._reported_drops = 0

    def start(self) -> Recorder:
        self._thread.start()
        return self

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Leaving the block closes the files, whether it ended normally or raised."""
        self.close()

    def submit(self, key: str, payload: bytes) -> None:
        """Called from bus callbacks: stamp and enqueue, nothing else."""
        self.queue.put(key, payload)

    def liveliness(self, component: str, alive: bool) -> None:
        self.queue.put(LIVELINESS_TOPIC, liveliness_payload(component, alive))

    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_interval
        try:
            while True:
                # Read before the take: once close() has set it, an empty take means that
                # everything submitted before is written.
                until_flush = max(0.0, next_flush - time.monotonic())
                closing = self._closing.wait(min(TAKE_INTERVAL, until_flush))
                items = self.queue.take()
                for item in items:
                    self.files.write(item.key, item.log_time, item.payload)
                now = time.monotonic()
                if now >= next_flush:
                    self.files.flush()
                    self._report_drops()
                    next_flush = now + self.flush_interval
                if closing and not items:
                    break
            self.files.close({META_RECORDER: self._closing_metadata()})
        except BaseException as exc:  # disk full, permissions: stop the run loudly
            self.error = exc
            log.exception("writing %s failed", self.files.current.path)
            self.failed.set()

    def _report_drops(self) -> None:
        dropped = self.queue.total_dropped
        if dropped > self._reported_drops:
            log.error(
                "queue full: dropped %d messages (%d in total; by key %s)",
                dropped - self._reported_drops,
                dropped,
                self.queue.dropped,
            )
            self._reported_drops = dropped

    def _closing_metadata(self) -> dict[str, str]:
        return {
            "received": str(self.queue.received),
            "dropped": str(self.queue.total_dropped),
            "queue_peak_bytes": str(self.queue.peak_bytes),
            "files": ",".join(p.name for p in self.files.paths),
        }

    def close(self, timeout: float | None = None) -> None:
        """Write what is queued, then the summary and index; waits for the writer thread."""
        self._closing.set()
        self._thread.join(timeout)
        if self.error is not None:
            raise RuntimeError(f"recording failed: {self.error}") from self.error

    def status(self) -> Mapping[str, Any]:
        return {
            "files": [str(p) for p in self.files.paths],
            "received": self.queue.received,
            "written": sum(self.files.counts.values()),
            "dropped": self.queue.total_dropped,
            "queued_bytes": self.queue.queued_bytes,
            "queue_peak_bytes": self.queue.peak_bytes,
            "bytes_written": self.files.size,
            "counts": dict(self.files.counts),
        }
