"""``aicub``: one command line for every component and tool.

Each subcommand lives in its own module with a ``main(argv) -> int``; they are imported only
when run, so that ``aicub echo`` does not pay for MuJoCo.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys

#: subcommand → (module with ``main(argv)``, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "router": ("deploy.router", "run the zenoh router"),
    "sim": ("robot_sim.server", "run the MuJoCo robot server"),
    "clock": ("deploy.clock", "the robot's clock: status, pause, resume, step N"),
    "topics": ("deploy.tools", "list live keys with their rates"),
    "echo": ("deploy.tools", "print decoded messages on a key (like yarp read)"),
    "snapshot": ("deploy.tools", "save both eyes' current images as PNG"),
    "pub": ("deploy.shell", "publish a message on a key, checked against its type"),
    "call": ("deploy.shell", "send an rpc request to a key, print the reply as JSON"),
    "param": ("deploy.shell", "list, get or set a running controller's parameters"),
    "target": ("deploy.shell", "give an arm's controllers a reaching target"),
    "object": ("deploy.shell", "put the object somewhere (the world's set_object)"),
    "fault": ("deploy.shell", "inject, clear or list sensor faults in the robot server"),
    "vision": ("components.vision.service", "run the stereo vision service"),
    "record": ("components.recorder.process", "record the bus into an MCAP file"),
    "info": ("components.records.info", "describe a record: channels, counts, rates, closed?"),
    "rerun": ("deploy.rerun", "run a component again on a lockstep record, compare"),
    "repair": ("components.records.repair", "rewrite a truncated record into an indexed one"),
    "replay": ("components.replay.process", "publish a record with its recorded timing"),
    "plot": ("components.analysis.plots", "the paper's figures of a record, as PNG files"),
    "video": ("components.analysis.video", "a record's eye images with detections and predictions"),
    "export": ("components.analysis.foxglove", "rewrite a record for Foxglove (--foxglove)"),
    "view": ("components.viewer.process", "the robot live in a browser (or a record; Foxglove)"),
    "up": ("deploy.supervisor", "start a deployment file's processes and supervise them"),
    "ps": ("deploy.control", "show the processes of the running deployment"),
    "start": ("deploy.control", "start a component of the running deployment"),
    "stop": ("deploy.control", "stop a component of the running deployment"),
    "restart": ("deploy.control", "restart a component of the running deployment"),
    "swap": ("deploy.control", "hand a part to another controller while the robot runs"),
    "down": ("deploy.control", "stop the running deployment"),
    "arm": ("components.arm.node", "run an arm controller (active inference or IK baseline)"),
    "head": ("components.head.node", "run the active inference head controller"),
    "control": ("components.control.node", "run a controller class of your own (MODULE:CLASS)"),
    "experiment": ("experiments.cli", "run one of the seed paper's experiments end to end"),
    "demo": ("experiments.cli", "the main demo: the prism experiment, active inference vs IK"),
    "metrics": ("experiments.cli", "recompute an experiment's results from its record"),
}


#: Packages of aicub's optional extras (pyproject.toml) → the extra that installs them.
EXTRAS = {"foxglove": "view", "websockets": "view"}


def usage() -> str:
    width = max(len(name) for name in COMMANDS)
    lines = ["usage: aicub COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    lines += ["", "Run 'aicub COMMAND --help' for a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"aicub: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    # Ctrl-C or SIGINT stops a command even when a script started it in the background, where
    # the shell has it ignore SIGINT (and Python then leaves it ignored).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        module = importlib.import_module(COMMANDS[name][0])
        entry = getattr(module, f"main_{name}", None) or module.main
        return int(entry(rest) or 0)
    except ModuleNotFoundError as exc:
        package = (exc.name or "").partition(".")[0]
        if (extra := EXTRAS.get(package)) is None:
            raise
        print(
            f"aicub {name}: needs {package!r}, from aicub's [{extra}] extra: "
            f"pip install -e '.[{extra}]' (make setup installs it)",
            file=sys.stderr,
        )
        return 2
    except BrokenPipeError:  # `aicub ps | head`: the reader has what it wanted
        # Python flushes stdout once more at exit: into the void, not into a traceback.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
