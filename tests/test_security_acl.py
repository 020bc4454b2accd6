"""Per-key publishers: who may put where under access control, on a real router.

The rules come from the deployment (deploy/security.py); the router is ``aicub router`` with
the supervisor's arguments, and every user of the deployment (and one without a role) puts
on every key family. What arrives at a subscriber is compared with a table written out by
hand here, not computed from the rules. The router's log names each denied key and user,
rate-limited.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from deploy import deployment, security
from deploy.deployment import DeploymentError
from deploy.harness import ROOT, ComponentSpec, free_port, listening, wait_until, write_deployment
from deploy.router import DenialLog
from protocols.bus import Bus, BusOptions
from protocols.secrets import write_secret_file

USERS = (
    *("supervisor", "sim", "vision", "arm", "head", "recorder", "replay", "op", "viewer"),
    *("mine", "tool"),  # a user's controller class and a program of one's own
)
COMPONENTS = [
    ComponentSpec("sim", "sim"),
    ComponentSpec("vision", "vision"),
    ComponentSpec("arm", "arm", controls=["torso", "right_arm"]),
    ComponentSpec("head", "head", controls=["head"]),
    ComponentSpec("recorder", "record"),
    ComponentSpec("replay", "replay", ["old.mcap", "--remap", "icubSim=replay/icubSim"]),
    ComponentSpec(
        "mine",
        "control",
        controls=["right_arm"],
        controller="examples.reach:Reach",
        autostart=False,  # a standby for the arm's right_arm
    ),
    ComponentSpec("tool", ["{python}", "tool.py", "--name", "{name}"]),
]
#: What the access control grants beyond the components' own keys.
GRANTS: dict[str, Any] = {
    "open_keys": ["scratch/**"],
    "publishers": {"replay/icubSim/**": ["replay"]},
}

#: Keys (and wildcards) everyone tries → the users whose put on it reaches a subscriber.
EXPECTED: dict[str, set[str]] = {
    "icubSim/right_arm/state": {"sim"},
    "icubSim/cam/left": {"sim"},
    "icubSim/world/truth": {"sim"},
    "icubSim/world/faults": {"sim"},
    "icubSim/skin/right_hand": {"sim"},
    "icubSim/clock/tick": {"sim"},
    "icubSim/clock/done/arm": set(),  # in realtime no one takes part in the clock
    "icubSim/right_arm/command/arm": {"arm"},  # the head's user may not drive the arm
    "icubSim/right_arm/command/mine": {"mine"},  # a standby class: on its own key
    "icubSim/torso/command/arm": {"arm"},
    "icubSim/head/command/head": {"head"},
    "icubSim/right_arm/command/head": set(),  # nor under its own name
    "icubSim/head/command/arm": set(),  # nor the arm's the head under the arm's
    "icubSim/torso/command/mine": set(),  # the class controls the arm only
    "icubSim/*/command/*": set(),
    "vision/object": {"vision"},
    "vision/debug/cam/left": {"vision"},
    "vision/*": {"vision"},
    "controllers/arm/belief": {"arm"},
    "controllers/arm/target": {"arm", "op", "supervisor"},
    "controllers/head/belief": {"head"},
    "controllers/head/target": {"head", "op", "supervisor"},
    "controllers/mine/belief": {"mine"},
    "controllers/mine/target": {"mine", "op", "supervisor"},
    "experiments/reach/events": {"op", "supervisor"},
    "replay/icubSim/right_arm/state": {"replay"},
    "scratch/note": set(USERS),
    "recorder/recorder/status": set(),
    "controllers/**": set(),
    "icubSim/**": set(),
    "**": set(),
}


def load(tmp_path: Path, grants: dict[str, Any] = GRANTS) -> deployment.Deployment:
    write_secret_file(tmp_path / "users.txt", "".join(f"{u}:{u}-pw\n" for u in USERS))
    access_control = {"command_publishers": ["arm", "head", "mine"], "operators": ["op"], **grants}
    security = {"users_file": "users.txt", "access_control": access_control}
    return deployment.load(
        write_deployment(tmp_path / "acl.toml", "acl", COMPONENTS, security=security)
    )


def test_each_component_user_publishes_only_what_its_component_does(tmp_path):
    d = load(tmp_path)
    data = [
        "icubSim/*/state",
        "icubSim/cam/*",
        "icubSim/world/truth",
        "icubSim/world/faults",
        "icubSim/skin/*",
    ]
    targets = ["controllers/*/target", "experiments/**"]
    assert security.publications(d) == {
        "arm": ["controllers/arm/**"],
        "head": ["controllers/head/**"],
        "mine": ["controllers/mine/**"],
        "op": targets,
        "replay": ["replay/icubSim/**"],
        "sim": [*data, "icubSim/clock/tick"],
        "supervisor": targets,
        "vision": ["vision/**"],
    }
    acl = security.access_control(d)
    rules = {r["id"]: r for r in acl["rules"]}
    # Everyone still queries the services and the data keys, and puts on the open keys only.
    assert rules["open"]["messages"] == ["query"]
    assert rules["open_publish"]["key_exprs"] == ["scratch/**"]
    assert acl["default_permission"] == "deny"
    # Without open keys there is no open publish rule (zenoh refuses a rule without keys).
    plain = security.access_control(load(tmp_path, {"open_keys": []}))
    assert "open_publish" not in {r["id"] for r in plain["rules"]}


@pytest.mark.parametrize(
    ("grants", "problem"),
    [
        ({"publishers": {"icubSim/**": ["replay"]}}, "'icubSim/**' includes command keys"),
        ({"publishers": {"*/right_arm/**": ["op"]}}, "includes command keys"),
        ({"open_keys": ["**"]}, "open_keys: '**' includes command keys"),
        ({"publishers": {"a//b": ["op"]}}, "'a//b' is not a zenoh key expression (Invalid"),
        ({"publishers": {"x/**": ["nobody"]}}, "user 'nobody' is not in users_file"),
        ({"publishers": {"x/**": "op"}}, "field 'x/**': expected a list, got str"),
        ({"command_publishers": ["recorder"]}, "'recorder' controls no part (its `controls`"),
    ],
)
def test_granted_keys_and_users_are_checked(tmp_path, grants, problem):
    with pytest.raises(DeploymentError, match=re.escape(problem)):
        load(tmp_path, grants)


ZID = "3f3ce6787cac5828780b6b27f9f7a32"  #: a client id as zenoh prints it


def acl_line(text: str, thread: str = "rx-0 ThreadId(08)") -> str:
    """A line of zenoh's access-control trace as the router reads it (NO_COLOR)."""
    return f"2026-12-15T02:37:08.051161Z TRACE {thread} {text}\n"


def subject_decision(verdict: str, message: str, key: str, user: str = "viewer") -> str:
    subject = f"Interface(lo)+Username({user})+Transport(Tcp)+{ZID}"
    return acl_line(
        f"zenoh::net::routing::interceptor::access_control: {ZID} on {subject} is {verdict} "
        f"to {message} on {key}"
    )


def cached_decision(verdict: str, key: str, zid: str = ZID) -> str:
    return acl_line(
        "zenoh::net::routing::interceptor::access_control: Using cached result: "
        f"{zid} is {verdict} to Put (ingress) on {key}"
    )


def dropped(thread: str = "rx-0 ThreadId(08)") -> str:
    return acl_line("zenoh::net::routing::interceptor: Msg intercepted!", thread)


def test_the_router_logs_the_dropped_messages_of_zenohs_trace_only(caplog):
    """zenoh's trace has a line per subject of the user, per message (some say unauthorized
    for a message another subject allows) and per key cached; a drop is "Msg intercepted!"."""
    log = DenialLog(interval=60.0, max_keys=3)
    lines = [
        # A key cached at its declaration: per-subject lines of every message kind, no drop.
        acl_line(
            "zenoh::net::routing::interceptor::access_control: ACL (ingress): caching "
            "permissions for `vision/object` ..."
        ),
        subject_decision("unauthorized", "Query (ingress)", "vision/object"),
        subject_decision("unauthorized", "Put (ingress)", "vision/object"),
        # Allowed by the user's second subject: not a denial.
        subject_decision("unauthorized", "Put (ingress)", "vision/hand"),
        subject_decision("authorized", "Put (ingress)", "vision/hand"),
        # Dropped: cached, and per subject (a wildcard put).
        cached_decision("unauthorized", "vision/object"),
        dropped(),
        subject_decision("unauthorized", "Put (ingress)", "**"),
        subject_decision("unauthorized", "Put (ingress)", "**"),
        dropped(),
        # A client never seen with a user name is named by its id.
        cached_decision("unauthorized", "icubSim/right_arm/command", zid="abc123"),
        dropped(),
    ]
    assert all(log.line(line) for line in lines)
    for other in (
        "2026-12-15T02:35:18.561504Z DEBUG ThreadId(01) zenoh::net::routing::interceptor"
        "::access_control: Access control is enabled\n",
        "2026-12-15T02:35:30.692770Z DEBUG acc-0 ThreadId(05) zenoh_transport::unicast::"
        "establishment::accept: UsrPwd extension - Recv OpenSyn. Invalid password.\n",
        "2026-12-15 02:35:19,063 router INFO aicub.router: listening\n",
    ):
        assert not log.line(other)  # passed through to the log unchanged
    assert log.rejections.snapshot() == {
        "vision/object from user 'viewer'": 1,
        "** from user 'viewer'": 1,
        "icubSim/right_arm/command from client abc123": 1,
    }
    logged = [r.getMessage() for r in caplog.records]
    assert logged[0] == (
        "rejected message on vision/object from user 'viewer': access control denies Put (ingress)"
    )
    # Another thread's decision in between does not change which message a drop belongs to.
    log = DenialLog(interval=60.0, max_keys=2)
    log.line(subject_decision("unauthorized", "Put (ingress)", "vision/hand"))
    log.line(subject_decision("authorized", "Put (egress)", "vision/hand").replace("rx-0", "rx-1"))
    log.line(dropped())
    assert log.rejections.snapshot() == {"vision/hand from user 'viewer'": 1}
    # Beyond max_keys distinct labels, the user's other keys are counted together.
    for key in ("a", "b", "c", "a"):
        log.line(cached_decision("unauthorized", key))
        log.line(dropped())
    assert log.rejections.snapshot() == {
        "vision/hand from user 'viewer'": 1,
        "a from user 'viewer'": 2,
        "(other keys) from user 'viewer'": 2,
    }


@pytest.fixture
def router(tmp_path):
    """``aicub router`` with the deployment's zenoh settings, as the supervisor starts it."""
    d = load(tmp_path)
    port = free_port()
    argv = [sys.executable, "-m", "deploy.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"]
    for path, value in security.router_config(d).items():
        argv += ["--zenoh-config", f"{path}={json.dumps(value)}"]
    log_path = tmp_path / "router.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    buses: list[Bus] = []
    try:

        def router_up() -> bool:
            assert proc.poll() is None, "the router exited"
            return listening(port)

        wait_until("the router to listen", router_up, 20.0)
        yield f"tcp/127.0.0.1:{port}", buses, proc, log_path
    finally:
        for bus in buses:
            bus.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(20)


def login(endpoint: str, user: str) -> Bus:
    options = BusOptions(connect=[endpoint], user=user, password=f"{user}-pw")
    options.extra |= {"connect/timeout_ms": 3000, "connect/exit_on_failure": True}
    return Bus(options)


@pytest.mark.slow
def test_each_key_family_reaches_subscribers_only_from_its_publishers(router):
    endpoint, buses, proc, log_path = router
    received: list[tuple[str, str]] = []
    watcher = login(endpoint, "recorder")  # a user without any publication of its own
    buses.append(watcher)
    watcher.session.declare_subscriber(
        "**", lambda s: received.append((str(s.key_expr), s.payload.to_bytes().decode()))
    )
    sessions = {user: login(endpoint, user) for user in USERS}
    buses += sessions.values()
    time.sleep(0.5)  # the subscription reaches the router
    for user, bus in sessions.items():
        for key in EXPECTED:
            bus.session.put(key, user)
    # A service's queryable still answers every user (the recorder's status here).
    watcher.session.declare_queryable(
        "recorder/recorder/status", lambda q: q.reply(q.key_expr, b"ok")
    )
    time.sleep(0.3)
    answers = [r.ok for r in sessions["viewer"].session.get("recorder/recorder/status", timeout=3)]
    assert [a.payload.to_bytes() for a in answers if a is not None] == [b"ok"]
    # A controller's parameters answer the operators only: a gain moves the arm.
    sessions["arm"].session.declare_queryable(
        "controllers/arm/params", lambda q: q.reply(q.key_expr, b"p")
    )
    time.sleep(0.3)
    for user, answered in [("viewer", []), ("op", [b"p"])]:
        replies = sessions[user].session.get("controllers/arm/params", timeout=3)
        assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == answered, user

    expected = {(key, user) for key, users in EXPECTED.items() for user in users}
    deadline = time.monotonic() + 10.0
    while set(received) != expected and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)  # anything that should not arrive has had its chance
    got = set(received)
    assert got - expected == set(), "puts that should have been dropped"
    assert expected - got == set(), "puts of legitimate publishers that were dropped"
    tried = len(USERS) * len(EXPECTED)
    print(f"{tried} puts: {len(expected)} delivered, {tried - len(expected)} dropped")

    # The router's log names each denied key and user; allowed messages leave no line.
    text = log_path.read_text(errors="replace")
    for key, user in [
        ("icubSim/right_arm/command/arm", "viewer"),
        ("**", "sim"),
        ("vision/object", "op"),
    ]:
        line = f"rejected message on {key} from user {user!r}: access control denies Put (ingress)"
        assert line in text, line
    for key, user in expected:  # what got through is not reported as dropped
        assert f"rejected message on {key} from user {user!r}" not in text, (key, user)
    assert " is authorized to " not in text
    assert "Username(viewer)" not in text  # no raw zenoh trace line either

    # Rate-limited: a burst logs one line, the next report counts the rest.
    viewer = sessions["viewer"]
    burst = 300
    for _ in range(burst):
        viewer.session.put("vision/hand", b"fake")
    time.sleep(1.5)
    viewer.session.put("vision/hand", b"fake")
    label = "rejected message on vision/hand from user 'viewer'"

    def reported() -> tuple[int, int]:
        lines = [ln for ln in log_path.read_text(errors="replace").splitlines() if label in ln]
        more = sum(int(m) for ln in lines for m in re.findall(r"\+(\d+) more since", ln))
        return len(lines), more

    deadline = time.monotonic() + 10.0
    while sum(reported()) < burst + 1 and time.monotonic() < deadline:
        time.sleep(0.1)
    lines, more = reported()
    print(f"{burst + 1} denied puts on one key: {lines} log lines, {more} folded into them")
    assert lines + more == burst + 1
    assert lines <= 3

    # The router still stops cleanly (the log pipe is closed and drained).
    for bus in buses:
        bus.close()
    buses.clear()
    proc.send_signal(signal.SIGINT)
    assert proc.wait(20) == 0
    assert "listening on" in log_path.read_text()


def test_each_user_serves_and_announces_only_its_own_components_keys(tmp_path):
    d = load(tmp_path)
    declared = security.declarations(d)
    assert declared["sim"] == (["icubSim/**"], ["aicub/alive/sim"])
    assert declared["arm"] == (["controllers/arm/**"], ["aicub/alive/arm"])
    assert declared["recorder"] == (["recorder/recorder/**"], ["aicub/alive/recorder"])
    assert declared["supervisor"] == (["supervisor/**"], ["aicub/alive/**"])
    # A user's controller class serves its parameters; a program of one's own only announces.
    assert declared["mine"] == (["controllers/mine/**"], ["aicub/alive/mine"])
    assert declared["tool"] == ([], ["aicub/alive/tool"])
    assert "op" not in declared and "viewer" not in declared


#: Keys every user serves → the users whose replies an operator's query gets.
SERVED: dict[str, set[str]] = {
    "icubSim/right_arm/rpc": {"sim"},
    "icubSim/world/rpc": {"sim"},
    "vision/rpc": {"vision"},
    "controllers/arm/params": {"arm"},  # a controller's parameters (aicub param)
    "controllers/mine/params": {"mine"},
    "recorder/recorder/status": {"recorder"},
    "supervisor/acl/rpc": {"supervisor"},
}
#: Liveliness tokens every user declares → the users whose token a liveliness subscriber sees.
TOKENS: dict[str, set[str]] = {
    "aicub/alive/sim": {"sim", "supervisor"},
    "aicub/alive/arm": {"arm", "supervisor"},
    "aicub/alive/head": {"head", "supervisor"},
    "aicub/alive/tool": {"tool", "supervisor"},
    "aicub/alive/intruder": {"supervisor"},
}


@pytest.mark.slow
def test_only_a_keys_server_answers_and_only_a_component_announces_itself(router):
    endpoint, buses, _proc, log_path = router
    sessions = {user: login(endpoint, user) for user in USERS}
    buses += sessions.values()
    asked: dict[str, set[str]] = {}  # key → the users whose queryable a query reached
    for user, bus in sessions.items():
        for key in SERVED:

            def answer(query: zenoh.Query, user: str = user, key: str = key) -> None:
                asked.setdefault(key, set()).add(user)
                query.reply(key, user.encode())

            bus.session.declare_queryable(key, answer)
    watcher = login(endpoint, "op")
    buses.append(watcher)
    alive: set[str] = set()

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            alive.add(str(sample.key_expr))
        else:
            alive.discard(str(sample.key_expr))

    watcher.session.liveliness().declare_subscriber("aicub/alive/**", on_token, history=True)
    time.sleep(1.0)  # the declarations reach the router
    replies = {}
    for key in SERVED:
        got = watcher.session.get(key, timeout=3)
        replies[key] = {r.ok.payload.to_bytes().decode() for r in got if r.ok is not None}
    assert replies == SERVED, "replies from users who do not serve the key"
    assert asked == SERVED, "queries reached an intruder's queryable"

    # A token names no user: each user declares all of them in turn, alone.
    seen: set[tuple[str, str]] = set()
    for user, bus in sessions.items():
        tokens = [bus.session.liveliness().declare_token(key) for key in TOKENS]
        granted = {key for key, users in TOKENS.items() if user in users}
        wait_until(f"{user}'s granted tokens", lambda: granted <= alive, 10.0)  # noqa: B023
        time.sleep(0.3)  # a token that should not arrive has had its chance
        seen |= {(key, user) for key in alive}
        for token in tokens:
            token.undeclare()
        wait_until(f"{user}'s tokens gone", lambda: not alive, 10.0)
    expected = {(key, user) for key, users in TOKENS.items() for user in users}
    assert seen == expected, "tokens of users who are not that component"

    tried = len(USERS) * (len(SERVED) + len(TOKENS))
    granted_count = sum(map(len, SERVED.values())) + len(expected)
    print(
        f"{tried} queryables and tokens declared: {granted_count} granted, "
        f"{tried - granted_count} refused"
    )
    text = log_path.read_text(errors="replace")
    for key in ("icubSim/right_arm/rpc", "aicub/alive/sim"):
        line = f"rejected message on {key} from user 'viewer': access control denies"
        assert line in text, line


def test_in_lockstep_each_participant_answers_the_clock_under_its_own_name_only(tmp_path):
    """The robot server puts the ticks; each participant the supervisor starts in lockstep
    (not the replayer, not a program of one's own) its own ``done`` and member token, and
    asks the clock; the operators join as the experiment driver. In realtime: no clock key."""
    realtime = load(tmp_path)
    assert security.clock_members(realtime) == {}
    assert "icubSim/clock/tick" in security.publications(realtime)["sim"]  # harmless: unused
    sim = ComponentSpec("sim", "sim", settings={"clock": "lockstep"})
    write_secret_file(tmp_path / "users.txt", "".join(f"{u}:{u}-pw\n" for u in USERS))
    access_control = {"command_publishers": ["arm", "head", "mine"], "operators": ["op"]}
    d = deployment.load(
        write_deployment(
            tmp_path / "lockstep.toml",
            "acl",
            [sim, *COMPONENTS[1:]],
            security={"users_file": "users.txt", "access_control": access_control},
        )
    )
    members = {"vision": ["vision"], "arm": ["arm"], "head": ["head"], "recorder": ["recorder"]}
    members |= {"mine": ["mine"], "op": ["experiment"], "supervisor": ["experiment"]}
    assert security.clock_members(d) == members
    published = security.publications(d)
    declared = security.declarations(d)
    assert "icubSim/clock/done/vision" in published["vision"]
    assert "icubSim/clock/done/experiment" in published["op"]
    assert declared["arm"] == (
        ["controllers/arm/**"],
        ["aicub/alive/arm", "icubSim/clock/member/arm"],
    )
    assert declared["op"] == ([], ["icubSim/clock/member/experiment"])
    for user in ("replay", "tool", "viewer", "sim"):
        assert not any("/clock/" in k for k in published.get(user, []) if "tick" not in k)
    table = security.access_control(d)
    clock_subject = next(s for s in table["subjects"] if s["id"] == "clock_members")
    assert clock_subject["usernames"] == sorted(members)
