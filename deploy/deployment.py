"""Deployment files: which processes make up a run, how they reach the bus, how they restart.

A deployment is a TOML file (``deploy/reach.toml`` is the reference)::

    name = "reach"                 # the supervisor answers on supervisor/<name>/rpc
    robot = "icubSim"              # robot key prefix, passed to every component

    [router]                       # the zenoh router, started first as its own process
    listen = ["tcp/127.0.0.1:7447"]
    connect = []                   # other routers to link with (a deployment across machines)
    start = true                   # false: the router runs elsewhere, at `listen`
    lease_ms = 1000                # liveliness lease of every component (zenoh transport lease)
    links = "direct"               # direct: the components link to each other (zenoh peers on
                                   # loopback, the router introduces them); routed: every
                                   # message through the router. Default: direct, but routed
                                   # with [security], a router reached off loopback or one
                                   # linked to other routers (connect)

    [supervisor]
    stop_timeout_s = 5             # SIGINT → wait → SIGTERM
    kill_timeout_s = 3             # SIGTERM → wait → SIGKILL
    user = "supervisor"            # its zenoh user when [security] users_file is set

    [security]                     # optional; see deploy/security.py
    users_file = "users.txt"       # zenoh usrpwd dictionary, ``user:password`` lines
    tls = { certificate = "...", private_key = "...", root_ca = "...", mtls = false }
    access_control = { command_publishers = ["arm"], operators = ["operator"] }
    # optional: open_keys = ["scratch/**"], publishers = { "replay/**" = ["replay"] }

    [defaults]                     # any component field below, for every component
    restart = "on-failure"

    [[component]]                  # started once its depends_on are live (none: at once)
    name = "sim"                   # = its liveliness token aicub/alive/<name>
    command = "sim"                # an aicub subcommand that announces it (COMPONENT_TOKENS)
    args = ["--rtf", "1.0"]        # placeholders: {name} {run_dir} {deployment_dir}
    clock = "lockstep"             # the robot's only: realtime (default) | lockstep, and then
                                   # every LOCKSTEP_COMMANDS component takes part in it
    restart = "on-failure"         # always | on-failure | never
    backoff_s = 0.5                # first restart delay, doubled per restart in the window
    backoff_max_s = 8.0
    max_restarts = 5               # restarts allowed per window before the component fails
    restart_window_s = 60.0
    start_timeout_s = 60.0         # from process start to liveliness token
    required = true                # at start-up: fail the whole deployment if it cannot come up
    autostart = true               # false: a standby, started by `aicub start` or `aicub swap`
    depends_on = []                # components that must be running before this one starts
    connect = []                   # its own router endpoint(s) instead of the deployment's
    env = { MUJOCO_GL = "egl" }
    controls = ["torso", "right_arm"]   # parts it commands: it becomes their active source
                                        # (one started component per part; a standby too)
    controller = "active-inference"     # its kind, for `aicub swap right_arm active-inference`
    user = "arm"                   # zenoh user (default: the component name)

    [[component]]                  # a user's controller class: `aicub control MODULE:CLASS`
    name = "reach"                 # (`command` left out, or "control"); `aicub swap right_arm
    controller = "examples.reach:ResolvedRateReach"   # reach` or `... examples.reach:...`
    controls = ["torso", "right_arm"]

    [[component]]                  # any program: argv as a list, run as given with the bus
    name = "mine"                  # arguments appended (--connect, --robot, --user, …), and
    command = ["{python}", "-m", "my_package.node", "--name", "{name}"]   # it must announce
                                   # aicub/alive/<name> (protocols.component.run_component does)

Relative paths are relative to the deployment file. Every error names the file, the table and
the field. Times are in seconds (``_s``) or milliseconds (``_ms``).
"""

from __future__ import annotations

import re
import string
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from itertools import pairwise
from pathlib import Path
from typing import Any, Literal, NoReturn

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from components.control.node import spec_problem
from deploy import security
from protocols import keys, secrets
from protocols.bus import direct_links_problem, endpoint_problem
from protocols.codec import ProtocolError, convert
from protocols.joints import PARTS
from protocols.lockstep import CLOCK_MODES

RestartMode = Literal["always", "on-failure", "never"]
RESTART_MODES: tuple[str, ...] = ("always", "on-failure", "never")
#: Placeholders allowed in component args and program commands (``python``: the interpreter
#: aicub runs on, for a program of one's own in the same environment).
PLACEHOLDERS = ("name", "run_dir", "deployment_dir", "python")
#: How an aicub subcommand is run: this interpreter, the CLI module.
AICUB = (sys.executable, "-m", "deploy.cli")
#: The subcommand that runs a ``controller = "MODULE:CLASS"``.
CONTROL = "control"
#: Names a component may not take: the supervisor's own log and status rows.
RESERVED_NAMES = ("router", "supervisor")
#: ``[router] links``: the components linked to each other, or every message via the router.
LINKS = ("direct", "routed")
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")
#: Subcommands that are the supervisor's own clients, not components.
NOT_COMPONENTS = ("up", "down", "ps", "start", "stop", "restart", "swap")
#: The liveliness token ``aicub/alive/<token>`` each component command announces: a fixed
#: name, or None for the commands that announce their ``--name`` (the supervisor passes the
#: component's name). Other subcommands announce nothing: the supervisor would never see them.
COMPONENT_TOKENS: dict[str, str | None] = {
    "sim": "sim",
    "vision": "vision",
    "arm": None,
    "head": None,
    CONTROL: None,
    "record": None,
    "replay": None,
    "view": None,
}


#: Commands that take part in the robot's clock (``--clock lockstep``) when the deployment's
#: robot server keeps one (its ``clock = "lockstep"``).
LOCKSTEP_COMMANDS = ("vision", "arm", "head", CONTROL, "record")


class DeploymentError(ValueError):
    """A deployment that cannot be used; the message names the file, the table and the field."""


@dataclass(frozen=True)
class RestartPolicy:
    """When and how soon a dead component is started again.

    The k-th restart inside the window (k = 0, 1, …) waits ``min(backoff_max_s,
    backoff_s · 2^k)``; once ``max_restarts`` restarts fall inside the last ``window_s``
    seconds the component is marked failed instead.
    """

    mode: RestartMode = "on-failure"
    backoff_s: float = 0.5
    backoff_max_s: float = 8.0
    max_restarts: int = 5
    window_s: float = 60.0

    def wants_restart(self, exit_code: int | None) -> bool:
        """``exit_code`` None: killed by a signal or its liveliness token was lost."""
        if self.mode == "always":
            return True
        return self.mode == "on-failure" and exit_code != 0

    def recent(self, restart_times: Iterable[float], now: float) -> list[float]:
        """The restart times that still count against the budget at ``now``."""
        return [t for t in restart_times if now - t < self.window_s]

    def exhausted(self, restart_times: Iterable[float], now: float) -> bool:
        return len(self.recent(restart_times, now)) >= self.max_restarts

    def delay(self, restart_times: Iterable[float], now: float) -> float:
        """Seconds to wait before the next restart."""
        k = len(self.recent(restart_times, now))
        return min(self.backoff_max_s, self.backoff_s * 2.0**k)


@dataclass(frozen=True)
class Component:
    """One process of the deployment: an ``aicub`` subcommand (``command`` a string) or any
    program (``command`` its argv)."""

    name: str
    command: str | tuple[str, ...]
    args: tuple[str, ...] = ()
    restart: RestartPolicy = RestartPolicy()
    start_timeout_s: float = 60.0
    required: bool = True
    autostart: bool = True
    depends_on: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    env: Mapping[str, str] = field(default_factory=dict)
    controls: tuple[str, ...] = ()
    controller: str | None = None
    user: str | None = None
    #: The robot server's clock mode (None: not set, realtime).
    clock: str | None = None

    def argv(self, run_dir: Path, deployment_dir: Path, clock: str = "realtime") -> list[str]:
        """The command and its arguments with the placeholders filled in (the bus arguments
        apart): a program's own argv and ``args``; or an aicub subcommand's, with the
        controller class for ``control``, ``--name`` for a command that announces its
        ``--name`` (so that its token is the component's), and ``--clock`` for the robot
        server and, when its clock is ``clock = "lockstep"``, for the components that take
        part in it."""
        values = {
            "name": self.name,
            "run_dir": str(run_dir),
            "deployment_dir": str(deployment_dir),
            "python": sys.executable,
        }
        args = [arg.format(**values) for arg in self.args]
        if isinstance(self.command, tuple):
            return [arg.format(**values) for arg in self.command] + args
        if self.command == CONTROL:
            args.insert(0, self.controller or "")
        if COMPONENT_TOKENS.get(self.command, "") is None and _name_option(args) is None:
            args += ["--name", self.name]
        if "--clock" not in args:
            if self.clock is not None:
                args += ["--clock", self.clock]
            elif clock == "lockstep" and self.command in LOCKSTEP_COMMANDS:
                args += ["--clock", "lockstep"]
        return [self.command, *args]

    def in_lockstep(self, clock: str) -> bool:
        """Whether the supervisor starts it as a participant of the robot's lockstep clock,
        ``clock`` being the deployment's (the robot server keeps the clock: not a participant)."""
        if self.command == "sim":
            return False
        argv = self.argv(Path(), Path(), clock)
        return any(a == "--clock" and b == "lockstep" for a, b in pairwise(argv))

    def program(self, run_dir: Path, deployment_dir: Path, clock: str = "realtime") -> list[str]:
        """What the supervisor runs: :meth:`argv`, an aicub subcommand's through the CLI."""
        argv = self.argv(run_dir, deployment_dir, clock)
        return argv if isinstance(self.command, tuple) else [*AICUB, *argv]


@dataclass(frozen=True)
class Router:
    """The zenoh router of the deployment."""

    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    start: bool = True
    lease_ms: int = 1000
    restart: RestartPolicy = RestartPolicy(mode="always", max_restarts=10)
    #: "direct", "routed", or None: direct where it may be (:attr:`Deployment.direct_links`).
    links: str | None = None

    def client_endpoints(self) -> list[str]:
        """Where a client on this machine reaches the router (wildcard hosts → loopback)."""
        return [
            e.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:") for e in self.listen
        ]


@dataclass(frozen=True)
class SupervisorSettings:
    stop_timeout_s: float = 5.0
    kill_timeout_s: float = 3.0
    user: str = "supervisor"


@dataclass(frozen=True)
class Tls:
    """TLS files (PEM). The router presents ``certificate``; clients check it with ``root_ca``.
    With ``mtls`` the router also checks each client's ``client_certificate``."""

    certificate: Path
    private_key: Path
    root_ca: Path
    mtls: bool = False
    client_certificate: Path | None = None
    client_private_key: Path | None = None


@dataclass(frozen=True)
class AccessControl:
    """Who may do what on the router (see deploy/security.py for the zenoh rules).

    ``command_publishers``: components whose users may put on ``<robot>/<part>/command/<name>`` of
    the parts each ``controls``.
    ``operators``: users who may query the robot's rpc and the supervisor (the supervisor's
    own user always may) and publish targets and experiment marks. Every other key is put-able
    only by the users of the components that publish it (derived from their commands), plus
    ``publishers`` (key expression → more users, e.g. a replayer's) and ``open_keys`` (every
    authenticated user; none by default).
    """

    command_publishers: tuple[str, ...]
    operators: tuple[str, ...] = ()
    open_keys: tuple[str, ...] = ()
    publishers: Mapping[str, tuple[str, ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class Security:
    users_file: Path | None = None
    #: user → password, read from ``users_file``.
    passwords: Mapping[str, str] = field(default_factory=dict, repr=False)
    tls: Tls | None = None
    access_control: AccessControl | None = None


@dataclass(frozen=True)
class Deployment:
    path: Path
    name: str
    robot: str
    router: Router
    supervisor: SupervisorSettings
    security: Security
    components: tuple[Component, ...]

    @property
    def directory(self) -> Path:
        return self.path.parent

    @property
    def clock(self) -> str:
        """The robot's clock mode: lockstep if its server says so."""
        modes = {c.clock for c in self.components if c.clock is not None}
        return "lockstep" if "lockstep" in modes else "realtime"

    @property
    def direct_links(self) -> bool:
        """Whether the components link to each other directly (``[router] links``; by default
        wherever :func:`protocols.bus.direct_links_problem` finds nothing against it)."""
        if self.router.links is not None:
            return self.router.links == "direct"
        return self.direct_links_problem() is None

    def direct_links_problem(self) -> str | None:
        """Why this deployment's components may not link directly (None: they may)."""
        sec = self.security
        secured = any(x is not None for x in (sec.users_file, sec.tls, sec.access_control))
        if not secured and self.router.connect:
            # The router would tell its peers of the other routers, and they would link to
            # those across the network themselves.
            return "direct links are for one host: the router links to other routers (connect)"
        return direct_links_problem(self.router.client_endpoints(), secured)

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        known = ", ".join(c.name for c in self.components)
        raise KeyError(f"no component {name!r} in {self.name} (components: {known})")

    def with_router(self, **changes: Any) -> Deployment:
        """A copy with some router fields replaced (e.g. ``listen`` by ``aicub up --listen``)."""
        changed = replace(self, router=replace(self.router, **changes))
        _check_security(changed)
        return changed

    def with_view(self, port: int) -> Deployment:
        """A copy with the live view (``aicub view --port PORT``) as one more component, not
        required (the robot runs on without it)."""
        view = Component(name="view", command="view", args=("--port", str(port)), required=False)
        changed = replace(self, components=(*self.components, view))
        _check_security(changed)
        return changed

    def user_of(self, component: Component) -> str | None:
        """The zenoh user a component logs in as (None without authentication)."""
        if self.security.users_file is None:
            return None
        return component.user or component.name


# --- loading ---------------------------------------------------------------------------------


def shipped(name: str) -> Path:
    """The path of a deployment file shipped with aicub (``reach`` → deploy/reach.toml)."""
    filename = name if name.endswith(".toml") else f"{name}.toml"
    return Path(str(resources.files("deploy").joinpath(filename)))


def resolve(spec: str) -> Path:
    """A deployment given on the command line: a path, or the name of a shipped file."""
    path = Path(spec)
    if path.exists():
        return path
    candidate = shipped(spec)
    if candidate.exists():
        return candidate
    raise DeploymentError(f"{spec}: no such deployment file (nor a shipped one in deploy/)")


def load(path: Path | str, known_commands: Iterable[str] | None = None) -> Deployment:
    """Read and validate a deployment file; raises DeploymentError.

    ``known_commands``: the aicub subcommands a component may name (default: the CLI's).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise DeploymentError(f"{path}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise DeploymentError(f"{path}: not valid TOML ({exc})") from None
    if known_commands is None:
        from deploy.cli import COMMANDS

        known_commands = COMMANDS
    return parse(data, path, set(known_commands) - set(NOT_COMPONENTS))


def parse(data: Mapping[str, Any], path: Path, known_commands: set[str]) -> Deployment:
    """Validate the decoded TOML of the deployment file at ``path``."""
    top = _Table(data, str(path))
    name = top.name("name", default=path.stem)
    robot = top.name("robot", default=keys.DEFAULT_ROBOT)
    router = _router(top.table("router"))
    supervisor = _supervisor(top.table("supervisor"))
    defaults = top.table("defaults")
    component_tables = top.tables("component")
    security_table = top.table("security")
    top.finish()

    base = _component_fields(defaults, base=None)
    defaults.finish()
    components: list[Component] = []
    for table in component_tables:
        component = _component(table, base, known_commands, [c.name for c in components])
        components.append(component)
    if not components:
        raise DeploymentError(f"{path}: no [[component]] tables")
    _check_controls(components, path)

    security = _security(security_table, path.parent)
    deployment = Deployment(path, name, robot, router, supervisor, security, tuple(components))
    _check_security(deployment)
    return deployment


def _router(t: _Table) -> Router:
    listen = t.endpoints("listen", default=list(Router.listen))
    if not listen:
        t.fail("listen", "needs at least one endpoint")
    router = Router(
        listen=tuple(listen),
        connect=tuple(t.endpoints("connect", default=[])),
        start=t.boolean("start", default=True),
        lease_ms=t.integer("lease_ms", default=Router.lease_ms, minimum=100),
        restart=_restart_policy(t, Router.restart),
        links=t.optional_choice("links", LINKS),
    )
    t.finish()
    return router


def _supervisor(t: _Table) -> SupervisorSettings:
    s = SupervisorSettings(
        stop_timeout_s=t.number("stop_timeout_s", default=SupervisorSettings.stop_timeout_s),
        kill_timeout_s=t.number("kill_timeout_s", default=SupervisorSettings.kill_timeout_s),
        user=t.name("user", default=SupervisorSettings.user),
    )
    t.finish()
    return s


def _restart_policy(t: _Table, base: RestartPolicy) -> RestartPolicy:
    policy = RestartPolicy(
        mode=t.choice("restart", RESTART_MODES, default=base.mode),  # type: ignore[arg-type]
        backoff_s=t.number("backoff_s", default=base.backoff_s),
        backoff_max_s=t.number("backoff_max_s", default=base.backoff_max_s),
        max_restarts=t.integer("max_restarts", default=base.max_restarts, minimum=0),
        window_s=t.number("restart_window_s", default=base.window_s),
    )
    if policy.backoff_max_s < policy.backoff_s:
        t.fail("backoff_max_s", f"must be ≥ backoff_s ({policy.backoff_s})")
    return policy


def _component_fields(t: _Table, base: Component | None) -> dict[str, Any]:
    """The fields a [[component]] and [defaults] share, as Component keyword arguments."""
    b = base or Component(name="", command="")
    out: dict[str, Any] = {
        "restart": _restart_policy(t, b.restart),
        "start_timeout_s": t.number("start_timeout_s", default=b.start_timeout_s),
        "required": t.boolean("required", default=b.required),
        "autostart": t.boolean("autostart", default=b.autostart),
        "connect": tuple(t.endpoints("connect", default=list(b.connect))),
        "env": {**b.env, **t.string_map("env")},
    }
    return out


def _component(
    t: _Table, defaults: dict[str, Any], known_commands: set[str], earlier: list[str]
) -> Component:
    name = t.name("name")
    t.where = f"{t.where.split(' [[')[0]} [component {name!r}]"
    if name in RESERVED_NAMES:
        t.fail("name", f"{name!r} is reserved for the supervisor's own processes")
    if name in earlier:
        t.fail("name", "another component has this name")
    controller = t.optional_string("controller")
    user_class = controller is not None and ":" in controller
    command = _command(t, known_commands, default=CONTROL if user_class else _REQUIRED)
    if user_class and command != CONTROL:
        t.fail(
            "controller",
            f"{controller!r} is a controller class (MODULE:CLASS), run by `aicub {CONTROL}`: "
            f"leave `command` out (or make it {CONTROL!r})",
        )
    if command == CONTROL:
        problem = spec_problem(controller or "")
        if problem is not None:
            t.fail("controller", f"`aicub {CONTROL}` needs the controller class: {problem}")
    args = t.strings("args", default=[])
    for i, arg in enumerate(args):
        _check_placeholders(t, f"args[{i}]", arg)
    if isinstance(command, str):
        _check_token(t, name, command, args)
    depends_on = t.strings("depends_on", default=[])
    for dep in depends_on:
        if dep not in earlier:
            t.fail("depends_on", f"{dep!r} is not a component listed before this one")
    controls = t.strings("controls", default=[])
    for part in controls:
        if part not in PARTS:
            t.fail("controls", f"unknown part {part!r} (parts: {', '.join(PARTS)})")
    if controller is not None and not controls:
        t.fail("controller", "a controller kind needs `controls` (the parts it commands)")
    clock = t.optional_string("clock")
    if clock is not None:
        if command != "sim":
            t.fail("clock", 'only the robot server (command = "sim") keeps a clock')
        if clock not in CLOCK_MODES:
            t.fail("clock", f"{clock!r} is not a clock mode ({', '.join(CLOCK_MODES)})")
    base = Component(name="", command="", **defaults)
    fields = _component_fields(t, base)
    user = t.optional_string("user")
    t.finish()
    return Component(
        name=name,
        command=command,
        args=tuple(args),
        depends_on=tuple(depends_on),
        controls=tuple(controls),
        controller=controller,
        user=user,
        clock=clock,
        **fields,
    )


def _command(t: _Table, known_commands: set[str], default: Any) -> str | tuple[str, ...]:
    """``command``: an aicub component subcommand, or a program's argv (a list)."""
    if isinstance(t.data.get("command"), list):
        argv = t.strings("command")
        if not argv:
            t.fail("command", "a program's argv needs at least the program")
        for i, arg in enumerate(argv):
            _check_placeholders(t, f"command[{i}]", arg)
        return tuple(argv)
    command = t.string("command", default)
    if command not in known_commands:
        t.fail(
            "command",
            f"{command!r} is not an aicub component command "
            f"(known: {', '.join(sorted(known_commands))}; a program of your own: a list, "
            f'command = ["{{python}}", "-m", "my.module"])',
        )
    return command


def _name_option(args: list[str]) -> str | None:
    """The value of ``--name`` (or ``--name=``) in ``args``, None when there is none."""
    for i, arg in enumerate(args):
        if arg == "--name":
            return args[i + 1] if i + 1 < len(args) else ""
        if arg.startswith("--name="):
            return arg.removeprefix("--name=")
    return None


def _check_token(t: _Table, name: str, command: str, args: list[str]) -> None:
    """The component must announce ``aicub/alive/<name>``, or the supervisor waits for a
    token that never comes."""
    if command not in COMPONENT_TOKENS:
        t.fail(
            "command",
            f"{command!r} announces no liveliness token, so it cannot be a component "
            f"(component commands: {', '.join(COMPONENT_TOKENS)})",
        )
    fixed = COMPONENT_TOKENS[command]
    if fixed is not None and fixed != name:
        t.fail(
            "name",
            f"`aicub {command}` announces itself as {fixed!r} (aicub/alive/{fixed}): "
            f"name the component {fixed!r}",
        )
    given = _name_option(args)
    if given is not None and given.replace("{name}", name) != name:
        t.fail(
            "args",
            f"--name {given!r} would announce aicub/alive/{given}, not the component's name "
            f"{name!r} (leave --name out: the supervisor passes the component's name)",
        )


def _check_placeholders(t: _Table, key: str, text: str) -> None:
    try:
        names = [f for _, f, _, _ in string.Formatter().parse(text) if f is not None]
    except ValueError as exc:
        t.fail(key, f"bad placeholder in {text!r} ({exc}; write {{{{ and }}}} for braces)")
    for placeholder in names:
        if placeholder not in PLACEHOLDERS:
            allowed = ", ".join(f"{{{p}}}" for p in PLACEHOLDERS)
            t.fail(key, f"unknown placeholder {{{placeholder}}} in {text!r} (allowed: {allowed})")


def _security(t: _Table, directory: Path) -> Security:
    users_file = t.path("users_file", directory)
    passwords = read_users_file(users_file) if users_file else {}
    tls_table = t.table("tls")
    acl_table = t.table("access_control")
    t.finish()
    tls = None
    if tls_table.data:
        tls = Tls(
            certificate=tls_table.required_path("certificate", directory),
            private_key=tls_table.required_path("private_key", directory),
            root_ca=tls_table.required_path("root_ca", directory),
            mtls=tls_table.boolean("mtls", default=False),
            client_certificate=tls_table.path("client_certificate", directory),
            client_private_key=tls_table.path("client_private_key", directory),
        )
        if tls.mtls and (tls.client_certificate is None or tls.client_private_key is None):
            tls_table.fail("mtls", "needs client_certificate and client_private_key")
        tls_table.finish()
    acl = None
    if acl_table.data:
        acl = AccessControl(
            command_publishers=tuple(acl_table.strings("command_publishers")),
            operators=tuple(acl_table.strings("operators", default=[])),
            open_keys=tuple(acl_table.strings("open_keys", default=[])),
            publishers=_publishers(acl_table.table("publishers")),
        )
        acl_table.finish()
        if users_file is None:
            acl_table.fail("", "access control matches zenoh users: it needs users_file")
    return Security(users_file, passwords, tls, acl)


def _publishers(t: _Table) -> dict[str, tuple[str, ...]]:
    """``[security.access_control.publishers]``: key expression → users who may put on it."""
    out = {key: tuple(t.strings(key)) for key in t.data}
    t.finish()
    return out


def _check_controls(components: list[Component], path: Path) -> None:
    """Two components started together may not command the same part: the second is a swap
    standby (``autostart = false``), else the part would obey whichever spoke last."""
    owner: dict[str, str] = {}
    for c in components:
        if not c.autostart:
            continue
        for part in c.controls:
            if part in owner:
                raise DeploymentError(
                    f"{path} [component {c.name!r}]: field 'controls': part {part!r} is "
                    f"already controlled by {owner[part]!r}, started too (make one a swap "
                    "standby: autostart = false)"
                )
            owner[part] = c.name


def _check_security(d: Deployment) -> None:
    problem = security.deployment_problem(d)
    if problem is None and d.router.links == "direct":
        against = d.direct_links_problem()
        if against is not None:
            problem = f"{d.path} [router]: field 'links': {against}"
    if problem is not None:
        raise DeploymentError(problem)


def read_users_file(path: Path) -> dict[str, str]:
    """A zenoh usrpwd dictionary: one ``user:password`` per line, readable by its owner only;
    raises DeploymentError."""
    try:
        problem = secrets.loose_permissions(path)
        text = path.read_text()
    except OSError as exc:
        raise DeploymentError(f"{path}: cannot read users file ({exc.strerror})") from None
    if problem is not None:
        raise DeploymentError(f"users file {problem}")
    users: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise DeploymentError(f"{path}:{number}: expected user:password")
        if user in users:
            raise DeploymentError(f"{path}:{number}: user {user!r} listed twice")
        users[user] = password
    return users


# --- strict table access ---------------------------------------------------------------------

_REQUIRED: Any = object()


class _Table:
    """Typed reads from one TOML table; ``finish`` rejects fields nobody read."""

    def __init__(self, data: Any, where: str) -> None:
        if not isinstance(data, Mapping):
            raise DeploymentError(f"{where}: expected a table, got {type(data).__name__}")
        self.data = dict(data)
        self.where = where
        self._read: set[str] = set()

    def fail(self, key: str, problem: str) -> NoReturn:
        at = f"field {key!r}: " if key else ""
        raise DeploymentError(f"{self.where}: {at}{problem}")

    def _get(self, key: str, default: Any) -> Any:
        self._read.add(key)
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            self.fail(key, "missing")
        return default

    def _typed(self, key: str, default: Any, tp: Any) -> Any:
        """The field as the annotation ``tp``, checked as the wire checks its messages."""
        value = self._get(key, default)
        if value is default and default is not _REQUIRED:
            return value
        try:
            return convert(value, tp, f"field {key!r}")
        except ProtocolError as exc:
            raise DeploymentError(f"{self.where}: {exc}") from None

    def string(self, key: str, default: Any = _REQUIRED) -> str:
        value = self._typed(key, default, str)
        if value is not None and not value:
            self.fail(key, "must not be empty")
        return value

    def optional_string(self, key: str) -> str | None:
        return self.string(key, default=None)

    def name(self, key: str, default: Any = _REQUIRED) -> str:
        value = self.string(key, default)
        if not _NAME.match(value):
            self.fail(key, f"{value!r}: use letters, digits, '_' and '-' only")
        return value

    def number(self, key: str, default: Any = _REQUIRED) -> float:
        value = self._typed(key, default, float)
        if value < 0:
            self.fail(key, f"expected a number ≥ 0, got {value}")
        return value

    def integer(self, key: str, default: Any = _REQUIRED, minimum: int = 0) -> int:
        value = self._typed(key, default, int)
        if value < minimum:
            self.fail(key, f"must be ≥ {minimum}, got {value}")
        return value

    def boolean(self, key: str, default: Any = _REQUIRED) -> bool:
        return self._typed(key, default, bool)

    def choice(self, key: str, choices: tuple[str, ...], default: Any = _REQUIRED) -> str:
        value = self.string(key, default)
        if value not in choices:
            self.fail(key, f"{value!r} is not one of {', '.join(choices)}")
        return value

    def optional_choice(self, key: str, choices: tuple[str, ...]) -> str | None:
        return None if key not in self.data else self.choice(key, choices)

    def strings(self, key: str, default: Any = _REQUIRED) -> list[str]:
        value = self._typed(key, default, list[str])
        for i, item in enumerate(value):
            if not item:
                self.fail(key, f"item {i}: must not be empty")
        return value

    def endpoints(self, key: str, default: Any = _REQUIRED) -> list[str]:
        value = self.strings(key, default)
        for item in value:
            problem = endpoint_problem(item)
            if problem is not None:
                self.fail(key, problem)
        return value

    def string_map(self, key: str) -> dict[str, str]:
        return self._typed(key, {}, dict[str, str])

    def path(self, key: str, directory: Path) -> Path | None:
        value = self.optional_string(key)
        if value is None:
            return None
        path = (directory / value).resolve()
        if not path.is_file():
            self.fail(key, f"{path}: no such file")
        return path

    def required_path(self, key: str, directory: Path) -> Path:
        self._get(key, _REQUIRED)
        path = self.path(key, directory)
        assert path is not None
        return path

    def table(self, key: str) -> _Table:
        return _Table(self._get(key, {}), f"{self.where} [{key}]")

    def tables(self, key: str) -> list[_Table]:
        value = self._get(key, [])
        if not isinstance(value, list):
            self.fail(key, "expected an array of tables ([[" + key + "]])")
        return [_Table(item, f"{self.where} [[{key}]] #{i + 1}") for i, item in enumerate(value)]

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self._read)
        if unknown:
            known = ", ".join(sorted(self._read))
            raise DeploymentError(
                f"{self.where}: unknown field(s) {', '.join(map(repr, unknown))} (known: {known})"
            )
