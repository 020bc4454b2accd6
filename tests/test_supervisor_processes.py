"""The supervisor's child processes (deploy.processes): stopping escalates SIGINT → SIGTERM →
SIGKILL, and a child whose parent is already gone does not run."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from deploy.processes import EXIT_ORPHANED, Child, Console, stop_all

#: A child that ignores the given signals, says so, then sleeps.
STUBBORN = """
import signal, time
for name in {ignored!r}:
    signal.signal(getattr(signal, name), signal.SIG_IGN)
print("ready", flush=True)
time.sleep(120)
"""


def start(tmp_path: Path, name: str, ignored: tuple[str, ...]) -> Child:
    argv = [sys.executable, "-c", STUBBORN.format(ignored=ignored)]
    child = Child(name, argv, {}, tmp_path / f"{name}.log", Console(quiet=True))
    deadline = time.monotonic() + 30.0
    while "ready" not in child.tail:  # its handlers are in place
        assert child.poll() is None and time.monotonic() < deadline, list(child.tail)
        time.sleep(0.02)
    return child


def test_stopping_escalates_from_sigint_to_sigterm_to_sigkill(tmp_path):
    polite = start(tmp_path, "polite", ())
    deaf_to_int = start(tmp_path, "deaf_to_int", ("SIGINT",))
    deaf_to_both = start(tmp_path, "deaf_to_both", ("SIGINT", "SIGTERM"))
    t0 = time.monotonic()
    stop_all([polite, deaf_to_int, deaf_to_both], stop_timeout=0.5, kill_timeout=0.5)
    took = time.monotonic() - t0
    codes = [c.popen.returncode for c in (polite, deaf_to_int, deaf_to_both)]
    # Python turns an unhandled SIGINT into KeyboardInterrupt and exits by SIGINT.
    assert codes == [-2, -15, -9]
    assert took >= 1.0  # both waits ran out before the SIGKILL
    log = (tmp_path / "deaf_to_both.log").read_text()
    assert log.rstrip().endswith("killed by SIGKILL")


def test_a_child_whose_parent_is_gone_exits_before_running():
    """The parent may die between the fork and the child's prctl(PR_SET_PDEATHSIG): the
    death signal would then never come. The child checks that its parent is the one that
    forked it (here, a pid that is not its parent stands for a dead one)."""
    probe = (
        "from deploy.processes import death_signal_setter\n"
        "death_signal_setter(parent=1)()\n"
        "print('ran')\n"
    )
    ran = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert ran.returncode == EXIT_ORPHANED and "ran" not in ran.stdout
    probe = probe.replace("parent=1", "parent=__import__('os').getppid()")
    ran = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert ran.returncode == 0 and "ran" in ran.stdout, ran.stderr
