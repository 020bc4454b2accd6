"""Terminal keys for a replay run in a terminal: space pauses/resumes, ``s`` steps, ``q`` quits.

Only when stdin is a terminal; the terminal is put in cbreak mode (keys without Enter, no echo)
and restored on the way out.
"""

from __future__ import annotations

import contextlib
import select
import sys
import termios
import threading
import tty

from components.replay.player import Player

HELP = "keys: space pause/resume, s step, q quit"


def watch_keys(player: Player, stop: threading.Event) -> threading.Thread | None:
    """Start a thread that maps keys to player controls; None when stdin is no terminal."""
    if not sys.stdin.isatty():
        return None
    thread = threading.Thread(target=_loop, args=(player, stop), name="replay-keys", daemon=True)
    thread.start()
    return thread


def _loop(player: Player, stop: threading.Event) -> None:
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        print(HELP, file=sys.stderr)
        while not stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            key = sys.stdin.read(1)
            if key == " ":
                player.toggle()
                print("paused" if player.paused else "playing", file=sys.stderr)
            elif key in ("s", "."):
                player.step()
            elif key in ("q", "\x04"):
                stop.set()
    finally:
        with contextlib.suppress(termios.error):
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)
