"""``aicub rerun RECORD COMPONENT``: run a component again on a lockstep record and compare.

    aicub rerun runs/prism-seed0/record.mcap arm_ai           # as the record's deployment ran it
    aicub rerun RECORD vision -- vision                        # or the command to run
    aicub rerun RECORD arm_ai --controller ik --out diff.json  # another controller
    aicub rerun RECORD arm_ai --set attractor_gain=2           # other parameters

It opens a private router, starts a fresh instance of the component there (with ``--clock
lockstep``) and acts as its robot clock: for every recorded tick the component took part in,
it publishes the recorded inputs due (:mod:`components.rerun.plan`), then the tick, and waits
for the component's done. A controller's parameter changes in the record (``aicub param
set``) are asked of it again before the first tick, each at the tick it took effect. Then it
compares what the component published with what it had
published in the record (:mod:`components.rerun.divergence`): the same component with the same
parameters gives the same bytes. It prints a table per output key and ``bit-identical: yes``
or ``no``; ``--out`` writes every differing message as JSON. Exit status: 0 when identical, or
when the re-run was asked to differ (``--controller``, ``--set``, a command of its own); 1
when an unchanged re-run diverged; 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import msgpack
import tomllib
import zenoh

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from components.records import failure
from components.records.layout import META_DEPLOYMENT
from components.records.reader import RawMessage, Recording
from components.rerun.divergence import KeyComparison, compare, differences
from components.rerun.plan import Plan, PlanError, is_output, make_plan
from deploy.deployment import CONTROL
from deploy.harness import aicub, free_port, stop_process
from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.codec import ProtocolError
from protocols.keys import clock_done, clock_rpc, clock_tick
from protocols.messages import ClockDone, ClockTick, ParameterChange
from protocols.rpc import Request, RpcError, encode_request
from protocols.services import CLOCK_RPC, ClockJoin, ClockLeave, ClockStatus

#: The producer name of everything the re-run publishes for the component.
PRODUCER = "rerun"
#: Commands that take ``--name`` (the clock member's name must be the recorded one).
NAMED_COMMANDS = ("arm", "head", CONTROL)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aicub rerun",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
    )
    parser.add_argument("record", type=Path, help="an MCAP record of a lockstep run")
    parser.add_argument("component", help="the clock member to re-run (e.g. arm_ai, vision)")
    parser.add_argument("--controller", help="run this controller instead (arm: ik, …)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="parameter override for the re-run (repeatable)",
    )
    parser.add_argument("--out", type=Path, help="write the differing messages here (JSON)")
    parser.add_argument(
        "--tick-timeout", type=float, default=30.0, help="wall seconds to wait for one done"
    )
    parser.add_argument("--robot", default=keys.DEFAULT_ROBOT, help="robot key prefix")
    parser.usage = "aicub rerun [options] RECORD COMPONENT [-- COMMAND [ARGS...]]"
    parser.epilog = (
        "After --: the aicub command and options to run (default: the record's deployment "
        "entry of COMPONENT).\n\n" + (parser.epilog or "")
    )
    return parser


def deployment_command(recording: Recording, component: str) -> list[str]:
    """The aicub command of ``component`` in the deployment stored in the record."""
    stored = recording.metadata().get(META_DEPLOYMENT)
    if stored is None:
        raise PlanError(
            "the record stores no deployment: give the command after --, e.g. "
            f"aicub rerun RECORD {component} -- arm --arm right"
        )
    entries = tomllib.loads(stored["content"]).get("component", [])
    for entry in entries:
        if entry.get("name") == component:
            return entry_command(entry)
    names = ", ".join(str(e.get("name")) for e in entries)
    raise PlanError(f"no component {component!r} in the record's deployment (it has {names})")


def entry_command(entry: dict[str, Any]) -> list[str]:
    """The aicub command of a deployment's ``[[component]]`` table (a controller class's is
    ``control MODULE:CLASS``); a program of one's own has none: PlanError."""
    name = str(entry.get("name"))
    args = [str(a).replace("{name}", name) for a in entry.get("args", [])]
    command = entry.get("command", CONTROL)
    if not isinstance(command, str):
        raise PlanError(f"{name} is a program of its own: give its command after --")
    if command == CONTROL:
        return [CONTROL, str(entry.get("controller")), *args]
    return [command, *args]


def component_argv(command: list[str], member: str, controller: str | None, sets: list[str]):
    argv = list(command)
    if controller is not None:
        argv += ["--controller", controller]
    for item in sets:
        argv += ["--set", item]
    if argv and argv[0] in NAMED_COMMANDS and "--name" not in argv:
        argv += ["--name", member]
    return argv


class Rerun:
    """The component's robot clock and inputs, on a private router."""

    def __init__(self, plan: Plan, robot: str, tick_timeout: float) -> None:
        self.plan = plan
        self.robot = robot
        self.tick_timeout = tick_timeout
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        options = BusOptions(connect=[], robot=robot)
        session = zenoh.open(options.zenoh_config(mode="router", listen=[self.endpoint]))
        self.bus = Bus(options, session)
        self.ledger = self.bus.lockstep(PRODUCER)
        self.joined: str | None = None
        self.dones: queue.SimpleQueue[ClockDone] = queue.SimpleQueue()
        self.outputs: dict[str, list[bytes]] = {key: [] for key in plan.output_keys}
        first = plan.instants[0].tick
        self._model = {
            "mode": "lockstep",
            "timestep": 0.001,
            "command_latency": first.command_latency,
            "observation_latency": first.observation_latency,
        }
        self._start_t = 0.0 if first.t > 0 else first.t - 1e-3

    def declare(self) -> None:
        self.bus.serve(clock_rpc(self.robot), self._clock_rpc)
        self.bus.subscribe(
            clock_done(self.robot, self.plan.member), ClockDone, lambda _k, d: self.dones.put(d)
        )
        output_keys = set(self.plan.output_keys)
        for key in self.plan.output_keys:

            def keep(sample: zenoh.Sample, key: str = key) -> None:
                attachment = sample.attachment
                if attachment is not None:
                    producer = msgpack.unpackb(attachment.to_bytes())[0]
                    if producer == PRODUCER:  # an input this re-run published
                        return
                payload = sample.payload.to_bytes()
                received = RawMessage(str(sample.key_expr), 0, 0, payload, "")
                if is_output(received, self.plan.member, output_keys):
                    self.outputs[key].append(payload)

            self.bus.subscribe_raw(key, keep)

    def _clock_rpc(self, request: Request) -> dict[str, Any]:
        match CLOCK_RPC.parse(request):
            case ClockStatus():
                return {"t": self._start_t, "paused": False, **self._model}
            case ClockJoin(name=name):
                if name != self.plan.member:
                    raise ProtocolError(f"join.name: only {self.plan.member} is re-run here")
                self.joined = name
                return {"t": self._start_t, "producers": [], "keys": [], "counts": []}
            case ClockLeave():
                return {"left": True}
        raise ProtocolError(f"op: {request.op!r} is not served by a re-run")

    def wait_joined(self, process: subprocess.Popen, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while self.joined is None:
            if process.poll() is not None:
                raise RuntimeError(f"the component exited with {process.returncode} before joining")
            if time.monotonic() > deadline:
                raise TimeoutError(f"the component did not join within {timeout:.0f} s")
            time.sleep(0.05)

    def retune(self) -> list[str]:
        """Ask the joined component for the parameter changes it made in the record, each at
        the tick it took effect; the refusals (e.g. by another ``--controller``)."""
        member = self.plan.member
        refused = []
        for payload in self.plan.outputs.get(keys.param_changes(member), []):
            change = ParameterChange.decode(payload)
            request = encode_request("set", name=change.name, value=change.value, at=change.t)
            try:
                self.bus.call(keys.params(member), request, timeout=10.0)
            except RpcError as exc:
                refused.append(f"{change.name} = {change.value:g} at t={change.t:.3f} s: {exc}")
        return refused

    def run(self, process: subprocess.Popen) -> None:
        """Every instant: its inputs, its tick, the component's done."""
        last: ClockDone | None = None
        for n, instant in enumerate(self.plan.instants, 1):
            for message in instant.inputs:
                self.bus.publish(message.key, message.payload)
            sent = self.ledger.sent()
            tick = instant.tick
            self.bus.publish(
                clock_tick(self.robot),
                ClockTick(
                    t=tick.t,
                    seq=n,
                    members=[self.plan.member],
                    due=[self.plan.member],
                    producers=[PRODUCER] * len(sent),
                    keys=sorted(sent),
                    counts=[sent[k] for k in sorted(sent)],
                    command_latency=tick.command_latency,
                    observation_latency=tick.observation_latency,
                ),
            )
            last = self._wait_done(tick.t, process)
        if last is not None:  # everything the component reported is here
            reported = dict(zip(last.keys, last.counts, strict=True))
            self.ledger.wait({(self.plan.member, k): c for k, c in reported.items()}, 10.0)

    def _wait_done(self, t: float, process: subprocess.Popen) -> ClockDone:
        deadline = time.monotonic() + self.tick_timeout
        while True:
            try:
                done = self.dones.get(timeout=0.2)
            except queue.Empty:
                if process.poll() is not None:
                    raise RuntimeError(
                        f"the component exited with {process.returncode} at t={t:.3f} s"
                    ) from None
                if time.monotonic() > deadline:
                    raise TimeoutError(
                        f"no done for t={t:.3f} s within {self.tick_timeout} s"
                    ) from None
                continue
            if abs(done.t - t) < 1e-9:
                return done

    def close(self) -> None:
        self.bus.close()


def format_table(comparisons: list[KeyComparison]) -> str:
    width = max([3, *(len(c.key) for c in comparisons)])
    lines = [f"  {'key':<{width}}  recorded  rerun  identical  largest difference"]
    for c in comparisons:
        if c.largest == 0:
            largest = "-"
        else:  # infinite: the messages differ in their fields, not only in numbers
            largest = "other fields" if math.isinf(c.largest) else f"{c.largest:.3g}"
        lines.append(
            f"  {c.key:<{width}}  {c.recorded:>8}  {c.rerun:>5}  {c.identical:>9}  {largest:>18}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else argv
    split = argv.index("--") if "--" in argv else len(argv)
    args = parser.parse_args(argv[:split])
    command = argv[split + 1 :]
    try:
        recording = Recording(args.record)
        plan = make_plan(recording.raw(), args.robot, args.component)
        command = command or deployment_command(recording, args.component)
    except PlanError as exc:
        parser.error(str(exc))
    except Exception as exc:  # any record: a one-line reason, never a traceback
        return failure.report("aicub rerun", exc)
    changed = args.controller is not None or bool(args.overrides)
    argv_run = component_argv(command, args.component, args.controller, args.overrides)
    rerun = Rerun(plan, args.robot, args.tick_timeout)
    rerun.declare()
    log_path = Path(os.environ.get("TMPDIR", "/tmp")) / f"aicub-rerun-{os.getpid()}.log"
    with open(log_path, "wb") as log:
        process = aicub(
            [*argv_run, "--clock", "lockstep", "--robot", args.robot, "--connect", rerun.endpoint],
            log,
        )
        try:
            started = time.monotonic()
            rerun.wait_joined(process)
            for refusal in rerun.retune():
                print(f"aicub rerun: the recorded parameter change {refusal}", file=sys.stderr)
            rerun.run(process)
            wall = time.monotonic() - started
        except (RuntimeError, TimeoutError) as exc:
            tail = log_path.read_text(errors="replace").splitlines()[-20:]
            print(f"aicub rerun: {exc}\n" + "\n".join(tail), file=sys.stderr)
            return 1
        finally:
            stop_process(process, signal.SIGTERM, 10.0)
            rerun.close()
    comparisons = compare(plan.outputs, rerun.outputs)
    identical = all(c.same for c in comparisons)
    ticks = len(plan.instants)
    print(
        f"rerun of {plan.member} on {args.record}: {ticks} instants "
        f"({plan.instants[0].tick.t:.3f}–{plan.instants[-1].tick.t:.3f} s) in {wall:.1f} s, "
        f"aicub {' '.join(argv_run)}"
    )
    print(format_table(comparisons))
    print(f"bit-identical: {'yes' if identical else 'no'}")
    if args.out is not None:
        found = differences(plan.outputs, rerun.outputs)
        args.out.write_text(
            json.dumps(
                {
                    "component": plan.member,
                    "command": argv_run,
                    "identical": identical,
                    "keys": [asdict(c) for c in comparisons],
                    "differences": [asdict(d) for d in found],
                },
                indent=2,
                default=str,
            )
        )
    return 0 if identical or changed else 1
