"""Replaying a record: its messages re-published with their recorded timing.

Timing. An anchor (L₀, w₀) pairs a log time with a monotonic-clock time; message i is due at

    wᵢ = w₀ + (Lᵢ − L₀) / rate

Every message is scheduled from the anchor, not from its predecessor, so sleep overshoot and
publishing time never accumulate into drift. The anchor moves only when the timeline is
interrupted: at the start, after a pause (resuming where the pause stopped the clock, so the
gap to the next message is kept), a seek, a rate change (at the current position) and each new
loop. Offsets (``start``, ``duration``, ``seek``) are seconds of log time from the first
message of the file.

Controls (:meth:`Player.pause`, ``resume``, ``toggle``, ``step``, ``seek``, ``set_rate``) are
thread-safe and take effect at once: the waiting loop is woken.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

from components.records.layout import LIVELINESS_TOPIC
from components.records.reader import RawMessage, Recording, plain_key_problem

log = logging.getLogger("aicub.replay")

#: Longest single wait, so that a stop request is seen promptly.
MAX_WAIT = 0.1


class Remap:
    """Key prefix substitutions ``OLD=NEW`` (whole segments: ``icubSim`` does not match
    ``icubSim2/...``); the first matching rule applies."""

    def __init__(self, rules: Iterable[tuple[str, str]] = ()) -> None:
        self.rules = []
        for old, new in rules:
            old, new = old.strip("/"), new.strip("/")
            if not old or not new:
                raise ValueError(f"remap {old!r}={new!r}: both prefixes must be non-empty")
            for prefix in (old, new):
                problem = plain_key_problem(prefix)
                if problem is not None:
                    raise ValueError(f"remap {old}={new}: {problem}")
            self.rules.append((old, new))
        self._cache: dict[str, str] = {}

    @classmethod
    def parse(cls, items: Iterable[str]) -> Remap:
        rules = []
        for item in items:
            old, sep, new = item.partition("=")
            if not sep:
                raise ValueError(f"remap {item!r}: expected OLD=NEW")
            rules.append((old, new))
        return cls(rules)

    def __call__(self, key: str) -> str:
        out = self._cache.get(key)
        if out is None:
            out = key
            for old, new in self.rules:
                if key == old or key.startswith(old + "/"):
                    out = new + key[len(old) :]
                    break
            self._cache[key] = out
        return out


class Prefetch:
    """Reads a record ahead on its own thread, up to ``limit`` payload bytes, so that the
    schedule never waits for a chunk to be read and decompressed."""

    def __init__(self, messages: Iterator[RawMessage], limit: int = 64 * 1024 * 1024) -> None:
        self._messages = messages
        self._limit = limit
        self._items: deque[RawMessage | None] = deque()  # None: the end
        self._bytes = 0
        self._error: BaseException | None = None
        self._closed = False
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._read, name="replay-prefetch", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for message in self._messages:
                with self._cv:
                    while self._bytes >= self._limit and not self._closed:
                        self._cv.wait()
                    if self._closed:
                        return
                    self._items.append(message)
                    self._bytes += len(message.payload)
                    self._cv.notify_all()
        except BaseException as exc:  # handed to the consumer
            self._error = exc
        with self._cv:
            self._items.append(None)
            self._cv.notify_all()

    def __iter__(self) -> Iterator[RawMessage]:
        while True:
            with self._cv:
                while not self._items:
                    self._cv.wait()
                message = self._items.popleft()
                if message is not None:
                    self._bytes -= len(message.payload)
                self._cv.notify_all()
            if message is None:
                if self._error is not None:
                    raise self._error
                return
            yield message

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join()


class Player:
    """Publishes a :class:`Recording` through ``publish(key, payload)``; run it with :meth:`run`."""

    def __init__(
        self,
        recording: Recording,
        publish: Callable[[str, bytes], None],
        *,
        rate: float = 1.0,
        keys: Sequence[str] | None = None,
        start: float = 0.0,
        duration: float | None = None,
        loop: bool = False,
        remap: Remap | None = None,
        paused: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        _check_rate(rate)
        if start < 0:
            raise ValueError(f"start {start}: must be >= 0 s")
        if duration is not None and duration <= 0:
            raise ValueError(f"duration {duration}: must be > 0 s")
        self.recording = recording
        self.publish = publish
        self.keys = keys
        self.loop = loop
        self.remap = remap or Remap()
        self.clock = clock
        first = recording.start_time()
        self.origin = 0 if first is None else first
        self.range_start = self.origin + _ns(start)
        self.range_end = None if duration is None else self.range_start + _ns(duration)
        self._cv = threading.Condition()
        self._rate = rate
        self._paused = paused
        self._anchor: tuple[int, float] | None = None  # (log time ns, clock s)
        self._held: int | None = None  # log time where a pause stopped the clock
        self._steps = 0
        self._seek: int | None = None
        self._stopped = False
        self.position: int | None = None  # log time of the last published message
        self.published = 0
        self.errors = 0
        self.loops = 0
        self.done = False

    # --- controls (any thread) -------------------------------------------------------------

    def pause(self) -> None:
        with self._cv:
            if not self._paused:
                self._held = self._log_now()
                self._anchor = None
                self._paused = True
            self._cv.notify_all()

    def resume(self) -> None:
        with self._cv:
            if self._paused:
                self._paused = False
                self._anchor = None if self._held is None else (self._held, self.clock())
            self._cv.notify_all()

    def toggle(self) -> None:
        (self.resume if self.paused else self.pause)()

    def step(self, count: int = 1) -> None:
        """Pause, then publish the next ``count`` messages at once."""
        if count < 1:
            raise ValueError(f"step {count}: must be >= 1")
        self.pause()
        with self._cv:
            self._steps += count
            self._cv.notify_all()

    def seek(self, offset: float) -> None:
        """Continue from ``offset`` seconds after the file's first message."""
        if not offset >= 0:
            raise ValueError(f"seek {offset}: must be >= 0 s")
        with self._cv:
            self._seek = self.origin + _ns(offset)
            self._anchor = self._held = None
            self._cv.notify_all()

    def set_rate(self, rate: float) -> None:
        _check_rate(rate)
        with self._cv:
            now = self._log_now()
            self._rate = rate
            if self._anchor is not None and now is not None:
                self._anchor = (now, self.clock())
            self._cv.notify_all()

    def stop(self) -> None:
        with self._cv:
            self._stopped = True
            self._cv.notify_all()

    @property
    def paused(self) -> bool:
        with self._cv:
            return self._paused

    def status(self) -> dict[str, Any]:
        with self._cv:
            return {
                "paused": self._paused,
                "rate": self._rate,
                "offset": None if self.position is None else (self.position - self.origin) / 1e9,
                "published": self.published,
                "errors": self.errors,
                "loops": self.loops,
                "done": self.done,
            }

    def _log_now(self) -> int | None:
        """The log time the timeline stands at now (caller holds the lock)."""
        if self._anchor is None:
            return self._held
        log0, wall0 = self._anchor
        return log0 + _ns((self.clock() - wall0) * self._rate)

    # --- the loop (one thread) -------------------------------------------------------------

    def run(self, stop: threading.Event | None = None) -> int:
        """Publish until the range ends (or forever with ``loop``), or until stopped.
        Returns the number of messages published."""
        begin = self.range_start
        while True:
            outcome = self._play_from(begin, stop)
            if outcome == "seek":
                with self._cv:
                    if self._seek is not None:  # (a later seek may have replaced it)
                        begin, self._seek = self._seek, None
                continue
            if outcome == "end" and self.loop:
                with self._cv:
                    self.loops += 1
                    self._anchor = self._held = None
                begin = self.range_start
                continue
            with self._cv:
                self.done = outcome == "end"
            return self.published

    def _play_from(self, begin: int, stop: threading.Event | None) -> str:
        """Play [begin, range end); returns "end", "seek" or "stop"."""
        ahead = Prefetch(self.recording.raw(self.keys, begin, self.range_end))
        try:
            for message in ahead:
                if message.key == LIVELINESS_TOPIC:
                    continue  # not bus data
                outcome = self._wait_for(message, stop)
                if outcome != "publish":
                    return outcome
                self._send(message)
        finally:
            ahead.close()
        return "end"

    def _wait_for(self, message: RawMessage, stop: threading.Event | None) -> str:
        """Block until ``message`` is due (or a step asks for it); "publish", "seek" or "stop"."""
        with self._cv:
            while True:
                if self._stopped or (stop is not None and stop.is_set()):
                    return "stop"
                if self._seek is not None:
                    return "seek"
                if self._steps > 0:
                    self._steps -= 1
                    self._held = message.log_time
                    return "publish"
                if self._paused:
                    self._cv.wait(MAX_WAIT)
                    continue
                if self._anchor is None:
                    self._anchor = (message.log_time, self.clock())
                log0, wall0 = self._anchor
                delay = wall0 + (message.log_time - log0) / 1e9 / self._rate - self.clock()
                if delay <= 0:
                    return "publish"
                self._cv.wait(min(delay, MAX_WAIT))

    def _send(self, message: RawMessage) -> None:
        key = self.remap(message.key)
        try:
            self.publish(key, message.payload)
        except Exception as exc:  # a recorded topic that is no valid key, a closed session
            with self._cv:
                self.errors += 1
            log.error("could not publish %s: %s", key, exc)
            return
        with self._cv:
            self.published += 1
            self.position = message.log_time


def _ns(seconds: float) -> int:
    return round(seconds * 1e9)


def _check_rate(rate: float) -> None:
    if not (rate > 0 and rate < float("inf")):
        raise ValueError(f"rate {rate}: must be a positive number")
