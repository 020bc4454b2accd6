"""A network namespace linked to the test's by a veth pair: another "machine" on a cable.

    with Netns.create("robot") as ns:     # 10.200.<k>.1 here, 10.200.<k>.2 in the namespace
        ns.run([...])                     # a process inside it
        ns.cut(); ...; ns.restore()       # pull the cable out and plug it back

Only the namespace's own addresses (10.200.0.0/16, a block nothing else uses) are touched.
Needs root (``ip netns add``); :func:`unavailable` says why not when it cannot work here.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def unavailable() -> str | None:
    """Why network namespaces cannot be used here, or None when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"aicub-probe-{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except (OSError, subprocess.CalledProcessError) as exc:
        detail = getattr(exc, "stderr", "") or str(exc)
        return f"'ip netns add' is not allowed here: {detail.strip()}"
    _ip("netns", "del", probe)
    return None


@dataclass
class Netns:
    """One namespace and its veth link; ``host``/``peer`` are the two ends' addresses."""

    name: str
    host_if: str
    host: str
    peer: str

    @classmethod
    def create(cls, role: str) -> Netns:
        k = os.getpid() % 250 + 1  # one /30 per test process, inside 10.200.0.0/16
        ns = cls(f"aicub-{role}-{os.getpid()}", f"aicub{os.getpid() % 100000}", "", "")
        ns.host, ns.peer = f"10.200.{k}.1", f"10.200.{k}.2"
        peer_if = f"{ns.host_if}p"
        _ip("netns", "add", ns.name)
        try:
            _ip("link", "add", ns.host_if, "type", "veth", "peer", "name", peer_if)
            _ip("link", "set", peer_if, "netns", ns.name)
            _ip("addr", "add", f"{ns.host}/30", "dev", ns.host_if)
            _ip("link", "set", ns.host_if, "up")
            _ip("-n", ns.name, "addr", "add", f"{ns.peer}/30", "dev", peer_if)
            _ip("-n", ns.name, "link", "set", peer_if, "up")
            _ip("-n", ns.name, "link", "set", "lo", "up")
        except BaseException:
            ns.delete()
            raise
        return ns

    def __enter__(self) -> Netns:
        return self

    def __exit__(self, *exc: object) -> None:
        self.delete()

    def run(self, argv: Sequence[str], log: Path, cwd: Path) -> subprocess.Popen:
        """Start ``argv`` inside the namespace (``ip netns exec`` execs it: same pid)."""
        out = open(log, "wb")  # noqa: SIM115 - closed with the process
        return subprocess.Popen(
            ["ip", "netns", "exec", self.name, *argv],
            cwd=cwd,
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
            start_new_session=True,
        )

    def cut(self) -> None:
        """Pull the cable: the host end goes down, packets either way are lost."""
        _ip("link", "set", self.host_if, "down")

    def restore(self) -> None:
        _ip("link", "set", self.host_if, "up")

    def delete(self) -> None:
        """Remove the namespace (its veth end, and with it the pair, goes too)."""
        subprocess.run(["ip", "link", "del", self.host_if], capture_output=True)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)
