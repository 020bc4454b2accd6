"""Security on loopback, real processes: a deployment with zenoh user/password authentication,
access control on the command keys, and TLS. The robot server itself says whom it obeyed."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from deploy import control
from deploy.harness import ComponentSpec, start_deployment, wait_until
from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.messages import JointCommand, JointState
from protocols.rpc import RpcError, encode_request
from protocols.secrets import write_password_file, write_secret_file

pytestmark = pytest.mark.slow

USERS = "supervisor:sup-pw\nsim:sim-pw\narm:arm-pw\nviewer:view-pw\nop:op-pw\n"

SECURED_COMPONENTS = [
    ComponentSpec("sim", "sim"),
    # A standby: the test logs in with its user to command the robot.
    ComponentSpec("arm", "arm", autostart=False, controls=["torso", "right_arm"]),
]
SECURITY = {
    "users_file": "users.txt",
    "access_control": {"command_publishers": ["arm"], "operators": ["op"]},
}

ELBOW = keys.command("icubSim", "right_arm")


def client(endpoint: str, user: str | None, password: str | None, **extra) -> Bus:
    """A session that fails within 3 s if the router refuses it."""
    options = BusOptions(connect=[endpoint], user=user, password=password)
    options.extra |= {"connect/timeout_ms": 3000, "connect/exit_on_failure": True, **extra}
    return Bus(options)


def refused(endpoint: str, user: str | None, password: str | None, **extra) -> bool:
    try:
        bus = client(endpoint, user, password, **extra)
    except zenoh.ZError:
        return True
    bus.close()
    return False


def elbow_command(source: str, position: float) -> JointCommand:
    return JointCommand(
        t=0.0,
        seq=1,
        source=source,
        mode="position",
        names=["elbow"],
        values=[position],
        ref_speed=[1.0],
    )


def elbow_position(bus: Bus, timeout: float = 5.0) -> float:
    got: list[JointState] = []
    sub = bus.subscribe(keys.state("icubSim", "right_arm"), JointState, lambda _k, m: got.append(m))
    try:
        wait_until("a right_arm state", lambda: got, timeout, every=0.02)
    finally:
        sub.undeclare()
    return got[-1].as_dict()["elbow"]


def arm_info(operator: Bus) -> dict:
    return operator.call(keys.part_rpc("icubSim", "right_arm"), encode_request("info"))


@pytest.fixture
def secured(tmp_path):
    write_secret_file(tmp_path / "users.txt", USERS)
    operator = {"user": "op", "password": "op-pw"}
    d = start_deployment(tmp_path, "secure", SECURED_COMPONENTS, login=operator, security=SECURITY)
    buses: list[Bus] = []
    try:
        d.wait_up(120)
        yield d, buses
    finally:
        for bus in buses:
            bus.close()
        d.close()


def test_wrong_or_no_credentials_are_refused(secured):
    d, _ = secured
    assert refused(d.endpoint, None, None)
    assert refused(d.endpoint, "viewer", "wrong")
    assert refused(d.endpoint, "nobody", "view-pw")
    assert not refused(d.endpoint, "viewer", "view-pw")
    # The components logged in with their deployment users (the sim is up and serving).
    assert d.states(d.status()) == {"router": "running", "sim": "running", "arm": "stopped"}
    # `aicub ps -f FILE --user U` takes the password from the deployment's users file; only
    # operators may ask the supervisor.
    ps = d.cli("ps", "-f", str(d.path), "--user", "op")
    assert ps.returncode == 0 and "sim" in ps.stdout, ps.stderr
    ps = d.cli("ps", "-f", str(d.path), "--user", "viewer")
    assert ps.returncode == 1 and "no supervisor answered" in ps.stderr
    ps = d.cli("ps")
    assert ps.returncode == 1 and "cannot reach the router" in ps.stderr


def test_no_process_has_a_password_in_its_command_line_or_environment(secured, tmp_path):
    d, _ = secured
    passwords = [line.partition(":")[2] for line in USERS.splitlines()]
    status = d.status()
    pids = {u["pid"] for u in status["units"] if u["pid"]} | {d.proc.pid}
    assert len(pids) == 3  # the supervisor, the router and the sim (the arm is a standby)
    for pid in pids:
        for what in ("cmdline", "environ"):
            text = Path(f"/proc/{pid}/{what}").read_bytes().decode(errors="replace")
            leaked = [pw for pw in passwords if pw in text]
            assert not leaked, f"pid {pid}'s {what} holds {leaked}"
    # The sim logged in with its password from a file of the run only its owner can read.
    credentials = d.run_dir / "credentials"
    assert oct(credentials.stat().st_mode & 0o777) == "0o700"
    assert sorted(p.name for p in credentials.iterdir()) == ["sim"]
    assert oct((credentials / "sim").stat().st_mode & 0o777) == "0o600"
    # A person gives a password file of their own, or is told why it is refused.
    own = tmp_path / "op.pw"
    write_password_file(own, "op-pw")
    ps = d.cli("ps", "--user", "op", "--password-file", str(own))
    assert ps.returncode == 0 and "sim" in ps.stdout, ps.stderr
    own.chmod(0o644)
    ps = d.cli("ps", "--user", "op", "--password-file", str(own))
    assert ps.returncode == 1 and "readable by other users (mode 0644)" in ps.stderr
    d.close()  # stopping the deployment removes the password files
    assert not credentials.exists()


def test_a_client_without_permission_cannot_move_the_robot(secured):
    d, buses = secured
    operator = d.bus()
    viewer = client(d.endpoint, "viewer", "view-pw")
    arm = client(d.endpoint, "arm", "arm-pw")
    buses += [viewer, arm]
    before = elbow_position(viewer)  # reading the robot is open to every user
    target = before + 0.3

    # The viewer's commands never reach the robot: not on the key, not through a wildcard,
    # not even under the controller's name as source.
    for _ in range(20):
        viewer.publish(ELBOW, elbow_command("viewer", target))
        viewer.publish(ELBOW, elbow_command("arm", target))
        viewer.session.put("icubSim/**", elbow_command("viewer", target).encode())
        time.sleep(0.02)
    time.sleep(1.0)
    info = arm_info(operator)
    assert "viewer" not in info["obeyed"] and "viewer" not in info["ignored"]
    assert "arm" not in info["obeyed"]
    assert abs(elbow_position(viewer) - before) < 1e-3

    # Nor can it use the robot's rpc (reset moves the robot; set_active_source picks who does).
    with pytest.raises(RpcError, match="no reply"):
        viewer.call(keys.world_rpc("icubSim"), encode_request("reset"), timeout=1.0)
    with pytest.raises(RpcError, match="no reply"):
        viewer.call(
            keys.part_rpc("icubSim", "right_arm"),
            encode_request("set_active_source", source="viewer"),
            timeout=1.0,
        )
    # ... nor steer the supervisor.
    assert control.request(viewer, "down", None, timeout=1.0) == []
    assert control.request(viewer, "status", None, timeout=1.0) == []

    # The command publisher's identical command moves it.
    arm.publish(ELBOW, elbow_command("arm", target))
    wait_until(
        "the elbow at the command publisher's target",
        lambda: abs(elbow_position(viewer) - target) < 0.01,
        10.0,
        every=0.1,
    )
    info = arm_info(operator)
    assert info["obeyed"].get("arm", 0) >= 1 and "viewer" not in info["obeyed"]
    assert d.proc.poll() is None


def make_certificates(directory: Path) -> dict[str, Path]:
    """A CA; a router certificate for 127.0.0.1 and a client certificate signed by it; and
    an unrelated CA. Keys are ``<name>.key`` next to ``<name>.pem``."""

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=directory, check=True, capture_output=True)

    for ca in ("ca", "other-ca"):
        subject = f"/CN=aicub test {ca}"
        openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
                "-keyout", f"{ca}.key", "-out", f"{ca}.pem", "-subj", subject)  # fmt: skip
    for name, subject, extension in (
        ("router", "/CN=127.0.0.1", "subjectAltName=IP:127.0.0.1"),
        ("client", "/CN=aicub client", "extendedKeyUsage=clientAuth"),
    ):
        (directory / f"{name}.ext").write_text(extension + "\n")
        openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key",
                "-out", f"{name}.csr", "-subj", subject)  # fmt: skip
        openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                "-CAcreateserial", "-days", "2", "-out", f"{name}.pem",
                "-extfile", f"{name}.ext")  # fmt: skip
    return {n: directory / f"{n}.pem" for n in ("ca", "other-ca", "router", "client")}


TLS = {"certificate": "router.pem", "private_key": "router.key", "root_ca": "ca.pem"}


def test_tls_router_is_reached_only_with_its_certificate_authority(tmp_path):
    certs = make_certificates(tmp_path)
    write_secret_file(tmp_path / "users.txt", USERS)
    operator = {"user": "op", "password": "op-pw", "tls_root_ca": str(certs["ca"])}
    d = start_deployment(
        tmp_path,
        "tls",
        SECURED_COMPONENTS,
        scheme="tls",
        login=operator,
        security={**SECURITY, "tls": TLS},
        router={"listen": ["tls/127.0.0.1:7447"]},
    )
    try:
        status = d.wait_up(120)
        assert d.states(status)["sim"] == "running"  # the sim came up over TLS
        viewer = client(
            d.endpoint,
            "viewer",
            "view-pw",
            **{"transport/link/tls/root_ca_certificate": str(certs["ca"])},
        )
        try:
            elbow_position(viewer)  # data flows over the TLS link
        finally:
            viewer.close()
        other = {"transport/link/tls/root_ca_certificate": str(certs["other-ca"])}
        assert refused(d.endpoint, "viewer", "view-pw", **other)
        assert refused(d.endpoint, "viewer", "view-pw")  # the system's roots do not know it
        plain = d.endpoint.replace("tls/", "tcp/")
        assert refused(plain, "viewer", "view-pw")  # no unencrypted listener
    finally:
        d.close()


def test_mutual_tls_refuses_a_client_without_a_certificate(tmp_path):
    certs = make_certificates(tmp_path)
    write_secret_file(tmp_path / "users.txt", USERS)
    mtls = {"mtls": True, "client_certificate": "client.pem", "client_private_key": "client.key"}
    ca = {"transport/link/tls/root_ca_certificate": str(certs["ca"])}
    with_certificate = {
        **ca,
        "transport/link/tls/enable_mtls": True,
        "transport/link/tls/connect_certificate": str(certs["client"]),
        "transport/link/tls/connect_private_key": str(tmp_path / "client.key"),
    }
    operator = {"user": "op", "password": "op-pw", "extra": dict(with_certificate)}
    d = start_deployment(
        tmp_path,
        "mtls",
        SECURED_COMPONENTS,
        scheme="tls",
        login=operator,
        security={**SECURITY, "tls": TLS | mtls},
        router={"listen": ["tls/127.0.0.1:0"]},
    )
    try:
        status = d.wait_up(120)
        assert d.states(status)["sim"] == "running"  # components present the client certificate
        assert refused(d.endpoint, "viewer", "view-pw", **ca)
        assert not refused(d.endpoint, "viewer", "view-pw", **with_certificate)
    finally:
        d.close()
