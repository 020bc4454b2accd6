"""A deployment brought up through the supervisor for one experiment run, and the bus to drive it.

An experiment writes a deployment file into its output folder (router on a free loopback
port, the components and their arguments), starts ``aicub up`` on it (:class:`Deployed`),
waits until the supervisor reports every component live, then drives the world and the
controllers over the bus. Closing stops the supervisor with SIGINT (which stops every
component and finishes the record) and waits for it.

In lockstep (``clock="lockstep"``) the robot starts paused, every component of the loop takes
part in its clock, and so does the experiment itself (``experiment``, λ = 0): once the
deployment is up it joins and resumes the clock, and from then on the world moves only as
its :class:`~experiments.watch.Watcher` lets it, so that the experiment acts at exact sim
times and the run is the same on any machine.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from components.recorder.process import status_key
from deploy.control import request
from deploy.harness import ComponentSpec, Deployed, StackError, free_port, write_deployment
from experiments.clocking import Pace
from experiments.watch import Watcher
from protocols import keys
from protocols.lockstep import EXPERIMENT_MEMBER, VISION_MEMBER, Hold, Participant, clock_call
from protocols.messages import ExperimentEvent, Message, Target
from protocols.rpc import RpcError, encode_request

#: How long the whole deployment may take to come up on a loaded 2-core machine.
START_TIMEOUT_S = 120.0
#: The experiment's instants on the lockstep clock: every joint state (10 ms).
DRIVER_PERIOD = 0.01
STATE_KEYS = f"{keys.DEFAULT_ROBOT}/*/state"


def in_lockstep(spec: ComponentSpec) -> ComponentSpec:
    """The robot server of ``spec`` with a lockstep clock, paused until the experiment has
    joined it (the loop's components then take part: ``deploy.deployment``)."""
    if spec.command != "sim":
        return spec
    return replace(
        spec, args=[*spec.args, "--paused"], settings={**spec.settings, "clock": "lockstep"}
    )


#: Wall seconds the experiment may hold the world at an instant before the robot lets it go:
#: it holds it while it stops, resets and starts components through the supervisor, which
#: takes seconds on a loaded machine (the robot's 2 s default then let it go, and the world
#: ran on without it).
DRIVER_HANG_TIMEOUT_S = 60.0


class RunningStack(Deployed):
    """An experiment's deployment under ``aicub up``, in ``out_dir``; use as a context manager."""

    def __init__(
        self,
        name: str,
        components: Sequence[ComponentSpec],
        out_dir: Path,
        run_id: str,
        quiet: bool = True,
        clock: str = "realtime",
        links: str = "direct",
    ) -> None:
        """``links``: the deployment's ``[router] links`` (routed: every message through the
        router, for comparison)."""
        self.clock = clock
        if clock == "lockstep":
            components = [in_lockstep(spec) for spec in components]
        port = free_port()
        deployment = write_deployment(
            out_dir / f"{run_id}.toml",
            name,
            components,
            router={"listen": [f"tcp/127.0.0.1:{port}"], "lease_ms": 2000, "links": links},
            defaults={"start_timeout_s": 90.0, "max_restarts": 3, "restart_window_s": 60.0},
        )
        console = out_dir / f"{run_id}.console.log"
        # With direct links the experiment drives the robot as a peer of the components (one
        # host, no security), so that its targets and its lockstep answers cross no router.
        super().__init__(
            deployment,
            out_dir,
            run_id,
            console,
            port=port,
            quiet=quiet,
            login={"direct": links == "direct"},
        )
        self._seq = 0
        #: Messages this stack published, per key (to check that the recorder has them all).
        self.published: dict[str, int] = {}
        #: The experiment's hold on the lockstep clock (None in realtime).
        self.hold: Hold | None = None
        self._watcher: Watcher | None = None
        self._started: tuple[float, float] | None = None  # (wall, sim) when driving began
        #: The run's clock and real-time factor, once :meth:`end_of_run` measured them.
        self.pace: Pace | None = None

    def wait_up(self, timeout: float = START_TIMEOUT_S) -> dict[str, Any]:
        """Wait until the supervisor reports every autostarted component running; in
        lockstep, join the clock and let it run."""
        status = super().wait_up(timeout)
        bad = [u for u in status["units"] if u["state"] in ("failed", "exited")]
        if bad:
            raise StackError(f"components failed: {bad}")
        if self.clock == "lockstep":
            member = Participant(
                self.bus(),
                EXPERIMENT_MEMBER,
                0.0,
                period=DRIVER_PERIOD,
                keys=(STATE_KEYS,),
                hang_timeout=DRIVER_HANG_TIMEOUT_S,
                reads=(VISION_MEMBER,),
            )
            member.join()
            self.hold = Hold(member, lambda: False)
            clock_call(self.bus(), "resume")
        return status

    def watcher(self) -> Watcher:
        """What the experiment sees of the robot; in lockstep it holds the world."""
        self._watcher = Watcher(self.bus(), hold=self.hold)
        self._started = (time.monotonic(), self._watcher.wait_sim(0.0))
        return self._watcher

    def end_of_run(self) -> None:
        """Measure the pace since :meth:`watcher` (:attr:`pace`) and, in lockstep, keep the
        world where the experiment holds it until the deployment stops, so that the record
        ends at the same instant in every run."""
        if self._watcher is not None and self._started is not None:
            wall0, sim0 = self._started
            self.pace = Pace(self.clock, self._watcher.t - sim0, time.monotonic() - wall0)
        if self.hold is not None:
            self.hold.stop_here()

    def swap(self, part: str, controller: str) -> dict[str, Any]:
        """The supervisor's swap of ``part`` to ``controller``; in lockstep with the clock
        paused where it is held, the arbiter stepping the world through the handover."""
        if self.hold is None:
            return self.supervisor("swap", part=part, controller=controller)
        return self.hold.paused_while(
            lambda: self.supervisor("swap", part=part, controller=controller)
        )

    @property
    def record(self) -> Path:
        return self.run_dir / "record.mcap"

    # --- driving ---------------------------------------------------------------------------

    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def world(self, op: str, **args: Any) -> dict[str, Any]:
        """A world rpc request (``set_object``, ``set_marker_offset``, ``reset``, …)."""
        return self.bus().call(
            keys.world_rpc(keys.DEFAULT_ROBOT), encode_request(op, **args), timeout=5.0
        )

    def part(self, part: str, op: str, **args: Any) -> dict[str, Any]:
        return self.bus().call(
            keys.part_rpc(keys.DEFAULT_ROBOT, part), encode_request(op, **args), timeout=5.0
        )

    def recorder_status(self, name: str = "recorder") -> dict[str, Any]:
        """The recorder's ``status``: files, messages received and written, counts per key."""
        return self.bus().call(status_key(name), encode_request("status"), timeout=5.0)

    def supervisor(self, op: str, **args: Any) -> dict[str, Any]:
        answers = request(self.bus(), op, self.name, timeout=60.0, **args)
        if not answers:
            raise StackError(f"supervisor did not answer {op}")
        if not answers[0]["ok"]:
            raise RpcError(answers[0]["error"])
        return answers[0]

    def publish(self, key: str, message: Message) -> None:
        self.bus().publish(key, message)
        self.published[key] = self.published.get(key, 0) + 1

    def target(
        self,
        controller: str,
        t: float,
        space: str,
        position: Sequence[float],
        duration: float | None = None,
    ) -> None:
        self.publish(
            keys.target(controller),
            Target(
                t=t,
                seq=self.next_seq(),
                space=space,
                position=[float(x) for x in position],
                duration=duration,
            ),
        )

    def event(self, experiment: str, t: float, kind: str, **fields: Any) -> None:
        self.publish(
            keys.experiment_events(experiment),
            ExperimentEvent(t=t, seq=self.next_seq(), experiment=experiment, kind=kind, **fields),
        )

    def subscribe(self, key: str, message_type: type, callback: Callable[[str, Any], None]):
        return self.bus().subscribe(key, message_type, callback)
