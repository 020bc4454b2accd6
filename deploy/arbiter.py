"""Which controller commands which part: claims, handover and swap (a controller manager in the
ros2_control sense, apart from the supervisor that keeps the processes).

Claims: a component with ``controls`` becomes the active source of those parts on the robot
server once it is live (part rpc ``set_active_source``), so the robot obeys it alone; the
claims are re-applied whenever a component (e.g. the robot server) comes back, and retried
for ``CLAIM_RETRY_S`` while the robot server is not answering yet.

Swap: another controller of a part is started, must publish its Belief (it has a state
estimate), then takes over with the robot's handover; the old one is stopped only after. If
anything fails, the old controller stays in charge and the error says why.

Swap on a tick: with the robot's clock in lockstep the arbiter pauses the clock, starts the
new controller (it joins the clock while the world stands still), sets the handover, and
steps the world itself until every part has switched: the new controller's first obeyed
command is of its first tick, the old one is obeyed up to then and never after, no tick is
missed, and the swap happens at the same sim time in every run. The old controller is
stopped with the world still paused; the clock runs on afterwards if it was running.

Everything runs on the supervisor's main thread: the arbiter starts and stops controllers
through the supervisor (:class:`Processes`), which starts every child from that thread.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

from deploy.units import StartError, Unit
from protocols import keys
from protocols.bus import Bus
from protocols.lockstep import ClockError, clock_call
from protocols.messages import Belief
from protocols.rpc import RpcError, encode_request
from protocols.services import SwapReply

log = logging.getLogger("aicub.arbiter")

#: How long the arbiter retries claiming a part whose robot server is not answering yet.
CLAIM_RETRY_S = 10.0
#: How long a swap waits for the new controller's first command on every part.
HANDOVER_TIMEOUT_S = 3.0
#: Lockstep: the sim time a swap steps through at most, and how much at a time (a controller
#: period: its first command is applied within one period and the command latency).
HANDOVER_SIM_S = 1.0
HANDOVER_STEP_S = 0.02


class Processes(Protocol):
    """What the arbiter needs of the supervisor."""

    units: dict[str, Unit]

    def start(self, unit: Unit) -> None:
        """Start a unit and wait until it is live; raises StartError naming it."""

    def stop(self, unit: Unit) -> None:
        """Stop a unit for good (no restart)."""

    def wait_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Supervise (restarts, liveliness, requests) until ``done()`` or ``timeout`` s."""

    def call_soon(self, job: Callable[[], None]) -> None:
        """Run ``job`` on the supervisor's thread (from any thread)."""


class Arbiter:
    """Keeps every part's active source: the component in charge of it."""

    def __init__(self, processes: Processes, deployment: str, robot: str) -> None:
        self.processes = processes
        self.deployment = deployment  # named in its replies
        self.robot = robot
        self.bus: Bus | None = None  # the supervisor's, once it is on the router
        self.in_charge: dict[str, str] = {}  # part → component that is its active source
        self.pending_claims: dict[str, float] = {}  # part → give-up time
        self._last_claim_try = 0.0

    # --- claims ----------------------------------------------------------------------------

    def started(self, component: Unit) -> None:
        """``component`` was started and is live: it takes the parts nobody holds, and every
        claim is re-applied."""
        assert component.spec is not None
        for part in component.spec.controls:
            self.in_charge.setdefault(part, component.name)
        self.claim_all()

    def parts_of(self, component: str) -> list[str]:
        return [part for part, name in self.in_charge.items() if name == component]

    def claim_all(self) -> None:
        """(Re)apply every part's active source, e.g. after the robot server came back."""
        deadline = time.monotonic() + CLAIM_RETRY_S
        for part, name in self.in_charge.items():
            if self.processes.units[name].state == "running":
                self.pending_claims[part] = deadline
        self.retry_claims(time.monotonic())

    def retry_claims_due(self, now: float) -> None:
        """Retry the claims still pending, at most every half second."""
        if self.pending_claims and now - self._last_claim_try > 0.5:
            self.retry_claims(now)

    def retry_claims(self, now: float) -> None:
        self._last_claim_try = now
        for part, give_up in list(self.pending_claims.items()):
            name = self.in_charge[part]
            try:
                self._set_active_source(part, name, timeout=0.5)
            except RpcError as exc:
                if now > give_up:
                    del self.pending_claims[part]
                    log.error("could not make %s the active source of %s: %s", name, part, exc)
                continue
            del self.pending_claims[part]
            log.info("%s is the active source of %s", name, part)

    # --- swap ------------------------------------------------------------------------------

    def swap(self, part: str, kind: str) -> SwapReply:
        """Hand ``part`` (and every other part the new controller commands) to the
        controller of ``kind`` (a ``controller`` label or a component name).

        The new controller is started and must be live and publishing its Belief (it has a
        state estimate) before the robot's active source changes; the old one is stopped
        only after. If the new one fails, the old one stays in charge and the error says why.
        """
        assert self.bus is not None
        units = self.processes.units
        candidates = [
            u
            for u in units.values()
            if u.spec and part in u.spec.controls and kind in (u.spec.controller, u.name)
        ]
        if not candidates:
            kinds = sorted(
                {
                    u.spec.controller or u.name
                    for u in units.values()
                    if u.spec and part in u.spec.controls
                }
            )
            raise RpcError(f"no controller {kind!r} for {part} (this deployment has: {kinds})")
        new = candidates[0]
        assert new.spec is not None
        old = units.get(self.in_charge.get(part, ""))
        if old is new:
            raise RpcError(f"{new.name} is already in charge of {part}")
        if old is not None and old.spec is not None:
            left = [p for p in old.spec.controls if p not in new.spec.controls]
            if left:
                raise RpcError(
                    f"{new.name} does not command {left}: {old.name} would leave "
                    "them without a controller"
                )
        if self._lockstep():
            return self._swap_on_a_tick(part, old, new)
        t0 = time.monotonic()
        # Set on the supervisor's thread: the event wakes its wait at once.
        seen = threading.Event()
        belief = self.bus.subscribe(
            keys.belief(new.name), Belief, lambda _k, _m: self.processes.call_soon(seen.set)
        )
        try:
            self._start_new(new, old)
            live = time.monotonic()
            seen.clear()
            if not self.processes.wait_until(
                lambda: seen.is_set() or new.state != "running", new.start_timeout_s
            ):
                self.processes.stop(new)
                raise RpcError(
                    f"{_kept(old)}: {new.name} published no belief "
                    f"(state estimate) on {keys.belief(new.name)} within "
                    f"{new.start_timeout_s:g} s"
                )
            if new.state != "running":
                why = new.why()
                self.processes.stop(new)
                raise RpcError(f"{_kept(old)}: {new.name} died: {why}")
        finally:
            belief.undeclare()
        ready = time.monotonic()
        switched = self._hand_over(list(new.spec.controls), old, new, self._wait_switched)
        handed = time.monotonic()
        if old is not None:
            self.processes.stop(old)
        return self._swapped(part, old, new, switched, t0, live, ready, handed)

    def _swapped(
        self,
        part: str,
        old: Unit | None,
        new: Unit,
        switched: list[str],
        t0: float,
        live: float,
        ready: float,
        handed: float,
    ) -> SwapReply:
        """Log a swap done and its reply (wall times: started, live, estimate, handed over)."""
        log.info(
            "swap %s: %s → %s (start %.2f s, estimate %.2f s, handover %.3f s)",
            part,
            old.name if old else None,
            new.name,
            live - t0,
            ready - live,
            handed - ready,
        )
        return SwapReply(
            deployment=self.deployment,
            previous=old.name if old else None,
            to=new.name,
            parts=switched,
            start_s=live - t0,
            estimate_s=ready - live,
            handover_s=handed - ready,
            stop_old_s=time.monotonic() - handed,
        )

    def _start_new(self, new: Unit, old: Unit | None) -> None:
        """Start the new controller unless it runs already; RpcError (the old one kept) if it
        does not come up."""
        if new.child is None:
            try:
                self.processes.start(new)
            except StartError as exc:
                raise RpcError(f"{_kept(old)}: {exc}") from None

    def _lockstep(self) -> bool:
        assert self.bus is not None
        try:
            return clock_call(self.bus, "status", timeout=2.0)["mode"] == "lockstep"
        except ClockError:  # no robot answering: the realtime path says what is missing
            return False

    def _swap_on_a_tick(self, part: str, old: Unit | None, new: Unit) -> SwapReply:
        """:meth:`swap` with the lockstep clock paused and stepped by the arbiter (see the
        module docstring)."""
        assert self.bus is not None and new.spec is not None
        t0 = time.monotonic()
        was_paused = clock_call(self.bus, "pause")["paused_before"]
        try:
            self._start_new(new, old)
            live = time.monotonic()
            # No belief to wait for: the world stands still, and the handover itself proves
            # the new controller commands.
            switched = self._hand_over(list(new.spec.controls), old, new, self._step_until_switched)
            handed = time.monotonic()
            if old is not None:
                self.processes.stop(old)
        finally:
            if not was_paused:
                clock_call(self.bus, "resume")
        return self._swapped(part, old, new, switched, t0, live, live, handed)

    def _step_until_switched(
        self, parts: list[str], source: str, timeout: float = HANDOVER_SIM_S
    ) -> dict[str, str | None]:
        """Step the paused world a controller period at a time until ``source`` is active on
        every part (each step waits until every participant finished the instant reached, so
        what the parts say then is the same in every run); part → error (None: switched)."""
        assert self.bus is not None
        waiting = set(parts)
        for _ in range(round(timeout / HANDOVER_STEP_S)):
            clock_call(self.bus, "step", seconds=HANDOVER_STEP_S, wait=True, timeout=30.0)
            for p in sorted(waiting):
                info = self.bus.call(
                    keys.part_rpc(self.robot, p), encode_request("info", log=0), timeout=5.0
                )
                if info.get("active_source") == source:
                    waiting.discard(p)
            if not waiting:
                break
        return {
            p: f"{source} sent no command to {p} within {timeout:g} s of sim time"
            if p in waiting
            else None
            for p in parts
        }

    def _hand_over(
        self,
        parts: list[str],
        old: Unit | None,
        new: Unit,
        wait_switched: Callable[[list[str], str], dict[str, str | None]],
    ) -> list[str]:
        """Make ``new`` the active source of ``parts`` with the robot's handover: the old
        controller stays obeyed until the new one's first command, which switches the part
        (``set_active_source`` with ``handover``), so the handover adds no gap beyond the
        old controller's own command interval and no period obeys both. Waits until every
        part has switched. If a part refuses, or the new controller never commands it, the
        parts are given back to the old controller and RpcError says why.
        """
        errors = self._set_active_sources(parts, new.name, handover=True)
        if all(e is None for e in errors.values()):
            errors = wait_switched(parts, new.name)
        switched = [p for p in parts if errors[p] is None]
        for p in switched:
            self.in_charge[p] = new.name
        refused = {p: e for p, e in errors.items() if e is not None}
        if refused:
            for p in parts:  # the old one back in charge, and no handover left pending
                self._restore(p, old)
            self.processes.stop(new)
            detail = "; ".join(f"{p}: {e}" for p, e in refused.items())
            raise RpcError(f"{_kept(old)}: set_active_source failed: {detail}")
        return switched

    def _set_active_sources(
        self, parts: list[str], source: str, handover: bool = False
    ) -> dict[str, str | None]:
        """Send ``set_active_source`` to every part at once; part → error (None: done)."""
        assert self.bus is not None
        payload = encode_request("set_active_source", source=source, handover=handover)
        rpc = {p: keys.part_rpc(self.robot, p) for p in parts}
        outcomes = self.bus.call_each({rpc[p]: payload for p in parts})
        return {
            p: str(outcomes[rpc[p]]) if isinstance(outcomes[rpc[p]], RpcError) else None
            for p in parts
        }

    def _wait_switched(
        self, parts: list[str], source: str, timeout: float = HANDOVER_TIMEOUT_S
    ) -> dict[str, str | None]:
        """Poll the parts until ``source`` is active on each; part → error (None: switched)."""
        assert self.bus is not None
        deadline = time.monotonic() + timeout
        waiting = set(parts)
        while waiting and time.monotonic() < deadline:
            for p in sorted(waiting):
                try:
                    info = self.bus.call(
                        keys.part_rpc(self.robot, p), encode_request("info", log=0), timeout=1.0
                    )
                except RpcError:
                    continue
                if info.get("active_source") == source:
                    waiting.discard(p)
            if waiting:
                time.sleep(0.01)
        return {
            p: f"{source} sent no command to {p} within {timeout:.0f} s" if p in waiting else None
            for p in parts
        }

    def _set_active_source(self, part: str, source: str, timeout: float = 2.0) -> dict[str, Any]:
        assert self.bus is not None
        key = keys.part_rpc(self.robot, part)
        return self.bus.call(key, encode_request("set_active_source", source=source), timeout)

    def _restore(self, part: str, old: Unit | None) -> None:
        self.in_charge.pop(part, None)
        if old is None:
            return
        self.in_charge[part] = old.name
        try:
            self._set_active_source(part, old.name)
        except RpcError as exc:
            log.error("could not give %s back to %s: %s", part, old.name, exc)


def _kept(old: Unit | None) -> str:
    return f"swap aborted, {old.name} stays in charge" if old else "swap aborted"
