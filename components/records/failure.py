"""How the record tools (``aicub info``, ``plot``, ``video``, ``export``) fail: one line on
stderr naming what was wrong and exit status 1, never a traceback, whatever the record holds.

A missing, unreadable or damaged file is an :class:`OSError` or :class:`ValueError` whose
message names the file and the problem. Anything else is a bug of the tool meeting data it
did not expect: it is said as such, with the exception's type, so that it can be reported.
"""

from __future__ import annotations

import sys


def report(program: str, exc: Exception) -> int:
    """Print why ``program`` failed (see the module docstring); returns the exit status 1."""
    if isinstance(exc, (OSError, ValueError)):
        print(f"{program}: {exc}", file=sys.stderr)
    else:
        print(
            f"{program}: unexpected {type(exc).__name__}: {exc} "
            "(a bug of this tool: please report it with the record)",
            file=sys.stderr,
        )
    return 1
