"""What the supervisor and the arbiter both speak of: a supervised process and its failure to
start."""

from __future__ import annotations

from dataclasses import dataclass, field

from deploy.deployment import Component, RestartPolicy
from deploy.processes import Child
from protocols.services import UnitState, UnitStatus


class StartError(RuntimeError):
    """A component that did not come up; the message names it and says why."""


@dataclass
class Unit:
    """A supervised process (the router or a component) and what the supervisor knows of it."""

    name: str
    policy: RestartPolicy
    start_timeout_s: float
    spec: Component | None = None  # None: the router
    state: UnitState = "stopped"
    wanted: bool = False
    child: Child | None = None
    restart_times: list[float] = field(default_factory=list)
    restarts: int = 0
    next_start: float | None = None
    alive: bool = False
    token_lost_at: float | None = None
    last_exit: str | None = None
    failure: str | None = None

    def status(self, now: float) -> UnitStatus:
        child = self.child
        return UnitStatus(
            name=self.name,
            state=self.state,
            pid=child.pid if child else None,
            alive=self.alive if self.spec else None,
            restarts=self.restarts,
            uptime_s=round(now - child.started, 3) if child else None,
            last_exit=self.last_exit,
            failure=self.failure,
            controls=list(self.spec.controls) if self.spec else [],
            controller=self.spec.controller if self.spec else None,
        )

    def why(self) -> str:
        """What went wrong, with the process's last line of output."""
        return self.failure or self.last_exit or self.state
