"""Password files: only the owner may read them, and no password goes on a command line."""

from __future__ import annotations

import argparse
import stat
import subprocess
import sys

import pytest

from deploy.deployment import DeploymentError, read_users_file
from protocols.bus import BusOptions
from protocols.secrets import (
    SecretFileError,
    read_password_file,
    write_password_file,
    write_secret_file,
)


def mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def parse(argv: list[str]) -> BusOptions:
    parser = argparse.ArgumentParser()
    BusOptions.add_arguments(parser)
    return BusOptions.from_args(parser.parse_args(argv))


def test_a_password_file_is_written_for_its_owner_only_and_read_back(tmp_path):
    path = tmp_path / "credentials" / "arm"
    write_password_file(path, "s3cret pw")
    assert mode(path) == 0o600 and mode(path.parent) == 0o700
    assert path.read_text() == "s3cret pw\n"
    assert read_password_file(path) == "s3cret pw"
    write_password_file(path, "another")  # a restart replaces it
    assert read_password_file(path) == "another" and mode(path) == 0o600
    assert [p.name for p in path.parent.iterdir()] == ["arm"]


def test_a_file_others_may_read_is_refused_with_the_fix(tmp_path):
    path = tmp_path / "pw"
    path.write_text("pw\n")
    for loose in (0o644, 0o640, 0o604, 0o602):
        path.chmod(loose)
        with pytest.raises(SecretFileError) as exc:
            read_password_file(path)
        assert str(exc.value) == (
            f"{path} is readable by other users (mode {loose:04o}): chmod 600 {path}"
        )
    path.chmod(0o400)
    assert read_password_file(path) == "pw"


@pytest.mark.parametrize(
    ("text", "reason"),
    [("", "expected the password alone on one line"), ("a\nb\n", "alone on one line")],
)
def test_a_file_without_one_password_is_refused(tmp_path, text, reason):
    path = tmp_path / "pw"
    write_secret_file(path, text)
    with pytest.raises(SecretFileError, match=reason):
        read_password_file(path)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(SecretFileError, match=f"{tmp_path / 'none'}: cannot read password file"):
        read_password_file(tmp_path / "none")


def test_bus_options_take_the_password_from_its_file_only(tmp_path):
    path = tmp_path / "pw"
    write_password_file(path, "op-pw")
    options = parse(["--user", "op", "--password-file", str(path)])
    assert (options.user, options.password) == ("op", "op-pw")
    path.chmod(0o644)
    with pytest.raises(SystemExit, match="readable by other users"):
        parse(["--user", "op", "--password-file", str(path)])
    with pytest.raises(SystemExit, match="usrpwd/password: a password on the command line"):
        parse(["--zenoh-config", 'transport/auth/usrpwd/password="op-pw"'])
    assert parse([]).password is None  # no user, no password


def test_a_user_without_a_password_file_and_no_terminal_is_told_what_to_give():
    # A component under the supervisor has no terminal: it is told, never left waiting.
    run = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "ps", "--user", "op"],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode != 0
    assert run.stderr.strip().splitlines()[-1] == (
        "no password for user 'op': give --password-file FILE (no terminal to ask on)"
    )
    # --password is gone: a password is never an argument.
    run = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "ps", "--user", "op", "--password", "op-pw"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2 and "--password is not accepted" in run.stderr
    assert "op-pw" not in run.stderr


def test_a_users_file_others_may_read_stops_the_deployment_before_it_starts(tmp_path):
    users = tmp_path / "users.txt"
    write_secret_file(users, "sim:pw\n")
    assert read_users_file(users) == {"sim": "pw"}
    users.chmod(0o644)
    with pytest.raises(DeploymentError) as exc:
        read_users_file(users)
    assert str(exc.value) == (
        f"users file {users} is readable by other users (mode 0644): chmod 600 {users}"
    )
