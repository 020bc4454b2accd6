"""Zenoh settings of a deployment: authentication, TLS and access control, router and clients.

Authentication (zenoh ``transport/auth/usrpwd``): the router reads the deployment's users file
as its ``dictionary_file``; a client without a listed user and its password is refused when
the link opens.

TLS (``transport/link/tls``): the router listens on ``tls/`` endpoints with its certificate
and key; clients check them against ``root_ca`` (and the endpoint's host name or IP against
the certificate). With ``mtls`` the router checks the clients' certificates too.

Access control (zenoh ``access_control``, enforced by the router on what it receives): the
default is *deny*, and explicit *allow* rules grant

- to every authenticated user: declaring subscribers, queryables, liveliness tokens and
  replies anywhere; queries on the robot's data keys and the components' services
  (``vision/rpc``, ``recorder/<name>/status``, ``replay/<name>/control``: ``SERVICE_KEYS``);
  put, delete and query on ``open_keys`` (none by default);
- to each publishing component's user: put and delete on what that component publishes
  (``component_publications``: the robot server on the robot's data keys, vision on
  ``vision/**``, each controller on its own ``controllers/<name>/**``), nowhere else;
- to the operators (the supervisor's user included): put on ``controllers/*/target`` and
  ``experiments/**`` (the experiment runner's targets and marks), query ``<robot>/**`` and
  ``supervisor/**``;
- to the command publishers' users: put on ``<robot>/*/command``, and query ``<robot>/**``
  (the part and world rpc: ``set_active_source``, ``home``, ``reset`` move the robot or
  choose who moves it);
- to the users named in ``publishers``: put and delete on the key expressions they are named
  for (e.g. a replayer's recorded robot keys, or its ``--remap`` prefix);
- everything the router forwards to a client (egress) is allowed: the check is at ingress.

So a logged-in user without a role cannot publish a fake encoder state, camera image, object
observation, belief or target: the router drops it before any subscriber sees it.

Why deny by default: zenoh applies a rule only to messages whose key is *included* in the
rule's key expression, so a deny rule on ``icubSim/*/command`` does not stop a put on the
wildcard key ``icubSim/**``, which still reaches the robot's command subscribers. An allow
list has no such hole: a wildcard put is included in none of the allowed keys and is dropped.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

from protocols import keys
from protocols.bus import BusOptions, key_expression_problem

if TYPE_CHECKING:  # deploy.deployment checks a deployment's security with this module
    from deploy.deployment import Component, Deployment

#: Zenoh ACL message kinds.
DECLARATIONS = [
    "declare_subscriber",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]
ALL_MESSAGES = [*DECLARATIONS, "put", "delete", "query"]


#: Queryables every user may ask: vision's ``info``, the recorders' ``status``, replay control.
SERVICE_KEYS = ["vision/**", "controllers/**", "experiments/**", "replay/**", "recorder/**"]
#: Where operators publish: targets of any controller, experiment marks.
OPERATOR_KEYS = ["controllers/*/target", "experiments/**"]


def robot_data_keys(robot: str) -> list[str]:
    """What the robot server publishes: states, cameras, world truth, skin."""
    return [f"{robot}/*/state", f"{robot}/cam/*", f"{robot}/world/truth", f"{robot}/skin/*"]


def component_publications(robot: str, component: Component) -> list[str]:
    """The key expressions a component publishes on, by its command (commands apart)."""
    if component.command == "sim":
        return robot_data_keys(robot)
    if component.command == "vision":
        return ["vision/**"]
    if component.command in ("arm", "head", "control"):
        # Its belief; its own target too (the component name is its --name: the supervisor
        # waits for the liveliness token aicub/alive/<name>).
        return [f"controllers/{component.name}/**"]
    return []  # the recorder puts nothing; a replayer is named in `publishers`


def operators(d: Deployment) -> list[str]:
    acl = d.security.access_control
    assert acl is not None
    return sorted({d.supervisor.user, *acl.operators})


def publications(d: Deployment) -> dict[str, list[str]]:
    """User → the key expressions it may put and delete on, besides commands and open keys."""
    acl = d.security.access_control
    assert acl is not None
    grants: dict[str, list[str]] = {}

    def grant(user: str, key_exprs: list[str]) -> None:
        mine = grants.setdefault(user, [])
        mine += [k for k in key_exprs if k not in mine]

    for component in d.components:
        grant(d.user_of(component) or component.name, component_publications(d.robot, component))
    for user in operators(d):
        grant(user, OPERATOR_KEYS)
    for key_expr, users in acl.publishers.items():
        for user in users:
            grant(user, [key_expr])
    return {user: key_exprs for user, key_exprs in sorted(grants.items()) if key_exprs}


def access_control(d: Deployment) -> dict[str, Any]:
    """The router's zenoh ``access_control`` table for a deployment with access control."""
    acl = d.security.access_control
    assert acl is not None
    command_users = sorted({d.user_of(d.component(n)) or n for n in acl.command_publishers})
    open_query = [*robot_data_keys(d.robot), *SERVICE_KEYS, *acl.open_keys]
    rules = [
        _rule("forward", ALL_MESSAGES, ["**"], "egress"),
        _rule("declare", DECLARATIONS, ["**"]),
        _rule("open", ["query"], open_query),
        _rule("command", ["put", "delete"], [f"{d.robot}/*/command"]),
        _rule("robot_rpc", ["query"], [f"{d.robot}/**"]),
        _rule("supervise", ["query"], ["supervisor/**"]),
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "everyone"},
        {"id": "command_publishers", "usernames": command_users},
        {"id": "operators", "usernames": operators(d)},
    ]
    policies = [
        {"id": "everyone", "rules": ["forward", "declare", "open"], "subjects": ["everyone"]},
        {"id": "commands", "rules": ["command", "robot_rpc"], "subjects": ["command_publishers"]},
        {"id": "operators", "rules": ["robot_rpc", "supervise"], "subjects": ["operators"]},
    ]
    if acl.open_keys:  # zenoh refuses a rule without key expressions
        rules.append(_rule("open_publish", ["put", "delete"], list(acl.open_keys)))
        policies[0]["rules"].append("open_publish")
    for user, key_exprs in publications(d).items():
        rules.append(_rule(f"publish:{user}", ["put", "delete"], key_exprs))
        subjects.append({"id": f"publisher:{user}", "usernames": [user]})
        policies.append(
            {
                "id": f"publish:{user}",
                "rules": [f"publish:{user}"],
                "subjects": [f"publisher:{user}"],
            }
        )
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

    A key that intersects ``<robot>/*/command`` would let its users move the robot without
    being command publishers.
    """
    import zenoh  # here, so that reading a deployment without access control does not load it

    problem = key_expression_problem(key)
    if problem is not None:
        return problem
    if zenoh.KeyExpr(key).intersects(zenoh.KeyExpr(keys.command(robot, "*"))):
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


def client_options(d: Deployment, user: str | None, connect: list[str]) -> BusOptions:
    """How a client of the deployment (component, supervisor, CLI) reaches the bus."""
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
        extra=extra,
    )


def command_line(options: BusOptions) -> list[str]:
    """``options`` as the bus arguments every aicub component accepts (BusOptions)."""
    args: list[str] = []
    for endpoint in options.connect:
        args += ["--connect", endpoint]
    args += ["--robot", options.robot]
    if options.user is not None:
        args += ["--user", options.user, "--password", options.password or ""]
    if options.tls_root_ca is not None:
        args += ["--tls-root-ca", options.tls_root_ca]
    for path, value in options.extra.items():
        args += ["--zenoh-config", f"{path}={json.dumps(value)}"]
    return args
