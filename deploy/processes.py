"""Child processes of the supervisor: own process groups, die with the supervisor, logged.

Each child runs in its own session and process group (so a terminal's Ctrl-C reaches only
the supervisor, which then stops the children in order) and asks the kernel to SIGKILL it
when its parent dies (``prctl(PR_SET_PDEATHSIG)``), so that nothing outlives a supervisor
killed with SIGKILL (a child whose parent died before that call exits at once). The death
signal follows the *thread* that forked the child: the supervisor starts every child from its
main thread, which lives as long as it does.

Stopping escalates SIGINT → SIGTERM → SIGKILL on the whole process group.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

PR_SET_PDEATHSIG = 1
#: Exit code of a child whose parent died before the child could tie itself to it.
EXIT_ORPHANED = 125


def _resolve_prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    return ctypes.CDLL(None, use_errno=True).prctl  # resolved now: a child only calls it


_PRCTL = _resolve_prctl()


def death_signal_setter(parent: int) -> Callable[[], None]:
    """A preexec function that makes the child get SIGKILL when ``parent`` (the pid that
    forks it) dies (Linux). A parent that died between the fork and the prctl would leave the
    child without one: the child then sees another parent pid and exits at once.

    It also gives the child SIGINT's default action back: a shell without job control starts
    a background command (``aicub up deploy.toml &`` in a script) with SIGINT ignored, which
    every exec passes on, so the children would not hear the stop's SIGINT."""
    prctl = _PRCTL

    def set_up_child() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if prctl is None:
            return
        prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:
            os._exit(EXIT_ORPHANED)

    return set_up_child


class Console:
    """Child output on the supervisor's stdout, each line prefixed with the child's name."""

    def __init__(self, width: int = 10, quiet: bool = False) -> None:
        self.width = width
        self.quiet = quiet
        self._lock = threading.Lock()

    def line(self, name: str, text: str) -> None:
        if self.quiet:
            return
        with self._lock:
            sys.stdout.write(f"{name:<{self.width}} | {text}\n")
            sys.stdout.flush()


def describe_exit(code: int) -> str:
    if code < 0:
        return f"killed by {signal.Signals(-code).name}"
    return f"exit code {code}"


class Child:
    """One running process; its stdout and stderr go to ``log_path`` and the console."""

    def __init__(
        self,
        name: str,
        argv: list[str],
        env: Mapping[str, str],
        log_path: Path,
        console: Console,
    ) -> None:
        self.name = name
        self.started = time.monotonic()
        #: The last lines of output, for error messages.
        self.tail: deque[str] = deque(maxlen=12)
        self._log = log_path.open("ab")
        self._log.write(f"==== {time.strftime('%F %T')} start: {' '.join(argv)}\n".encode())
        self._log.flush()
        self.popen = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=dict(env),
            start_new_session=True,
            preexec_fn=death_signal_setter(os.getpid()),
        )
        self.pid = self.popen.pid
        self._finished = False
        self._console = console
        self._copier = threading.Thread(target=self._copy, name=f"log-{name}", daemon=True)
        self._copier.start()

    def _copy(self) -> None:
        assert self.popen.stdout is not None
        for raw in iter(self.popen.stdout.readline, b""):
            self._log.write(raw)
            self._log.flush()
            text = raw.decode(errors="replace").rstrip("\n")
            self.tail.append(text)
            self._console.line(self.name, text)
        self.popen.stdout.close()

    def poll(self) -> int | None:
        """The exit code once the process has ended (negative: killed by that signal)."""
        code = self.popen.poll()
        if code is not None:
            self._finish()
        return code

    def _finish(self) -> None:
        if self._finished:
            return
        self._finished = True
        # Whatever else is left in its process group goes with it.
        self.signal(signal.SIGKILL)
        self._copier.join(timeout=2.0)
        ended = describe_exit(self.popen.returncode)
        self._log.write(f"==== {time.strftime('%F %T')} {ended}\n".encode())
        self._log.close()

    def signal(self, signum: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, signum)

    def last_words(self) -> str:
        """The last non-empty output line, for error messages."""
        for text in reversed(self.tail):
            if text.strip():
                return text.strip()
        return "(no output)"


def stop_all(children: Iterable[Child], stop_timeout: float, kill_timeout: float) -> None:
    """SIGINT every child, SIGTERM those still running after ``stop_timeout`` s, then SIGKILL
    after ``kill_timeout`` s more; returns when every one has ended."""
    running = [c for c in children if c.poll() is None]
    for signum, timeout in (
        (signal.SIGINT, stop_timeout),
        (signal.SIGTERM, kill_timeout),
        (signal.SIGKILL, 10.0),
    ):
        if not running:
            return
        for child in running:
            child.signal(signum)
        deadline = time.monotonic() + timeout
        while running and time.monotonic() < deadline:
            time.sleep(0.02)
            running = [c for c in running if c.poll() is None]
