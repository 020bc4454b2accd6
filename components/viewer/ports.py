"""The viewer's ports: what a port already taken looks like to the user."""

from __future__ import annotations


class PortInUseError(OSError):
    """A port the viewer needs is taken (or cannot be bound); the message is the one line
    ``aicub view`` prints."""
