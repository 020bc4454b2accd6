"""``aicub clock status|pause|resume|step N``: the robot's clock, from a terminal.

Works in both clock modes. ``step N`` runs N physics steps (1 ms each) and pauses again;
``step --seconds S`` runs S seconds of sim time. ``status`` prints the mode, sim time, the
real-time factor achieved and, in lockstep, the participants and who is being waited on.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from protocols.arguments import number_above, whole_number
from protocols.bus import BusOptions, RouterUnreachableError, connect_within
from protocols.lockstep import ClockError, clock_call

CONNECT_TIMEOUT_S = 5.0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aicub clock", description=__doc__.split("\n\n")[0])
    parser.add_argument("op", choices=("status", "pause", "resume", "step"))
    parser.add_argument(
        "steps", nargs="?", type=whole_number, help="step: physics steps to run (a whole number)"
    )
    parser.add_argument(
        "--seconds", type=number_above(0.0, unit="seconds"), help="step: sim seconds to run"
    )
    parser.add_argument("--json", action="store_true", help="print the clock's reply as JSON")
    BusOptions.add_arguments(parser)
    return parser


def format_status(status: dict[str, Any]) -> str:
    achieved = status.get("rtf_achieved")
    lines = [
        f"clock:    {status['mode']}{' (paused)' if status['paused'] else ''}",
        f"sim time: {status['t']:.3f} s",
        f"rtf:      {'max' if status['rtf'] is None else status['rtf']} asked, "
        f"{'-' if achieved is None else f'{achieved:.2f}'} achieved",
    ]
    if status.get("steps_left"):
        lines.append(f"steps:    {status['steps_left']} left before pausing")
    if status["mode"] == "lockstep":
        lines.append(
            f"latency:  command {status['command_latency'] * 1e3:.0f} ms, observation "
            f"{status['observation_latency'] * 1e3:.0f} ms"
        )
        for member in status["members"]:
            waiting = "  (waited on)" if member["name"] in status["waiting_on"] else ""
            reads = f", reads {', '.join(member['reads'])}" if member.get("reads") else ""
            answer = member.get("answer_ms")
            answers = (
                f", answers in {answer['median']:.1f} ms ({answer['p90']:.1f} at p90)"
                if answer
                else ""
            )
            lines.append(
                f"  {member['name']:<16} done {member['done_t']:.3f} s, lookahead "
                f"{member['lookahead'] * 1e3:.0f} ms{reads}{answers}{waiting}"
            )
        if status.get("held_ticks"):
            lines.append(f"held:     {status['held_ticks']} ticks wait for what they read")
        for what in ("timeouts", "lost"):
            if status[what]:
                shown = ", ".join(f"{n} ×{k}" for n, k in status[what].items())
                lines.append(f"{what}: {shown}")
    return "\n".join(lines)


def one_line(status: dict[str, Any]) -> str:
    """The clock in one line (for ``aicub ps``)."""
    achieved = status.get("rtf_achieved")
    asked = "max" if status["rtf"] is None else f"{status['rtf']:g}"
    line = (
        f"clock {status['mode']}{' (paused)' if status['paused'] else ''}  sim time "
        f"{status['t']:.3f} s  rtf {'-' if achieved is None else f'{achieved:.2f}'} "
        f"(asked {asked})"
    )
    if status["mode"] == "lockstep":
        members = ", ".join(m["name"] for m in status["members"]) or "none"
        line += f"  participants {members}; waiting on {', '.join(status['waiting_on']) or '-'}"
        for what in ("timeouts", "lost"):
            if status[what]:
                line += f"; {what} " + ", ".join(f"{n} ×{k}" for n, k in status[what].items())
    return line


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    step: dict[str, Any] = {}
    if args.op == "step":
        if (args.steps is None) == (args.seconds is None):
            parser.error("step: give a number of physics steps or --seconds S (one of them)")
        step = {"steps": args.steps} if args.steps is not None else {"seconds": args.seconds}
    elif args.steps is not None or args.seconds is not None:
        parser.error(f"{args.op}: takes no step count")
    try:
        bus = connect_within(BusOptions.from_args(args), CONNECT_TIMEOUT_S)
    except RouterUnreachableError as exc:
        raise SystemExit(f"aicub clock: {exc}") from None
    with bus:
        try:
            answer = clock_call(bus, args.op, **step)
        except ClockError as exc:
            raise SystemExit(f"aicub clock: {exc}") from None
    print(json.dumps(answer, indent=2) if args.json else format_status(answer))
    return 0
