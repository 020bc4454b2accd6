"""The supervisor on real processes: ``aicub up`` with a router, the robot server and vision."""

from __future__ import annotations

import itertools
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from components.records.reader import Recording
from deploy import control
from deploy.harness import (
    ROOT,
    ComponentSpec,
    Deployed,
    free_port,
    running,
    start_deployment,
    tcp_ports,
    wait_until,
    write_deployment,
)
from protocols import keys
from protocols.messages import Observation

pytestmark = pytest.mark.slow

SIM = ComponentSpec("sim", "sim", ["--rtf", "1.0"])
VISION = ComponentSpec("vision", "vision")
#: Short restart delays and stop timeouts, so that crash loops and stops take seconds.
FAST_RESTARTS = {
    "router": {"lease_ms": 1000},
    "supervisor": {"stop_timeout_s": 5, "kill_timeout_s": 2},
    "defaults": {"backoff_s": 0.2, "backoff_max_s": 1.0, "max_restarts": 3, "restart_window_s": 60},
}


@pytest.fixture
def deploy(tmp_path):
    started: list[Deployed] = []

    def start(*components: ComponentSpec) -> Deployed:
        d = start_deployment(tmp_path, "test", components, **FAST_RESTARTS)
        started.append(d)
        return d

    yield start
    for d in started:
        d.close()


def pids_of(status) -> set[int]:
    return {u["pid"] for u in status["units"] if u["pid"]}


def argv_of(pid: int) -> list[str]:
    return Path(f"/proc/{pid}/cmdline").read_text().split("\0")


def linked(a: int, b: int) -> bool:
    """Whether processes ``a`` and ``b`` hold a TCP connection to each other's listening port."""
    pa, pb = tcp_ports(a), tcp_ports(b)
    return bool(pa.connected_to & pb.listening or pb.connected_to & pa.listening)


def test_components_link_to_each_other_directly_unless_routed(tmp_path, deploy):
    """By default (one host, no security) the sim and vision exchange states and images over a
    link of their own, not through the router; ``[router] links = "routed"`` keeps them to the
    router. Either way vision sees the robot's hand (its observations reach our session, the
    router's client)."""

    def seen(d: Deployed) -> list[Observation]:
        hands: list[Observation] = []
        d.bus().subscribe(keys.VISION_HAND, Observation, lambda _k, m: hands.append(m))
        return hands

    d = deploy(SIM, VISION)
    pids = {u["name"]: u["pid"] for u in d.wait_up()["units"]}
    hands = seen(d)
    wait_until("sim and vision to link", lambda: linked(pids["sim"], pids["vision"]), 20.0)
    assert d.port in tcp_ports(pids["vision"]).connected_to  # and still on the router
    assert "--direct" in argv_of(pids["vision"])
    wait_until("vision to see the hand", lambda: any(m.xyz is not None for m in hands), 20.0)

    tables = FAST_RESTARTS | {"router": {"lease_ms": 1000, "links": "routed"}}
    routed = start_deployment(tmp_path / "routed", "routed", [SIM, VISION], **tables)
    try:
        pids = {u["name"]: u["pid"] for u in routed.wait_up()["units"]}
        hands = seen(routed)
        wait_until("vision to see the hand", lambda: any(m.xyz is not None for m in hands), 20.0)
        # Peers link well under a second after they start (above); these had seconds.
        assert not linked(pids["sim"], pids["vision"])
        assert tcp_ports(pids["vision"]).connected_to == {routed.port}
        assert "--direct" not in argv_of(pids["vision"])
    finally:
        routed.close()


def test_up_ps_down_leaves_no_process(deploy):
    d = deploy(SIM, VISION)
    status = d.wait_up()
    assert d.states(status) == {"router": "running", "sim": "running", "vision": "running"}
    assert all(u["alive"] for u in status["units"] if u["name"] != "router")

    ps = d.cli("ps")
    assert ps.returncode == 0, ps.stderr
    *table, legend, clock = ps.stdout.splitlines()
    assert legend.startswith("(*") and clock.startswith("clock realtime  sim time ")
    rows = {line.split()[0]: line.split() for line in table[2:]}
    assert set(rows) == {"router", "sim", "vision"}
    for u in status["units"]:
        assert rows[u["name"]][1] == "running"
        assert rows[u["name"]][2] == str(u["pid"])

    # Each process's output is in its log file, and was shown prefixed on the console.
    logs = d.run_dir / "logs"
    assert "aicub.sim" in (logs / "sim.log").read_text()
    assert "listening on" in (logs / "router.log").read_text()
    assert "vision | " in d.log()
    assert (d.run_dir / "deployment.toml").read_text() == d.path.read_text()

    pids = pids_of(status) | {d.proc.pid}
    down = d.cli("down")
    assert down.returncode == 0, down.stderr
    assert d.proc.wait(30) == 0
    assert d.wait_gone(pids, timeout=5) == set()


def test_components_start_in_waves_of_what_their_dependencies_allow(deploy):
    head = ComponentSpec("head", "head")
    after_sim = ComponentSpec("vision", "vision", depends_on=["sim"])
    d = deploy(SIM, head, after_sim)
    d.wait_up()
    events = [
        line.split("aicub.supervisor: ", 1)[1].split(" (")[0]
        for line in d.log().splitlines()
        if "aicub.supervisor: started " in line or " is live (" in line
    ]
    # sim and head are spawned together, before either is waited for; vision once sim is live.
    assert events.index("started head") < events.index("sim is live")
    assert events.index("sim is live") < events.index("started vision")


def test_a_component_that_fails_to_start_fails_its_dependants_and_no_other(deploy):
    broken = ComponentSpec(
        "broken", "head", ["--no-such-option"], settings={"required": False, "max_restarts": 0}
    )
    after_broken = ComponentSpec(
        "after",
        "head",
        ["--name", "{name}"],
        depends_on=["broken"],
        settings={"required": False},
    )
    after_sim = ComponentSpec("vision", "vision", depends_on=["sim"])
    d = deploy(SIM, broken, after_broken, after_sim)
    status = d.wait_up()
    assert d.states(status) == {
        "router": "running",
        "sim": "running",
        "broken": "failed",
        "after": "failed",
        "vision": "running",
    }
    out = d.log()
    assert "after depends on broken, which is failed (not required: going on without it)" in out
    assert "deployment test: up in" in out and "without broken, after" in out


def test_control_clients_given_a_file_address_that_deployment_only(deploy, tmp_path):
    d = deploy(VISION)
    d.wait_up()
    other = write_deployment(tmp_path / "other.toml", "other", [VISION])
    for op in (("down",), ("stop", "vision"), ("swap", "right_arm", "ik")):
        wrong = d.cli(*op, "-f", str(other))
        assert wrong.returncode == 1
        assert "no supervisor answered" in wrong.stderr, wrong.stderr
    assert d.states(d.status()) == {"router": "running", "vision": "running"}
    down = d.cli("down", "-f", str(d.path))
    assert down.returncode == 0, down.stderr
    assert "test: stopping" in down.stdout
    assert d.proc.wait(30) == 0


def test_sigkill_of_a_component_gets_it_restarted(deploy):
    d = deploy(SIM, VISION)
    d.wait_up()
    vision = d.unit("vision")
    os.kill(vision["pid"], signal.SIGKILL)
    t0 = time.monotonic()
    status = d.wait_for(
        "vision to come back",
        lambda s: any(
            u["name"] == "vision"
            and u["state"] == "running"
            and u["pid"] != vision["pid"]
            and u["alive"]
            for u in s["units"]
        ),
        timeout=60,
    )
    print(f"vision live again {time.monotonic() - t0:.2f} s after SIGKILL")
    again = next(u for u in status["units"] if u["name"] == "vision")
    assert again["restarts"] == 1
    assert "SIGKILL" in again["last_exit"]
    assert not running(vision["pid"])
    assert d.states(status)["sim"] == "running"


def test_sigstopped_component_is_replaced_after_its_lease(deploy):
    d = deploy(VISION)
    d.wait_up()
    vision = d.unit("vision")
    os.kill(vision["pid"], signal.SIGSTOP)
    status = d.wait_for(
        "the stopped vision to be replaced",
        lambda s: any(
            u["name"] == "vision" and u["pid"] not in (None, vision["pid"]) and u["alive"]
            for u in s["units"]
        ),
        timeout=60,
    )
    again = next(u for u in status["units"] if u["name"] == "vision")
    assert "liveliness token lost" in again["last_exit"]
    assert again["restarts"] == 1
    assert not running(vision["pid"])


def test_crash_loop_is_marked_failed_after_its_restart_budget(deploy):
    crashing = ComponentSpec(
        "broken", "head", ["--no-such-option"], settings={"required": False, "max_restarts": 3}
    )
    d = deploy(VISION, crashing)
    status = d.wait_up()
    states = d.states(status)
    assert states == {"router": "running", "vision": "running", "broken": "failed"}
    broken = d.unit("broken")
    assert broken["restarts"] == 3
    assert broken["pid"] is None
    assert "unrecognized arguments: --no-such-option" in broken["failure"]
    assert "gave up after 3 restarts within 60 s" in broken["failure"]
    # The delay doubles with each restart in the window (backoff_s 0.2, max 1.0), and the
    # supervisor does wait that long between the death and the next start.
    events = [
        (_clock(line), line)
        for line in d.log().splitlines()
        if "aicub.supervisor: broken died" in line or "aicub.supervisor: started broken" in line
    ]
    delays = [float(line.rsplit("restarting in ", 1)[1].split()[0]) for _, line in events
              if "died" in line]  # fmt: skip
    assert delays == [0.2, 0.4, 0.8]
    waited = [b[0] - a[0] for a, b in itertools.pairwise(events) if "died" in a[1]]
    assert len(waited) == 3
    assert all(w >= delay - 0.01 for w, delay in zip(waited, delays, strict=True)), waited
    # The failed component stays failed; the rest keeps running.
    time.sleep(2.0)
    assert d.states(d.status()) == states


def test_required_component_that_cannot_start_stops_the_deployment(deploy):
    crashing = ComponentSpec("broken", "head", ["--no-such-option"], settings={"max_restarts": 1})
    d = deploy(VISION, crashing)
    assert d.proc.wait(60) == 1
    out = d.log()
    assert "deployment test did not start: broken did not come up" in out
    assert "unrecognized arguments: --no-such-option" in out
    pids = {int(w) for w in _started_pids(out)}
    assert pids and d.wait_gone(pids, timeout=5) == set()


def test_required_component_that_never_goes_live_stops_the_deployment(deploy):
    silent = ComponentSpec(
        "vision",
        "vision",
        # No router there: it waits, never announcing.
        settings={
            "connect": [f"tcp/127.0.0.1:{free_port()}"],
            "start_timeout_s": 3,
            "max_restarts": 0,
        },
    )
    d = deploy(silent)
    assert d.proc.wait(60) == 1
    out = d.log()
    assert "deployment test did not start: vision did not come up" in out
    assert "not live within 3 s" in out
    pids = {int(w) for w in _started_pids(out)}
    assert len(pids) == 2  # the router and vision
    assert d.wait_gone(pids | {d.proc.pid}, timeout=5) == set()


def _clock(line: str) -> float:
    """Seconds since midnight of a log line's ``YYYY-MM-DD HH:MM:SS,mmm`` time stamp."""
    hms, ms = line.split()[1].split(",")
    h, m, sec = (int(x) for x in hms.split(":"))
    return 3600 * h + 60 * m + sec + int(ms) / 1000


def _started_pids(out: str) -> list[str]:
    return [
        line.rsplit("(pid ", 1)[1].rstrip(")")
        for line in out.splitlines()
        if "aicub.supervisor: started " in line
    ]


def test_ctrl_c_stops_everything(deploy):
    d = deploy(SIM, VISION)
    status = d.wait_up()
    pids = pids_of(status)
    d.close_bus()
    d.proc.send_signal(signal.SIGINT)
    assert d.proc.wait(30) == 0
    assert d.wait_gone(pids, timeout=5) == set()
    assert "SIGINT: stopping everything" in d.log()


def test_sighup_closing_the_terminal_stops_everything_and_the_record_is_closed(deploy):
    recorder = ComponentSpec("recorder", "record", ["-o", "{run_dir}/record.mcap"])
    d = deploy(VISION, recorder)
    pids = pids_of(d.wait_up())
    d.close_bus()
    d.proc.send_signal(signal.SIGHUP)
    assert d.proc.wait(30) == 0
    assert d.wait_gone(pids, timeout=5) == set()
    assert "SIGHUP: stopping everything" in d.log()
    assert Recording(d.run_dir / "record.mcap").closed_cleanly


def test_sigkill_of_the_supervisor_leaves_no_orphan(deploy):
    d = deploy(SIM, VISION)
    status = d.wait_up()
    pids = pids_of(status)
    assert len(pids) == 3
    d.close_bus()
    d.proc.kill()
    d.proc.wait()
    assert d.wait_gone(pids, timeout=10) == set()


def test_stop_start_restart_from_another_terminal(deploy):
    d = deploy(VISION)
    d.wait_up()
    first = d.unit("vision")["pid"]

    stop = d.cli("stop", "vision")
    assert stop.returncode == 0, stop.stderr
    assert "vision stopped" in stop.stdout
    assert d.unit("vision")["state"] == "stopped"
    assert d.wait_gone({first}, timeout=5) == set()
    time.sleep(1.5)  # a stopped component is not restarted
    assert d.unit("vision")["state"] == "stopped"

    again = d.cli("stop", "vision")
    assert again.returncode == 1 and "vision is not running" in again.stderr

    start = d.cli("start", "vision")
    assert start.returncode == 0, start.stderr
    second = d.unit("vision")
    assert second["state"] == "running" and second["alive"] and second["pid"] != first

    restart = d.cli("restart", "vision")
    assert restart.returncode == 0, restart.stderr
    third = d.unit("vision")
    assert third["state"] == "running" and third["pid"] not in (first, second["pid"])

    unknown = d.cli("start", "nobody")
    assert unknown.returncode == 1 and "no component 'nobody'" in unknown.stderr


def test_a_killed_router_is_restarted_and_the_components_reconnect(deploy):
    d = deploy(SIM, VISION)
    d.wait_up()
    router = d.unit("router")
    os.kill(router["pid"], signal.SIGKILL)
    d.close_bus()  # the test's session would reconnect too; a fresh one proves the new router
    status = d.wait_for(
        "the router to be back with every component live",
        lambda s: (
            all(
                u["state"] == "running" and (u["alive"] or u["name"] == "router")
                for u in s["units"]
            )
            and next(u for u in s["units"] if u["name"] == "router")["pid"] != router["pid"]
        ),
        timeout=60,
    )
    restarts = {u["name"]: u["restarts"] for u in status["units"]}
    assert restarts == {"router": 1, "sim": 0, "vision": 0}  # they reconnected, not restarted


def test_a_router_endpoint_in_use_is_a_clear_error(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        d = start_deployment(tmp_path, "test", [VISION], port=s.getsockname()[1], **FAST_RESTARTS)
        try:
            assert d.proc.wait(30) == 1
        finally:
            d.close()
    assert f"router: tcp/127.0.0.1:{d.port} is already in use" in d.log()


def test_across_routers_a_component_connects_elsewhere_and_a_deployment_uses_a_remote_router(
    stack, tmp_path
):
    """Two "machines" on loopback: router A (the test stack's) runs elsewhere; deployment 1
    has its own router B linked to A, and a vision that connects to A directly; deployment 2
    starts no router and uses A. Each supervisor sees its components' tokens across the link."""
    one = start_deployment(
        tmp_path,
        "one",
        [ComponentSpec("vision", "vision", settings={"connect": [stack.endpoint]})],
        router={"connect": [stack.endpoint]},
        defaults={"backoff_s": 0.2},
    )
    two_path = write_deployment(
        tmp_path / "two.toml",
        "two",
        [ComponentSpec("recorder", "record", ["-o", "{run_dir}/record.mcap"])],
        router={"listen": [stack.endpoint], "start": False},
    )
    two = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "up", str(two_path), "--runs-dir", str(tmp_path)],
        cwd=ROOT, stdout=(tmp_path / "two.out").open("wb"), stderr=subprocess.STDOUT,
        start_new_session=True,
    )  # fmt: skip
    try:
        status = one.wait_up()
        assert one.states(status) == {"router": "running", "vision": "running"}
        assert "vision" in stack.bus().alive_components()  # it is on router A
        bus = stack.bus()
        deadline = time.monotonic() + 60
        answers = []
        while time.monotonic() < deadline and len(answers) < 2:
            answers = [a for a in control.request(bus, "status", None, 2.0) if not a["busy"]]
            time.sleep(0.2)
        by_name = {a["deployment"]: a for a in answers}
        assert set(by_name) == {"one", "two"}, (tmp_path / "two.out").read_text()
        assert [u["name"] for u in by_name["two"]["units"]] == ["recorder"]  # no router of its own
        assert by_name["two"]["units"][0]["alive"]
        vision = one.unit("vision")["pid"]
        os.kill(vision, signal.SIGKILL)
        one.wait_for(
            "vision back",
            lambda s: any(u["name"] == "vision" and u["alive"] and u["pid"] != vision
                          for u in s["units"]),
        )  # fmt: skip
        down = subprocess.run(
            [sys.executable, "-m", "deploy.cli", "down", "--deployment", "two", "--connect",
             stack.endpoint], cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert down.returncode == 0, down.stderr
        assert two.wait(30) == 0
        stack.check_alive("router")  # the remote router is not the deployment's to stop
    finally:
        one.close()
        if two.poll() is None:
            two.kill()
            two.wait()
