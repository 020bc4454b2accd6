"""Passwords in files only the owner can read, never on a command line.

A process's argv (``ps``, ``/proc/<pid>/cmdline``) is readable by every local user, so a
component gets its zenoh password as ``--password-file FILE``: the supervisor writes one file
per component into the run's folder (mode 0600 in a 0700 folder) and removes them at stop; a
person passes a file of their own, or is asked on the terminal. A secret file that others may
read (any group or other permission bit) is refused rather than used: a password that has
been readable is no longer a secret, and the refusal says how to fix it.
"""

from __future__ import annotations

import getpass
import os
import stat
import sys
from pathlib import Path

#: Permission bits a secret file must not have: readable, writable or executable by others.
LOOSE_BITS = stat.S_IRWXG | stat.S_IRWXO


class SecretFileError(ValueError):
    """A secret file that cannot be used; the message names the file and what is wrong."""


def loose_permissions(path: Path) -> str | None:
    """Why ``path``'s permissions make it no secret (None: only its owner may read it)."""
    mode = path.stat().st_mode
    if mode & LOOSE_BITS:
        return (
            f"{path} is readable by other users (mode {stat.S_IMODE(mode):04o}): chmod 600 {path}"
        )
    return None


def read_password_file(path: str | Path) -> str:
    """The password in ``path``: its text without the line break that ends it. Raises
    SecretFileError when the file is missing, others may read it, or it holds no password."""
    path = Path(path)
    try:
        problem = loose_permissions(path)
        text = path.read_text()
    except OSError as exc:
        raise SecretFileError(f"{path}: cannot read password file ({exc.strerror})") from None
    if problem is not None:
        raise SecretFileError(problem)
    password = text.removesuffix("\n").removesuffix("\r")
    if not password or "\n" in password:
        raise SecretFileError(f"{path}: expected the password alone on one line")
    return password


def write_secret_file(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` readable by its owner only (created 0600, so never readable
    by others even for an instant; an existing file is replaced; a missing folder is created
    0700)."""
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".new")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    tmp.replace(path)


def write_password_file(path: Path, password: str) -> None:
    """A password file :func:`read_password_file` reads back as ``password``."""
    write_secret_file(path, password + "\n")


def ask_password(user: str) -> str:
    """The password of ``user`` typed on the terminal; SecretFileError without a terminal."""
    if not sys.stdin.isatty():
        raise SecretFileError(
            f"no password for user {user!r}: give --password-file FILE (no terminal to ask on)"
        )
    return getpass.getpass(f"zenoh password for {user}: ")
