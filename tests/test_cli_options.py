"""Bad command-line options and a missing router: a one-line error naming what is wrong, an
exit code (2: bad option, 1: runtime failure), never a traceback and never a hang."""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from deploy import cli
from deploy.harness import ROOT, free_port
from deploy.router import router_options
from protocols.bus import DEFAULT_ENDPOINT, BusOptions, endpoint_problem, is_loopback


def aicub(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "deploy.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def error_line(capsys, argv: list[str]) -> tuple[int, str]:
    """Run ``aicub argv`` in this process; its exit code and its last line on stderr."""
    with pytest.raises(SystemExit) as exited:
        cli.main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    code = exited.value.code
    if isinstance(code, str):  # SystemExit("message"): Python prints it and exits 1
        return 1, code
    return code, err.strip().splitlines()[-1]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["echo", "x", "--connect", "garbage"], "argument --connect: 'garbage' is not a zenoh"),
        (["topics", "--connect", "tcp/127.0.0.1"], "argument --connect: 'tcp/127.0.0.1' is not"),
        (["snapshot", "--connect", "tcp/h:99999"], "argument --connect: 'tcp/h:99999' is not"),
        (["sim", "--connect", "garbage"], "argument --connect: 'garbage' is not a zenoh"),
        (["ps", "--connect", "garbage"], "argument --connect: 'garbage' is not a zenoh"),
        (["router", "--listen", "garbage"], "argument --listen: 'garbage' is not a zenoh"),
        (["up", "reach", "--listen", "garbage"], "argument --listen: 'garbage' is not a zenoh"),
        (["echo", "a//b"], "argument key: 'a//b' is not a zenoh key expression"),
        (["echo", "x", "--timeout", "-1"], "argument --timeout: '-1': seconds must be"),
        (["echo", "x", "--count", "-3"], "argument --count: '-3': must be ≥ 0"),
        (["pub", "k", "{}", "--rate", "0"], "argument --rate: '0': Hz must be finite and > 0"),
        (["call", "k", "{}", "--timeout", "-1"], "argument --timeout: '-1': seconds must be"),
        (["param", "tune", "arm"], "argument action: invalid choice: 'tune'"),
        (["param", "set", "arm", "sigma_p"], "set needs NAME and VALUE"),
        (["param", "get", "arm"], "get needs the parameter's NAME"),
        (["param", "list", "arm", "--at", "1"], "list takes no VALUE or --at"),
        (["target", "arm", "x", "1", "2"], "argument position: invalid float value: 'x'"),
        (["object", "1", "2"], "the following arguments are required: z"),
        (["topics", "--key", "a/**/**b"], "argument --key: 'a/**/**b' is not a zenoh key"),
        (["topics", "--duration", "-1"], "argument --duration: '-1': seconds must be"),
        (["topics", "--duration", "inf"], "argument --duration: 'inf': seconds must be"),
        (["topics", "--duration", "0"], "argument --duration: '0': seconds must be"),
        (["snapshot", "--timeout", "x"], "argument --timeout: 'x' is not a number of seconds"),
        (["snapshot", "-o", "pyproject.toml"], "argument -o/--output: 'pyproject.toml' exists"),
        (["arm", "--target", "0", "0"], "--target: 3 finite numbers in 3d"),
        (["arm", "--target", "0", "0", "nan"], "--target: 3 finite numbers in 3d"),
        (["arm", "--space", "2d", "--target", "1", "2", "3"], "--target: 2 finite numbers in 2d"),
        (["arm", "--controller", "ik", "--target", "0", "0", "0"], "--target: the active"),
        (["arm", "--attractor", "object", "--target", "0", "0", "0"], "a start target needs"),
    ],
)
def test_a_bad_option_is_an_argparse_error_naming_it(capsys, monkeypatch, argv, expected):
    monkeypatch.chdir(ROOT)
    code, line = error_line(capsys, argv)
    assert code == 2
    assert line.startswith(f"aicub {argv[0]}: error: {expected}")


def test_a_bad_zenoh_config_entry_is_named_before_any_session_opens(capsys):
    code, line = error_line(capsys, ["echo", "x", "--zenoh-config", "no/such/entry=1"])
    assert code == 1 and line.startswith("--zenoh-config 'no/such/entry=1': ")
    code, line = error_line(capsys, ["topics", "--zenoh-config", "transport/link/tx/lease=[]"])
    assert code == 1 and "transport/link/tx/lease=[]" in line


@pytest.mark.parametrize(
    "endpoint",
    [DEFAULT_ENDPOINT, "tls/robot.lan:7447", "tcp/[::1]:7448", "udp/10.0.0.2:0", "tcp/h:65535"],
)
def test_endpoints_of_every_protocol_and_address_kind_pass(endpoint):
    assert endpoint_problem(endpoint) is None


@pytest.mark.parametrize(
    "endpoint", ["garbage", "tcp/127.0.0.1", "tcp/:", "127.0.0.1:7447", "TCP/h:1", "tcp/h:65536"]
)
def test_endpoints_without_protocol_address_and_port_are_refused(endpoint):
    assert (
        endpoint_problem(endpoint)
        == f"{endpoint!r} is not a zenoh endpoint like tcp/127.0.0.1:7447"
    )


def test_router_help_is_for_its_user_not_its_internals(capsys):
    with pytest.raises(SystemExit) as exited:
        cli.main(["router", "--help"])
    out = capsys.readouterr().out
    assert exited.value.code == 0
    assert "--listen ENDPOINT" in out
    assert "Msg intercepted" not in out and "fd 1" not in out and len(out.splitlines()) < 20


def test_the_default_client_config_is_one_router_with_no_scouting():
    conf = json.loads(str(BusOptions().zenoh_config()))
    assert conf["mode"] == "client"
    assert conf["connect"]["endpoints"] == [DEFAULT_ENDPOINT] == ["tcp/127.0.0.1:7447"]
    assert conf["scouting"]["multicast"]["enabled"] is False
    assert conf["scouting"]["gossip"]["enabled"] is False
    assert conf["connect"]["timeout_ms"] == -1  # a component waits for its router forever


def test_a_direct_session_is_a_peer_that_listens_on_loopback_only():
    """``--direct``: a peer the router introduces to the others (gossip), reachable only from
    this host, still waiting for its router forever."""
    conf = json.loads(str(BusOptions(direct=True).zenoh_config()))
    assert conf["mode"] == "peer"
    assert conf["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
    assert conf["connect"]["endpoints"] == [DEFAULT_ENDPOINT]
    assert conf["scouting"]["gossip"]["enabled"] is True
    assert conf["scouting"]["multicast"]["enabled"] is False
    assert conf["connect"]["timeout_ms"] == -1


@pytest.mark.parametrize(
    "args, reason",
    [
        (["--connect", "tcp/10.1.2.3:7447"], "direct links are for one host: 'tcp/10.1.2.3:7447'"),
        (["--connect", "tcp/127.x.example:7447"], "direct links are for one host: 'tcp/127.x"),
        (["--connect", "tls/127.0.0.1:7447"], "direct links are for one host: 'tls/127.0.0.1"),
        (["--user", "arm"], "direct links would bypass the router's authentication"),
        (["--tls-root-ca", "ca.pem"], "direct links would bypass the router's authentication"),
        (
            ["--zenoh-config", 'transport/auth/usrpwd/user="arm"'],
            "direct links would bypass the router's authentication",
        ),
    ],
)
def test_direct_links_off_this_host_or_beside_security_are_refused(capsys, args, reason):
    code, line = error_line(capsys, ["echo", "x", "--direct", *args])
    assert code == 1 and line.startswith(f"--direct: {reason}")


@pytest.mark.parametrize(
    "endpoint, loopback",
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.4.5:1", True),
        ("tcp/[::1]:7447", True),
        ("tcp/localhost:7447", True),
        ("tcp/127.evil.example:7447", False),
        ("tcp/10.0.0.2:7447", False),
        ("tcp/[::]:7447", False),
        ("tcp/robot.lan:7447", False),
    ],
)
def test_loopback_endpoints_are_told_by_their_address_not_its_prefix(endpoint, loopback):
    assert is_loopback(endpoint) is loopback


def test_a_router_connects_to_no_other_router():
    """Two deployments on one host stay apart: a router joined the default router's port
    (tcp/127.0.0.1:7447) when it was not started on it, and bridged the two."""
    conf = json.loads(
        str(router_options([]).zenoh_config(mode="router", listen=["tcp/127.0.0.1:7450"]))
    )
    assert conf["mode"] == "router"
    assert conf["connect"]["endpoints"] == []
    assert conf["listen"]["endpoints"] == ["tcp/127.0.0.1:7450"]
    assert conf["scouting"]["multicast"]["enabled"] is False


def test_a_tool_with_no_router_says_so_and_exits_1():
    """No router on the port: ``echo`` gives up after its connect timeout (5 s) with exit 1,
    instead of waiting forever (its own ``--timeout`` counts only once connected)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    started = time.monotonic()
    out = aicub("echo", "x", "--timeout", "1", "--connect", endpoint)
    assert time.monotonic() - started < 40  # generous: the give-up is the point, not speed
    assert out.returncode == 1
    assert f"aicub echo: cannot reach the router at {endpoint}" in out.stderr
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_a_router_on_a_busy_port_says_so_and_exits_1():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = aicub("router", "--listen", f"tcp/127.0.0.1:{port}")
    assert out.returncode == 1
    errors = [line for line in out.stderr.splitlines() if " ERROR " in line]
    assert len(errors) == 1 and "Traceback" not in out.stderr
    assert f"cannot listen on --listen tcp/127.0.0.1:{port}" in errors[0]
    assert "Address already in use" in errors[0]


def test_a_component_says_which_router_it_waits_for(tmp_path):
    """With no router, a component keeps waiting (a supervisor decides when to give up), and
    its log says what for."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    program = (
        "from protocols.bus import BusOptions\n"
        "from protocols.component import run_component\n"
        f"run_component('probe', BusOptions(connect=[{endpoint!r}]), lambda bus, stop: None)\n"
    )
    log_path = tmp_path / "probe.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-c", program],
            cwd=ROOT,
            stderr=log,
            start_new_session=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
    try:
        deadline = time.monotonic() + 30
        while f"connecting to the router at {endpoint}" not in log_path.read_text():
            assert proc.poll() is None, log_path.read_text()
            assert time.monotonic() < deadline, log_path.read_text()
            time.sleep(0.1)
        time.sleep(1.0)
        assert proc.poll() is None  # still waiting for its router
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_bus_arguments_keep_their_endpoints():
    parser = argparse.ArgumentParser()
    BusOptions.add_arguments(parser)
    args = parser.parse_args(["--connect", "tcp/[::1]:7448", "--connect", "tls/a.b:1"])
    assert BusOptions.from_args(args).connect == ["tcp/[::1]:7448", "tls/a.b:1"]


@pytest.mark.parametrize(
    ("argv", "package"),
    [(["export", "--foxglove", "r.mcap"], "foxglove"), (["view", "--port", "1"], "websockets")],
)
def test_a_command_whose_extra_is_not_installed_says_which_to_install(argv, package):
    """Without the [view] extra, ``aicub view`` and ``aicub export`` name the package and the
    install command in one line (exit 2), not a traceback."""
    code = (
        f"import sys; sys.modules[{package!r}] = None; from deploy.cli import main; "
        f"sys.exit(main({argv!r}))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert f"needs '{package}'" in line and "pip install -e '.[view]'" in line
