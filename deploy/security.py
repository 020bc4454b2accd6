"""Zenoh settings of a deployment: authentication, TLS and access control, router and clients.

Authentication (zenoh ``transport/auth/usrpwd``): the router reads the deployment's users file
as its ``dictionary_file``; a client without a listed user and its password is refused when
the link opens.

TLS (``transport/link/tls``): the router listens on ``tls/`` endpoints with its certificate
and key; clients check them against ``root_ca`` (and the endpoint's host name or IP against
the certificate). With ``mtls`` the router checks the clients' certificates too.

Access control (zenoh ``access_control``, enforced by the router on what it receives): the
default is *deny*, and explicit *allow* rules grant

- to every authenticated user: declaring subscribers and liveliness subscribers and
  queries anywhere; queries on the robot's data keys and the components' services
  (``vision/rpc``, ``recorder/<name>/status``, ``replay/<name>/control``: ``SERVICE_KEYS``);
  put, delete and query on ``open_keys`` (none by default);
- to each publishing component's user: put and delete on what that component publishes
  (``component_publications``: the robot server on the robot's data keys, vision on
  ``vision/**``, each controller on its own ``controllers/<name>/**``), nowhere else;
- to each component's user: queryables and replies on the keys that component serves only
  (``component_services``: the robot server on ``<robot>/**``, vision on ``vision/**``, a
  controller on ``controllers/<name>/**``, a recorder or replayer on its own key), and the
  liveliness token ``aicub/alive/<name>`` of that component only; to the supervisor's user
  its rpc and every token. So no one else answers ``info``, ``set_active_source`` or ``home``
  in the robot's place, nor makes the supervisor believe a component is alive;
- to the operators (the supervisor's user included): put on ``controllers/*/target`` and
  ``experiments/**`` (the experiment runner's targets and marks), query ``<robot>/**``,
  ``supervisor/**`` and the controllers' parameters ``controllers/*/params`` (a gain moves
  the arm as a target does);
- to each command publisher's user: put on its own command key of each part its component
  ``controls``, ``<robot>/<part>/command/<name>``, and no other (``commands``: the head's
  user cannot drive the arm, and no controller can send under another's name, since the
  robot refuses a command whose ``source`` is not its key's), and
  query ``<robot>/**`` (the part and world rpc: ``set_active_source``, ``home``, ``reset``
  move the robot or choose who moves it);
- in lockstep, to each participant's user (every component the supervisor starts with
  ``--clock lockstep``; the operators as the experiment driver, ``experiment``): put on its
  own ``<robot>/clock/done/<name>``, its own token ``<robot>/clock/member/<name>``, and query
  the clock's rpc; to the robot server's user, put on ``<robot>/clock/tick``. So no one
  answers a tick in a participant's place, nor keeps the world waiting on a token of its own
  (a participant may still pause the clock: the rpc is one key);
- to the users named in ``publishers``: put and delete on the key expressions they are named
  for (e.g. a replayer's recorded robot keys, or its ``--remap`` prefix);
- everything the router forwards to a client (egress) is allowed: the check is at ingress.

So a logged-in user without a role cannot publish a fake encoder state, camera image, object
observation, belief or target: the router drops it before any subscriber sees it.

Why deny by default: zenoh applies a rule only to messages whose key is *included* in the
rule's key expression, so a deny rule on ``icubSim/*/command/*`` does not stop a put on the
wildcard key ``icubSim/**``, which still reaches the robot's command subscribers. An allow
list has no such hole: a wildcard put is included in none of the allowed keys and is dropped.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from protocols import keys
from protocols.bus import BusOptions, direct_links_problem, key_expression_problem
from protocols.lockstep import EXPERIMENT_MEMBER

if TYPE_CHECKING:  # deploy.deployment checks a deployment's security with this module
    from deploy.deployment import Component, Deployment

#: Zenoh ACL message kinds: what anyone may declare (listening harms no one) ...
OPEN_DECLARATIONS = ["declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"]
#: ... and what only a key's server may: answering its queries, and a component's token.
SERVING = ["declare_queryable", "reply"]
ALL_MESSAGES = [*OPEN_DECLARATIONS, *SERVING, "liveliness_token", "put", "delete", "query"]


#: Queryables every user may ask: vision's ``info``, the recorders' ``status``, replay control.
SERVICE_KEYS = ["vision/**", "experiments/**", "replay/**", "recorder/**"]
#: Where operators publish: targets of any controller, experiment marks.
OPERATOR_KEYS = ["controllers/*/target", "experiments/**"]
#: What operators alone may ask besides the robot's rpc and the supervisors: ``aicub param``.
OPERATOR_QUERIES = ["supervisor/**", "controllers/*/params"]


#: The commands of controllers: each publishes and serves on ``controllers/<name>/**``.
CONTROLLER_COMMANDS = ("arm", "head", "control")


def _grant(grants: dict[str, list[str]], user: str, key_exprs: list[str]) -> None:
    """Add ``key_exprs`` to ``user``'s list in ``grants``, each once, in order."""
    mine = grants.setdefault(user, [])
    mine += [k for k in key_exprs if k not in mine]


def robot_data_keys(robot: str) -> list[str]:
    """What the robot server publishes: states, cameras, world truth and faults, skin."""
    return [
        f"{robot}/*/state",
        f"{robot}/cam/*",
        f"{robot}/world/truth",
        f"{robot}/world/faults",
        f"{robot}/skin/*",
    ]


def component_publications(robot: str, component: Component) -> list[str]:
    """The key expressions a component publishes on, by its command (commands and the
    clock's ``done`` apart)."""
    if component.command == "sim":
        return [*robot_data_keys(robot), keys.clock_tick(robot)]
    if component.command == "vision":
        return ["vision/**"]
    if component.command in CONTROLLER_COMMANDS:
        # Its belief; its own target too (the component name is its --name: the supervisor
        # waits for the liveliness token aicub/alive/<name>).
        return [f"controllers/{component.name}/**"]
    return []  # the recorder puts nothing; a replayer is named in `publishers`


def component_services(robot: str, component: Component) -> list[str]:
    """The key expressions a component answers queries on, by its command."""
    if component.command == "sim":
        return [f"{robot}/**"]  # its parts', world's and clock's rpc
    if component.command == "vision":
        return ["vision/**"]
    if component.command in CONTROLLER_COMMANDS:  # its parameters
        return [f"controllers/{component.name}/**"]
    if component.command == "record":
        return [f"recorder/{component.name}/**"]
    if component.command == "replay":
        return [f"replay/{component.name}/**"]
    return []


def clock_members(d: Deployment) -> dict[str, list[str]]:
    """User → the names under which it takes part in the robot's lockstep clock: each
    component the supervisor starts with ``--clock lockstep`` (the robot server apart: it
    keeps the clock), and the operators as the experiment driver. Empty in realtime."""
    members: dict[str, list[str]] = {}
    for component in d.components:
        if component.in_lockstep(d.clock):
            _grant(members, d.user_of(component) or component.name, [component.name])
    if d.clock == "lockstep":
        for user in operators(d):
            _grant(members, user, [EXPERIMENT_MEMBER])
    return dict(sorted(members.items()))


def clock_membership(robot: str, names: list[str]) -> tuple[list[str], list[str]]:
    """(The ``done`` keys it puts on, the member tokens it declares) of a participant that
    joins the clock under each of ``names``: its own and no other's, so that no one answers a
    tick, or keeps the world waiting, in another participant's place."""
    return [keys.clock_done(robot, n) for n in names], [keys.clock_member(robot, n) for n in names]


def declarations(d: Deployment) -> dict[str, tuple[list[str], list[str]]]:
    """User → (the key expressions it may serve, the liveliness tokens it may declare): each
    component's user its own services and ``aicub/alive/<name>``, the supervisor's user its
    rpc and every token (it speaks for the deployment).

    zenoh checks a reply against the query's key expression, not the replier's: the
    supervisor's grant is all of ``supervisor/**`` so that it may answer ``aicub ps``'s
    ``supervisor/*/rpc``, and a component's reply to a wildcard query reaching outside its
    own keys is dropped.
    """
    served: dict[str, list[str]] = {}
    tokens: dict[str, list[str]] = {}
    for component in d.components:
        user = d.user_of(component) or component.name
        _grant(served, user, component_services(d.robot, component))
        _grant(tokens, user, [keys.alive(component.name)])
    for user, names in clock_members(d).items():
        _grant(tokens, user, clock_membership(d.robot, names)[1])
    _grant(served, d.supervisor.user, ["supervisor/**"])
    _grant(tokens, d.supervisor.user, [keys.ALIVE_ALL])
    return {user: (served.get(user, []), tokens[user]) for user in sorted(tokens)}


def commands(d: Deployment) -> dict[str, list[str]]:
    """User → the command keys it may put on: ``<robot>/<part>/command/<name>`` of each part
    that a command publisher ``<name>`` it logs in for ``controls`` (a standby's too, so that
    a swap to it works), no other part's and under no other name."""
    acl = d.security.access_control
    assert acl is not None
    grants: dict[str, list[str]] = {}
    for name in acl.command_publishers:
        component = d.component(name)
        own = [keys.command(d.robot, part, name) for part in component.controls]
        _grant(grants, d.user_of(component) or name, own)
    return dict(sorted(grants.items()))


def operators(d: Deployment) -> list[str]:
    acl = d.security.access_control
    assert acl is not None
    return sorted({d.supervisor.user, *acl.operators})


def publications(d: Deployment) -> dict[str, list[str]]:
    """User → the key expressions it may put and delete on, besides commands and open keys."""
    acl = d.security.access_control
    assert acl is not None
    grants: dict[str, list[str]] = {}
    for component in d.components:
        user = d.user_of(component) or component.name
        _grant(grants, user, component_publications(d.robot, component))
    for user in operators(d):
        _grant(grants, user, OPERATOR_KEYS)
    for key_expr, users in acl.publishers.items():
        for user in users:
            _grant(grants, user, [key_expr])
    for user, names in clock_members(d).items():
        _grant(grants, user, clock_membership(d.robot, names)[0])
    return {user: key_exprs for user, key_exprs in sorted(grants.items()) if key_exprs}


def access_control(d: Deployment) -> dict[str, Any]:
    """The router's zenoh ``access_control`` table for a deployment with access control."""
    acl = d.security.access_control
    assert acl is not None
    command_users = sorted({d.user_of(d.component(n)) or n for n in acl.command_publishers})
    open_query = [*robot_data_keys(d.robot), *SERVICE_KEYS, *acl.open_keys]
    rules = [
        _rule("forward", ALL_MESSAGES, ["**"], "egress"),
        _rule("declare", OPEN_DECLARATIONS, ["**"]),
        _rule("open", ["query"], open_query),
        _rule("robot_rpc", ["query"], [f"{d.robot}/**"]),
        _rule("supervise", ["query"], OPERATOR_QUERIES),
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "everyone"},
        {"id": "command_publishers", "usernames": command_users},
        {"id": "operators", "usernames": operators(d)},
    ]
    members = list(clock_members(d))
    policies = [
        {"id": "everyone", "rules": ["forward", "declare", "open"], "subjects": ["everyone"]},
        {"id": "commands", "rules": ["robot_rpc"], "subjects": ["command_publishers"]},
        {"id": "operators", "rules": ["robot_rpc", "supervise"], "subjects": ["operators"]},
    ]
    if members:  # zenoh refuses a subject without usernames
        rules.append(_rule("clock", ["query"], [keys.clock_rpc(d.robot)]))
        subjects.append({"id": "clock_members", "usernames": members})
        policies.append({"id": "clock", "rules": ["clock"], "subjects": ["clock_members"]})
    if acl.open_keys:  # zenoh refuses a rule without key expressions
        rules.append(_rule("open_publish", ["put", "delete"], list(acl.open_keys)))
        policies[0]["rules"].append("open_publish")
    own: dict[str, list[str]] = {}  # user → the ids of the rules granted to that user only
    for user, key_exprs in commands(d).items():
        rules.append(_rule(f"command:{user}", ["put", "delete"], key_exprs))
        own.setdefault(user, []).append(f"command:{user}")
    for user, key_exprs in publications(d).items():
        rules.append(_rule(f"publish:{user}", ["put", "delete"], key_exprs))
        own.setdefault(user, []).append(f"publish:{user}")
    for user, (services, tokens) in declarations(d).items():
        if services:
            rules.append(_rule(f"serve:{user}", SERVING, services))
            own.setdefault(user, []).append(f"serve:{user}")
        rules.append(_rule(f"token:{user}", ["liveliness_token"], tokens))
        own.setdefault(user, []).append(f"token:{user}")
    for user, granted in sorted(own.items()):
        subjects.append({"id": f"user:{user}", "usernames": [user]})
        policies.append({"id": f"user:{user}", "rules": granted, "subjects": [f"user:{user}"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def deployment_problem(d: Deployment) -> str | None:
    """What makes the security settings of ``d`` unusable (None: nothing): a user without a
    password, access control naming what is not a component, a granted key that includes the
    command keys, TLS beside plain endpoints. Names the file, the table and the field."""
    where = f"{d.path} [security]"
    if d.security.users_file is not None:
        users = [("supervisor", d.supervisor.user)]
        users += [(f"component {c.name!r}", d.user_of(c) or "") for c in d.components]
        for who, user in users:
            if user not in d.security.passwords:
                return (
                    f"{where}: users_file {d.security.users_file} has no entry for user "
                    f"{user!r} ({who})"
                )
    acl = d.security.access_control
    if acl is not None:
        names = [c.name for c in d.components]
        for name in acl.command_publishers:
            if name not in names:
                return f"{where} [access_control]: command_publishers: {name!r} is not a component"
            if not d.component(name).controls:
                return (
                    f"{where} [access_control]: command_publishers: {name!r} controls no part "
                    "(its `controls` names the parts whose commands it may put)"
                )
        granted = [("open_keys", key) for key in acl.open_keys]
        granted += [(f"publishers {key!r}", key) for key in acl.publishers]
        for field_name, key in granted:
            problem = _granted_key_problem(key, d.robot)
            if problem:
                return f"{where} [access_control]: {field_name}: {problem}"
        for key, users in acl.publishers.items():
            for user in users:
                if user not in d.security.passwords:
                    return (
                        f"{where} [access_control]: publishers {key!r}: user {user!r} is not in "
                        f"users_file {d.security.users_file}"
                    )
    if d.security.tls is not None:
        plain = [e for e in d.router.listen if not e.startswith(("tls/", "quic/"))]
        if plain:
            return (
                f"{d.path} [router]: listen: {plain} is not a tls/ endpoint but [security] tls "
                "is set (the router would also accept unencrypted links)"
            )
    return None


def _granted_key_problem(key: str, robot: str) -> str | None:
    """Why ``key`` cannot be granted to publishers beyond the derived ones (None: it can).

    A key that intersects ``<robot>/*/command/*`` would let its users move the robot without
    being command publishers.
    """
    import zenoh  # here, so that reading a deployment without access control does not load it

    problem = key_expression_problem(key)
    if problem is not None:
        return problem
    if zenoh.KeyExpr(key).intersects(zenoh.KeyExpr(keys.commands(robot))):
        return f"{key!r} includes command keys: name the component in command_publishers"
    return None


def _rule(name: str, messages: list[str], key_exprs: list[str], flow: str = "ingress") -> dict:
    return {
        "id": name,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": key_exprs,
    }


def router_config(d: Deployment) -> dict[str, Any]:
    """Zenoh config entries (path → JSON value) of the deployment's router."""
    conf: dict[str, Any] = {}
    if d.router.connect:
        conf["connect/endpoints"] = list(d.router.connect)
    sec = d.security
    if sec.users_file is not None:
        conf["transport/auth/usrpwd/dictionary_file"] = str(sec.users_file)
    if sec.tls is not None:
        conf["transport/link/tls/listen_certificate"] = str(sec.tls.certificate)
        conf["transport/link/tls/listen_private_key"] = str(sec.tls.private_key)
        if sec.tls.mtls:
            conf["transport/link/tls/root_ca_certificate"] = str(sec.tls.root_ca)
            conf["transport/link/tls/enable_mtls"] = True
    if sec.access_control is not None:
        conf["access_control"] = access_control(d)
    return conf


def client_options(
    d: Deployment, user: str | None, connect: list[str], direct_if_allowed: bool = False
) -> BusOptions:
    """How a client of the deployment (component, supervisor, CLI) reaches the bus; with
    ``direct_if_allowed`` (a component's) linked to the other peers, where the deployment's
    links are direct (:attr:`~deploy.deployment.Deployment.direct_links`) and ``connect`` is
    on this host."""
    extra: dict[str, Any] = {"transport/link/tx/lease": d.router.lease_ms}
    tls = d.security.tls
    if tls is not None and tls.mtls:
        extra["transport/link/tls/enable_mtls"] = True
        extra["transport/link/tls/connect_certificate"] = str(tls.client_certificate)
        extra["transport/link/tls/connect_private_key"] = str(tls.client_private_key)
    return BusOptions(
        connect=connect,
        robot=d.robot,
        user=user,
        password=d.security.passwords.get(user) if user else None,
        tls_root_ca=str(tls.root_ca) if tls else None,
        direct=direct_if_allowed
        and d.direct_links
        and direct_links_problem(connect, secured=False) is None,
        extra=extra,
    )


def command_line(options: BusOptions, password_file: Path | None = None) -> list[str]:
    """``options`` as the bus arguments every aicub component accepts (BusOptions), the
    password as ``password_file`` (which must hold it: see :mod:`protocols.secrets`), never
    itself."""
    args: list[str] = []
    for endpoint in options.connect:
        args += ["--connect", endpoint]
    args += ["--robot", options.robot]
    if options.user is not None:
        if password_file is None:
            raise ValueError(f"user {options.user!r} needs a password file")
        args += ["--user", options.user, "--password-file", str(password_file)]
    if options.tls_root_ca is not None:
        args += ["--tls-root-ca", options.tls_root_ca]
    if options.direct:
        args.append("--direct")
    for path, value in options.extra.items():
        args += ["--zenoh-config", f"{path}={json.dumps(value)}"]
    return args
