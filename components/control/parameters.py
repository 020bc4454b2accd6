"""A controller's runtime parameters: what it declares, and how a change reaches its tick.

A controller may declare parameters a person changes while it runs (``aicub param``), with
two methods; a controller without them has none (the shell then serves an empty list):

- ``parameters() -> list[Parameter]``: each one's current value, unit, description and range
  (:class:`protocols.services.Parameter`; values are numbers);
- ``set_parameter(name, value)``: use ``value`` from the next update on. It is only called
  from the loop's thread, between two updates, with a value already checked against the
  declared range.

The shell (:mod:`components.control.loop`) answers ``controllers/<name>/params``
(:data:`protocols.services.PARAMS`: ``list``, ``get``, ``set``) through a
:class:`ParameterServer`. A ``set`` is checked when it arrives (a declared name, a number in
range; anything else is refused and changes nothing) and queued; the loop applies what is
queued just before a tick's update, so a change takes effect at one tick: the first the loop
handles after the request was accepted, or with ``at`` the first at or after that sim time.
Each change is logged and published as a :class:`protocols.messages.ParameterChange`
stamped with that tick's time, so the record says when it applied.

In lockstep, which tick comes first after a request depends on when the request arrived:
a change meant to be reproducible names its tick's sim time with ``at`` (or is sent while
the clock is paused).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from protocols.codec import ProtocolError
from protocols.messages import ParameterChange
from protocols.rpc import Request
from protocols.services import (
    PARAMS,
    Parameter,
    ParamGet,
    ParamGetReply,
    ParamList,
    ParamListReply,
    ParamSet,
    ParamSetReply,
)

log = logging.getLogger("aicub.control")

#: Sim seconds of rounding within which a tick counts as at ``at``.
AT_TOLERANCE = 1e-9


@runtime_checkable
class Tunable(Protocol):
    """A controller with runtime parameters (the optional part of the controller interface)."""

    def parameters(self) -> list[Parameter]: ...

    def set_parameter(self, name: str, value: float) -> None: ...


def check_value(parameter: Parameter, value: float) -> None:
    """Raise ProtocolError unless ``value`` is within the parameter's range."""
    low, high = parameter.minimum, parameter.maximum
    too_low = low is not None and (value <= low if parameter.above else value < low)
    too_high = high is not None and value > high
    if too_low or too_high:
        raise ProtocolError(
            f"value: {parameter.name} must be {parameter.range_text()} "
            f"({parameter.unit}), got {value:g}"
        )


@dataclass(frozen=True)
class _Pending:
    name: str
    value: float
    at: float | None


class ParameterServer:
    """The parameters of ``controller`` (component ``name``) over rpc, changes queued until
    the loop applies them at a tick (:meth:`apply_due`)."""

    def __init__(self, controller: object, name: str) -> None:
        self.controller = controller if isinstance(controller, Tunable) else None
        self.name = name
        self._lock = threading.Lock()
        self._pending: list[_Pending] = []
        self._last_tick: float | None = None
        self._seq = 0

    def declared(self) -> dict[str, Parameter]:
        return {} if self.controller is None else {p.name: p for p in self.controller.parameters()}

    def handle(self, request: Request) -> dict[str, Any]:
        """Answer one request of :data:`protocols.services.PARAMS`; raises ProtocolError."""
        with self._lock:
            declared = self.declared()
            match PARAMS.parse(request):
                case ParamList():
                    return ParamListReply(self.name, list(declared.values())).to_dict()
                case ParamGet(name=name):
                    parameter = self._known(declared, name)
                    pending = [p.value for p in self._pending if p.name == name]
                    return ParamGetReply(self.name, parameter, pending).to_dict()
                case ParamSet(name=name, value=value, at=at):
                    parameter = self._known(declared, name)
                    check_value(parameter, value)
                    if at is not None and self._last_tick is not None and at < self._last_tick:
                        raise ProtocolError(
                            f"at: {at:g} s has passed ({self.name}'s last tick was at "
                            f"{self._last_tick:g} s)"
                        )
                    previous = [p.value for p in self._pending if p.name == name]
                    self._pending.append(_Pending(name, value, at))
                    reply = ParamSetReply(
                        self.name,
                        name,
                        value,
                        previous[-1] if previous else parameter.value,
                        self._last_tick,
                        at,
                    )
                    return reply.to_dict()
        raise AssertionError(f"{request.op} is declared but not served")

    def _known(self, declared: dict[str, Parameter], name: str) -> Parameter:
        if name not in declared:
            known = ", ".join(declared) or "none"
            raise ProtocolError(f"name: {self.name} has no parameter {name!r} (it has: {known})")
        return declared[name]

    def apply_due(self, t: float) -> list[ParameterChange]:
        """Apply the changes due at the tick at sim time ``t`` (before its update), in the
        order they were accepted; each one's ParameterChange (``seq`` numbered here)."""
        with self._lock:
            self._last_tick = t
            due: list[_Pending] = []
            waiting: list[_Pending] = []
            for pending in self._pending:
                is_due = pending.at is None or pending.at <= t + AT_TOLERANCE
                (due if is_due else waiting).append(pending)
            if not due or self.controller is None:
                return []
            self._pending = waiting
            changes = []
            for change in due:
                previous = self.declared()[change.name].value
                try:
                    self.controller.set_parameter(change.name, change.value)
                except Exception:  # any controller's code: its tick goes on with the old value
                    log.exception(
                        "parameter %s: the controller refused %g", change.name, change.value
                    )
                    continue
                self._seq += 1
                changes.append(
                    ParameterChange(
                        t=t,
                        seq=self._seq,
                        controller=self.name,
                        name=change.name,
                        value=change.value,
                        previous=previous,
                    )
                )
                log.info(
                    "parameter %s: %g → %g from the tick at t=%.3f s",
                    change.name,
                    previous,
                    change.value,
                    t,
                )
            return changes
