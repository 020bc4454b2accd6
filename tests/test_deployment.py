"""Deployment files: strict parsing, defaults, restart policy, derived zenoh settings."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pytest

from components.arm.node import build_parser, load_params
from deploy import security, supervisor
from deploy.deployment import DeploymentError, RestartPolicy, load, parse, shipped
from protocols.bus import BusOptions
from protocols.secrets import write_password_file, write_secret_file

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

COMMANDS = {"sim", "vision", "arm", "head", "control", "record"}

MINIMAL = """
[[component]]
name = "sim"
command = "sim"
"""


def parsed(text: str, path: Path = Path("/deploy/x.toml")):
    return parse(tomllib.loads(text), path, COMMANDS)


def error_of(text: str, path: Path = Path("/deploy/x.toml")) -> str:
    with pytest.raises(DeploymentError) as exc:
        parsed(text, path)
    return str(exc.value)


def test_minimal_file_gets_documented_defaults():
    d = parsed(MINIMAL)
    assert d.name == "x"  # the file's stem
    assert d.robot == "icubSim"
    assert d.router.listen == ("tcp/127.0.0.1:7447",)
    assert d.router.start and d.router.lease_ms == 1000
    (sim,) = d.components
    assert sim.restart == RestartPolicy("on-failure", 0.5, 8.0, 5, 60.0)
    assert sim.required and sim.autostart and sim.start_timeout_s == 60.0
    assert d.user_of(sim) is None  # no authentication


def test_defaults_table_applies_to_every_component_and_components_override_it():
    d = parsed(
        """
[defaults]
restart = "always"
max_restarts = 2
env = { A = "1", B = "2" }
[[component]]
name = "sim"
command = "sim"
[[component]]
name = "vision"
command = "vision"
restart = "never"
env = { B = "3" }
"""
    )
    sim, vision = d.components
    assert sim.restart.mode == "always" and sim.restart.max_restarts == 2
    assert vision.restart.mode == "never" and vision.restart.max_restarts == 2
    assert sim.env == {"A": "1", "B": "2"}
    assert vision.env == {"A": "1", "B": "3"}


def test_args_placeholders_are_filled_in():
    d = parsed(
        """
[[component]]
name = "recorder"
command = "record"
args = ["-o", "{run_dir}/record.mcap", "--name", "{name}", "--deployment", "{deployment_dir}/x"]
"""
    )
    argv = d.components[0].argv(Path("/runs/1"), d.directory)
    assert argv == [
        "record",
        "-o",
        "/runs/1/record.mcap",
        "--name",
        "recorder",
        "--deployment",
        "/deploy/x",
    ]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('name = "a"\nbogus = 1\n' + MINIMAL, "/deploy/x.toml: unknown field(s) 'bogus'"),
        (MINIMAL + 'restrat = "always"\n', "[component 'sim']: unknown field(s) 'restrat'"),
        (
            MINIMAL + 'restart = "sometimes"\n',
            "field 'restart': 'sometimes' is not one of always, on-failure, never",
        ),
        (MINIMAL + "max_restarts = -1\n", "[component 'sim']: field 'max_restarts': must be ≥ 0"),
        (MINIMAL + 'backoff_s = "fast"\n', "field 'backoff_s': expected a number, got str"),
        (MINIMAL + "backoff_s = 5.0\nbackoff_max_s = 1.0\n", "field 'backoff_max_s': must be ≥"),
        (MINIMAL + "required = 1\n", "field 'required': expected true or false, got int"),
        (MINIMAL + 'args = ["--x", 3]\n', "field 'args'[1]: expected a string, got int"),
        (MINIMAL + 'args = ["--x", ""]\n', "field 'args': item 1: must not be empty"),
        (MINIMAL + 'args = ["{rundir}/x"]\n', "field 'args[0]': unknown placeholder {rundir}"),
        (MINIMAL + 'controls = ["tail"]\n', "field 'controls': unknown part 'tail'"),
        (MINIMAL + 'controller = "ik"\n', "field 'controller': a controller kind needs"),
        (MINIMAL + 'connect = ["localhost"]\n', "field 'connect': 'localhost' is not a zenoh"),
        (MINIMAL + "env = { A = 1 }\n", "field 'env'.A: expected a string, got int"),
        (MINIMAL + MINIMAL, "[component 'sim']: field 'name': another component has this name"),
        ('[[component]]\nname = "sim"\n', "[component 'sim']: field 'command': missing"),
        (
            '[[component]]\nname = "s"\ncommand = "fly"\n',
            "[component 's']: field 'command': 'fly' is not an aicub component command",
        ),
        ('[[component]]\nname = "router"\ncommand = "sim"\n', "'router' is reserved"),
        ('[[component]]\nname = "a/b"\ncommand = "sim"\n', "field 'name': 'a/b': use letters"),
        (
            '[[component]]\nname = "vision"\ncommand = "vision"\ndepends_on = ["sim"]\n' + MINIMAL,
            "field 'depends_on': 'sim' is not a component listed before this one",
        ),
        ("[router]\nlisten = []\n" + MINIMAL, "[router]: field 'listen': needs at least one"),
        ("[router]\nlease_ms = 10\n" + MINIMAL, "[router]: field 'lease_ms': must be ≥ 100"),
        ('name = "x"\n', "no [[component]] tables"),
        (
            '[security]\naccess_control = { command_publishers = ["sim"] }\n' + MINIMAL,
            "access control matches zenoh users: it needs users_file",
        ),
        ('[security]\nusers_file = "nope.txt"\n' + MINIMAL, "field 'users_file': "),
    ],
)
def test_errors_name_the_file_the_table_and_the_field(text, expected):
    message = error_of(text)
    assert message.startswith("/deploy/x.toml")
    assert expected in message


@pytest.mark.parametrize(
    ("component", "expected"),
    [
        (
            'name = "eyes"\ncommand = "vision"',
            "[component 'eyes']: field 'name': `aicub vision` announces itself as 'vision' "
            "(aicub/alive/vision): name the component 'vision'",
        ),
        (
            'name = "arm_ai"\ncommand = "arm"\nargs = ["--name", "right_arm_ai"]',
            "[component 'arm_ai']: field 'args': --name 'right_arm_ai' would announce "
            "aicub/alive/right_arm_ai, not the component's name 'arm_ai'",
        ),
        (
            'name = "rec"\ncommand = "record"\nargs = ["--name=recorder"]',
            "field 'args': --name 'recorder' would announce aicub/alive/recorder",
        ),
        (
            'name = "echo"\ncommand = "echo"',
            "[component 'echo']: field 'command': 'echo' announces no liveliness token, so it "
            "cannot be a component",
        ),
    ],
)
def test_a_component_must_announce_its_own_name(component, expected):
    """Else the supervisor would wait start_timeout_s for a token that never comes."""
    with pytest.raises(DeploymentError) as exc:
        parse(tomllib.loads(f"[[component]]\n{component}\n"), Path("/x.toml"), COMMANDS | {"echo"})
    assert expected in str(exc.value)


def test_the_supervisor_passes_the_component_name_to_commands_that_take_one():
    d = parsed(
        """
[[component]]
name = "arm_ai"
command = "arm"
args = ["--arm", "right"]
[[component]]
name = "head"
command = "head"
args = ["--name", "{name}"]
[[component]]
name = "vision"
command = "vision"
"""
    )
    arm, head, vision = (c.argv(Path("/runs/1"), d.directory) for c in d.components)
    assert arm == ["arm", "--arm", "right", "--name", "arm_ai"]
    assert head == ["head", "--name", "head"]  # given: not twice
    assert vision == ["vision"]  # announces "vision" whatever it is told


def test_up_view_adds_the_live_view_as_a_component_the_robot_does_not_need():
    d = load(shipped("reach")).with_view(9190)
    view = d.component("view")
    assert view.argv(Path("/runs/1"), d.directory) == ["view", "--port", "9190", "--name", "view"]
    assert not view.required and view.autostart
    assert [c.name for c in d.components][:-1] == [
        c.name for c in load(shipped("reach")).components
    ]


def test_a_lockstep_robot_puts_the_loops_components_on_its_clock():
    d = parsed(
        """
[[component]]
name = "sim"
command = "sim"
clock = "lockstep"
[[component]]
name = "vision"
command = "vision"
[[component]]
name = "arm_ai"
command = "arm"
[[component]]
name = "recorder"
command = "record"
args = ["--clock", "realtime"]
"""
    )
    assert d.clock == "lockstep"
    sim, vision, arm, recorder = (c.argv(Path("/r"), d.directory, d.clock) for c in d.components)
    assert sim == ["sim", "--clock", "lockstep"]
    assert vision == ["vision", "--clock", "lockstep"]
    assert arm == ["arm", "--name", "arm_ai", "--clock", "lockstep"]
    assert recorder == ["record", "--clock", "realtime", "--name", "recorder"]  # its own say
    assert parsed(MINIMAL).clock == "realtime"
    assert parsed(MINIMAL).components[0].argv(Path("/r"), Path("/d")) == ["sim"]


def test_a_users_controller_class_runs_as_aicub_control_and_any_program_as_given():
    d = parsed(
        """
[[component]]
name = "sim"
command = "sim"
clock = "lockstep"
[[component]]
name = "reach"
controller = "examples.reach:ResolvedRateReach"
controls = ["torso", "right_arm"]
args = ["--hand", "right"]
[[component]]
name = "mine"
command = ["{python}", "{deployment_dir}/node.py", "--name", "{name}"]
args = ["--verbose"]
controls = ["head"]
controller = "gaze"
"""
    )
    _, reach, mine = d.components
    assert (reach.command, reach.controller) == ("control", "examples.reach:ResolvedRateReach")
    assert reach.argv(Path("/r"), d.directory, d.clock) == [
        "control",
        "examples.reach:ResolvedRateReach",
        "--hand",
        "right",
        "--name",
        "reach",
        "--clock",
        "lockstep",
    ]
    assert reach.program(Path("/r"), d.directory)[:3] == [sys.executable, "-m", "deploy.cli"]
    # A program is run as written: no --name, no --clock, not through the CLI.
    program = [sys.executable, "/deploy/node.py", "--name", "mine", "--verbose"]
    assert mine.argv(Path("/r"), d.directory, d.clock) == program
    assert mine.program(Path("/r"), d.directory, d.clock) == program


@pytest.mark.parametrize(
    ("table", "problem"),
    [
        (
            'name = "c"\ncommand = "arm"\ncontroller = "examples.reach:X"\ncontrols = ["head"]',
            "field 'controller': 'examples.reach:X' is a controller class (MODULE:CLASS), run by "
            "`aicub control`: leave `command` out",
        ),
        (
            'name = "c"\ncommand = "control"\ncontrols = ["head"]',
            "field 'controller': `aicub control` needs the controller class: '' is not "
            "MODULE:CLASS",
        ),
        (
            'name = "c"\ncontroller = "examples.reach:"\ncontrols = ["head"]',
            "'examples.reach:' is not MODULE:CLASS",
        ),
        ('name = "c"\ncommand = []', "field 'command': a program's argv needs at least"),
        ('name = "c"\ncommand = ["x", 1]', "field 'command'[1]: expected a string, got int"),
        ('name = "c"\ncommand = ["{nme}"]', "field 'command[0]': unknown placeholder {nme}"),
    ],
)
def test_a_controller_class_or_a_program_that_cannot_run_is_refused(table, problem):
    assert problem in error_of(f"[[component]]\n{table}\n")


@pytest.mark.parametrize(
    ("table", "problem"),
    [
        ('name = "vision"\ncommand = "vision"\nclock = "lockstep"', "only the robot server"),
        ('name = "sim"\ncommand = "sim"\nclock = "fast"', "'fast' is not a clock mode"),
    ],
)
def test_a_clock_anywhere_but_the_robot_or_of_no_mode_is_refused(table, problem):
    assert problem in error_of(f"[[component]]\n{table}\n")


def test_not_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(DeploymentError, match=r"bad.toml: not valid TOML"):
        load(bad, COMMANDS)
    with pytest.raises(DeploymentError, match=r"missing.toml: cannot read"):
        load(tmp_path / "missing.toml", COMMANDS)


def test_restart_backoff_doubles_and_the_budget_counts_only_the_window():
    p = RestartPolicy("on-failure", backoff_s=0.5, backoff_max_s=3.0, max_restarts=3, window_s=10)
    assert [p.delay([0.0] * k, now=1.0) for k in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    assert not p.exhausted([1.0, 2.0], now=3.0)
    assert p.exhausted([1.0, 2.0, 3.0], now=3.0)
    assert not p.exhausted([1.0, 2.0, 3.0], now=11.5)  # the first fell out of the window
    assert p.delay([1.0, 2.0, 3.0], now=11.5) == 2.0  # two restarts left in it
    assert p.wants_restart(1) and p.wants_restart(None) and not p.wants_restart(0)
    assert RestartPolicy("always").wants_restart(0)
    assert not RestartPolicy("never").wants_restart(1)


def test_wildcard_listen_is_reached_on_loopback():
    d = parsed('[router]\nlisten = ["tcp/0.0.0.0:7447", "tcp/[::]:7448"]\n' + MINIMAL)
    assert d.router.client_endpoints() == ["tcp/127.0.0.1:7447", "tcp/[::1]:7448"]


def secured(tmp_path: Path, extra: str = "") -> str:
    write_secret_file(tmp_path / "users.txt", "supervisor:s\nsim:p1\narm:p2\nop:p3\n")
    return f"""
[security]
users_file = "users.txt"
access_control = {{ command_publishers = ["arm"], operators = ["op"] }}
{extra}
[[component]]
name = "sim"
command = "sim"
[[component]]
name = "arm"
command = "arm"
controls = ["torso", "right_arm"]
"""


def test_security_users_passwords_and_access_control(tmp_path):
    d = parsed(secured(tmp_path), tmp_path / "s.toml")
    assert d.security.passwords == {"supervisor": "s", "sim": "p1", "arm": "p2", "op": "p3"}
    sim, arm = d.components
    assert d.user_of(sim) == "sim"
    assert d.user_of(arm) == "arm"
    router = security.router_config(d)
    assert router["transport/auth/usrpwd/dictionary_file"] == str(tmp_path / "users.txt")
    acl = router["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"
    subjects = {s["id"]: s.get("usernames") for s in acl["subjects"]}
    assert subjects == {
        "everyone": None,
        "command_publishers": ["arm"],
        "operators": ["op", "supervisor"],
        "user:arm": ["arm"],
        "user:op": ["op"],
        "user:sim": ["sim"],
        "user:supervisor": ["supervisor"],
    }
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["command:arm"]["key_exprs"] == [
        "icubSim/torso/command/arm",
        "icubSim/right_arm/command/arm",
    ]
    assert rules["command:arm"]["messages"] == ["put", "delete"]
    policies = {p["id"]: (p["rules"], p["subjects"]) for p in acl["policies"]}
    assert policies["commands"] == (["robot_rpc"], ["command_publishers"])
    # Each user its own rules: what it publishes, serves, and the token it announces.
    assert policies["user:sim"] == (["publish:sim", "serve:sim", "token:sim"], ["user:sim"])
    assert policies["user:arm"][0][0] == "command:arm"
    assert policies["user:op"] == (["publish:op"], ["user:op"])
    assert rules["serve:sim"]["messages"] == ["declare_queryable", "reply"]
    assert rules["token:arm"]["key_exprs"] == ["aicub/alive/arm"]
    assert "declare_queryable" not in rules["declare"]["messages"]
    # Nobody gets put on command keys through the open rules.
    assert not any("/command" in k for k in rules["open"]["key_exprs"])


def test_users_file_must_list_every_user(tmp_path):
    text = secured(tmp_path).replace('command = "sim"', 'command = "sim"\nuser = "robot"')
    message = error_of(text, tmp_path / "s.toml")
    assert "has no entry for user 'robot' (component 'sim')" in message
    write_secret_file(tmp_path / "users.txt", "sim\n")
    assert "users.txt:1: expected user:password" in error_of(text, tmp_path / "s.toml")


def test_access_control_gives_a_users_controller_its_own_keys_and_a_program_none(tmp_path):
    text = secured(tmp_path) + (
        '[[component]]\nname = "reach"\ncontroller = "examples.reach:ResolvedRateReach"\n'
        'controls = ["right_arm"]\nautostart = false\n'
        '[[component]]\nname = "tool"\ncommand = ["tool"]\n'
    )
    (tmp_path / "users.txt").write_text(
        (tmp_path / "users.txt").read_text() + "reach:p4\ntool:p5\n"
    )
    text = text.replace('command_publishers = ["arm"]', 'command_publishers = ["reach"]')
    d = parsed(text, tmp_path / "s.toml")
    grants = security.publications(d)
    assert grants["reach"] == ["controllers/reach/**"]
    assert "tool" not in grants  # a program publishes nowhere unless named in `publishers`
    subjects = {s["id"]: s.get("usernames") for s in security.access_control(d)["subjects"]}
    assert subjects["command_publishers"] == ["reach"]


def test_access_control_names_components(tmp_path):
    text = secured(tmp_path).replace('command_publishers = ["arm"]', 'command_publishers = ["ik"]')
    assert "command_publishers: 'ik' is not a component" in error_of(text, tmp_path / "s.toml")


def test_tls_needs_tls_endpoints_and_existing_files(tmp_path):
    for name in ("cert.pem", "key.pem", "ca.pem"):
        (tmp_path / name).write_text("x")
    tls = 'tls = { certificate = "cert.pem", private_key = "key.pem", root_ca = "ca.pem" }'
    text = secured(tmp_path, tls)
    message = error_of(text, tmp_path / "s.toml")
    assert "[router]: listen: ['tcp/127.0.0.1:7447'] is not a tls/ endpoint" in message
    d = parsed('[router]\nlisten = ["tls/127.0.0.1:7447"]\n' + text, tmp_path / "s.toml")
    assert d.security.tls is not None and d.security.tls.root_ca == tmp_path / "ca.pem"
    router = security.router_config(d)
    assert router["transport/link/tls/listen_certificate"] == str(tmp_path / "cert.pem")
    options = security.client_options(d, "arm", ["tls/127.0.0.1:7447"])
    assert options.tls_root_ca == str(tmp_path / "ca.pem")
    missing = text.replace('"ca.pem"', '"none.pem"')
    assert "field 'root_ca': " in error_of(missing, tmp_path / "s.toml")
    mtls = text.replace('root_ca = "ca.pem"', 'root_ca = "ca.pem", mtls = true')
    assert "field 'mtls': needs client_certificate" in error_of(
        '[router]\nlisten = ["tls/127.0.0.1:7447"]\n' + mtls, tmp_path / "s.toml"
    )


def test_components_link_directly_on_one_host_without_security(tmp_path):
    """``[router] links``: direct by default where nothing is against it, and then every
    component (not the supervisor, nor a component of another router) gets ``--direct``."""
    d = parsed(MINIMAL)
    assert d.router.links is None and d.direct_links
    options = security.client_options(d, None, d.router.client_endpoints(), direct_if_allowed=True)
    assert options.direct and "--direct" in security.command_line(options)
    assert not security.client_options(d, None, d.router.client_endpoints()).direct
    far_router = ["tcp/127.0.0.1:7447", "tcp/10.0.0.9:7447"]
    assert not security.client_options(d, None, far_router, direct_if_allowed=True).direct
    assert not parsed('[router]\nlinks = "routed"\n' + MINIMAL).direct_links
    # Where the router is reached off loopback, links to other routers, or with security:
    # routed, and an error if direct is asked for. Listening on every interface, the local
    # components still reach it on loopback.
    assert not parsed('[router]\nlisten = ["tcp/10.0.0.2:7447"]\n' + MINIMAL).direct_links
    assert parsed('[router]\nlisten = ["tcp/0.0.0.0:7447"]\n' + MINIMAL).direct_links
    bridged = '[router]\nconnect = ["tcp/10.0.0.3:7447"]\n'
    assert not parsed(bridged + MINIMAL).direct_links
    assert "field 'links': direct links are for one host: the router links to other routers" in (
        error_of(bridged + 'links = "direct"\n' + MINIMAL)
    )
    secure = parsed(secured(tmp_path), tmp_path / "s.toml")
    assert not secure.direct_links
    assert not security.client_options(
        secure, "arm", ["tcp/127.0.0.1:7447"], direct_if_allowed=True
    ).direct
    asked = error_of('[router]\nlinks = "direct"\n' + secured(tmp_path), tmp_path / "s.toml")
    assert asked == (
        f"{tmp_path / 's.toml'} [router]: field 'links': direct links would bypass the router's"
        " authentication, TLS and access control (with those every message goes through the"
        " router)"
    )
    far = error_of('[router]\nlisten = ["tcp/10.0.0.2:7447"]\nlinks = "direct"\n' + MINIMAL)
    assert "field 'links': direct links are for one host: 'tcp/10.0.0.2:7447'" in far
    bogus = error_of('[router]\nlinks = "mesh"\n' + MINIMAL)
    assert "field 'links': 'mesh' is not one of direct, routed" in bogus


def test_client_command_line_round_trips_through_bus_options(tmp_path):
    d = parsed(secured(tmp_path), tmp_path / "s.toml")
    options = security.client_options(d, "arm", ["tcp/127.0.0.1:9000", "tcp/127.0.0.1:9001"])
    parser = argparse.ArgumentParser()
    BusOptions.add_arguments(parser)
    password_file = tmp_path / "credentials" / "arm"
    write_password_file(password_file, options.password)
    argv = security.command_line(options, password_file)
    assert "p2" not in argv  # the password travels in its file only
    again = BusOptions.from_args(parser.parse_args(argv))
    assert again == options
    assert again.password == "p2"
    assert again.extra == {"transport/link/tx/lease": 1000}
    with pytest.raises(ValueError, match="needs a password file"):
        security.command_line(options)


def test_shipped_deployments_are_valid():
    for name in ("reach", "reach-ik"):
        d = load(shipped(name))
        assert d.name == name
        arms = [c for c in d.components if "right_arm" in c.controls]
        assert {c.controller for c in arms} == {"active-inference", "ik"}
        assert [c.autostart for c in arms].count(True) == 1
        assert {c.name for c in d.components} >= {"sim", "vision", "head", "recorder"}


def test_both_arms_deployment_gives_each_part_one_owner_whose_belief_it_is_in():
    """The torso is the right arm's: in its controls and its belief; the left arm's belief and
    commands leave it out (it sees the torso through the encoders)."""
    d = load(shipped("both-arms"))
    owners = [(part, c.name) for c in d.components for part in c.controls]
    assert sorted(owners) == [
        ("head", "head"),
        ("left_arm", "arm_left"),
        ("right_arm", "arm_right"),
        ("torso", "arm_right"),
    ]
    for c in d.components:
        if c.command == "arm":
            args = build_parser().parse_args(list(c.args))
            belief_parts = {j.split("/")[0] for j in load_params(args).joint_ids(args.arm)}
            assert belief_parts == set(c.controls), c.name


def test_up_with_a_listen_that_is_no_endpoint_says_so(capsys):
    with pytest.raises(SystemExit) as exc:
        supervisor.main(["reach", "--listen", "localhost"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument --listen: 'localhost' is not a zenoh endpoint like tcp/" in err
    assert "Traceback" not in err


def test_two_started_controllers_of_one_part_are_refused(tmp_path):
    text = (
        MINIMAL
        + """
[[component]]
name = "arm_ai"
command = "arm"
controls = ["torso", "right_arm"]

[[component]]
name = "arm_ik"
command = "arm"
controls = ["right_arm"]
"""
    )
    assert error_of(text, tmp_path / "d.toml") == (
        f"{tmp_path / 'd.toml'} [component 'arm_ik']: field 'controls': part 'right_arm' is "
        "already controlled by 'arm_ai', started too (make one a swap standby: autostart = false)"
    )
    standby = text.replace(
        'controls = ["right_arm"]', 'controls = ["right_arm"]\nautostart = false'
    )
    assert [c.name for c in parsed(standby, tmp_path / "d.toml").components][-2:] == [
        "arm_ai",
        "arm_ik",
    ]
