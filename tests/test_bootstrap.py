"""deploy/scripts/bootstrap.sh on a simulated machine: which system packages it installs for
what is missing, and silence when nothing is.

The machine is simulated by commands earlier on PATH (``ldconfig`` lists the libraries the test
gives, ``apt-get`` and the venv's ``python`` only log their arguments, ``id -u`` says root or
not): the real ones would change this machine.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from deploy.harness import ROOT

SCRIPT = ROOT / "deploy" / "scripts" / "bootstrap.sh"
ALL_LIBS = ("libEGL.so.1", "libgbm.so.1", "libOSMesa.so.8")


def stub(path: Path, body: str) -> None:
    path.write_text("#!/usr/bin/env bash\n" + body)
    path.chmod(0o755)


class Machine:
    """A fake machine for bootstrap.sh: libraries, DRI drivers, root or not, a venv or not."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.calls = tmp / "calls.log"
        self.calls.touch()
        self.bin = tmp / "bin"
        self.bin.mkdir()
        self.dri = tmp / "dri"
        self.dri.mkdir()
        self.venv = tmp / "venv"
        log = f'echo "$(basename "$0") $*" >> {self.calls}\n'
        stub(
            self.bin / "ldconfig",
            'for lib in $FAKE_LIBS; do printf "\\t%s (libc6) => /x/%s\\n" "$lib" "$lib"; done\n',
        )
        stub(self.bin / "id", '[ "$1" = -u ] && echo "$FAKE_UID"\n')
        stub(self.bin / "apt-get", log)
        stub(self.bin / "chromium", "")
        # The system python: ensurepip present or not; `-m venv DIR` makes a venv of stubs.
        stub(tmp / "venv_tool", log)
        stub(
            self.bin / "python3",
            log
            + '[ "$1" = -c ] && exit "$FAKE_NO_ENSUREPIP"\n'
            + 'if [ "$1 $2" = "-m venv" ]; then mkdir -p "$3/bin"\n'
            + f'  cp {tmp}/venv_tool "$3/bin/python"; cp {tmp}/venv_tool "$3/bin/pip"\nfi\n',
        )

    def with_venv(self) -> None:
        (self.venv / "bin").mkdir(parents=True)
        stub(self.venv / "bin" / "pip", "")
        (self.venv / ".aicub-installed").touch()  # newer than pyproject.toml

    def run(
        self,
        libs: tuple[str, ...] = ALL_LIBS,
        dri: tuple[str, ...] = ("swrast",),
        root: bool = True,
        ensurepip: bool = True,
        gl: str = "egl",
        chromium: bool = True,
    ) -> tuple[subprocess.CompletedProcess, list[str]]:
        for name in dri:
            (self.dri / f"{name}_dri.so").touch()
        env = {
            "PATH": f"{self.bin}:/usr/bin:/bin",
            "HOME": str(self.tmp),
            "VENV": str(self.venv),
            "DRI_PATH": f"{self.tmp}/nowhere:{self.dri}",
            "MUJOCO_GL": gl,
            "FAKE_LIBS": " ".join(libs),
            "FAKE_UID": "0" if root else "1000",
            "FAKE_NO_ENSUREPIP": "0" if ensurepip else "1",
            "CHROMIUM": "chromium" if chromium else "no-such-browser",
        }
        out = subprocess.run(
            ["bash", str(SCRIPT)], env=env, capture_output=True, text=True, timeout=60
        )
        return out, self.calls.read_text().splitlines()


@pytest.fixture
def machine(tmp_path):
    return Machine(tmp_path)


def installed(calls: list[str]) -> list[str]:
    return [c.split("install -y -qq ", 1)[1] for c in calls if c.startswith("apt-get install")]


def test_a_ready_machine_is_left_alone_silently(machine):
    machine.with_venv()
    out, calls = machine.run()
    assert (out.returncode, out.stdout, out.stderr) == (0, "", "")
    assert installed(calls) == [] and not any(c.startswith("python3 -m venv") for c in calls)


@pytest.mark.parametrize(
    ("libs", "dri", "gl", "packages"),
    [
        (("libgbm.so.1",), ("swrast",), "egl", "libegl1"),
        (("libEGL.so.1",), ("llvmpipe",), "egl", "libgbm1"),
        (("libEGL.so.1", "libgbm.so.1"), (), "egl", "libgl1-mesa-dri"),
        (("libEGL.so.1", "libgbm.so.1"), ("kms_swrast",), "osmesa", "libosmesa6"),
        ((), (), "osmesa", "libegl1 libgbm1 libgl1-mesa-dri libosmesa6"),
    ],
)
def test_missing_opengl_pieces_are_installed_as_root(machine, libs, dri, gl, packages):
    machine.with_venv()
    out, calls = machine.run(libs=libs, dri=dri, gl=gl)
    assert out.returncode == 0, out.stderr
    assert installed(calls) == [packages]
    assert f"bootstrap: installing {packages} (headless OpenGL" in out.stdout


def test_osmesa_is_not_needed_for_egl(machine):
    machine.with_venv()
    out, calls = machine.run(libs=("libEGL.so.1", "libgbm.so.1"), gl="egl")
    assert (out.returncode, out.stdout, installed(calls)) == (0, "", [])


def test_without_root_it_says_which_packages_to_install(machine):
    machine.with_venv()
    out, calls = machine.run(libs=("libEGL.so.1",), dri=(), root=False)
    assert out.returncode == 1 and installed(calls) == []
    assert "install the package(s): libgbm1 libgl1-mesa-dri" in out.stderr


def test_a_python_without_ensurepip_gets_python3_venv_first(machine):
    out, calls = machine.run(ensurepip=False)
    assert out.returncode == 0, out.stderr
    assert installed(calls) == ["python3-venv"]
    venv = calls.index(f"python3 -m venv {machine.venv}")
    assert venv > calls.index("apt-get install -y -qq python3-venv")
    assert calls[venv + 1 :] == [
        "python -m pip install -q --upgrade pip",
        "python -m pip install -q -e .[test,view]",
    ]
    assert (machine.venv / ".aicub-installed").exists()
    out, calls_again = machine.run(ensurepip=False)  # idempotent: nothing more to do
    assert (out.returncode, out.stdout, calls_again) == (0, "", calls)


def test_without_ensurepip_and_root_it_names_the_package(machine):
    out, _ = machine.run(ensurepip=False, root=False)
    assert out.returncode == 1
    assert "python3 -m venv needs ensurepip; install the package(s): python3-venv" in out.stderr
    assert not (machine.venv / "bin").exists()


def test_make_test_lints_before_it_tests():
    """CI runs `make test` (.ci/run): the ruff lint and format check must come first."""
    plan = subprocess.run(
        ["make", "-n", "-C", str(ROOT), "test"], capture_output=True, text=True, timeout=60
    ).stdout.splitlines()
    pytest_line = next(i for i, line in enumerate(plan) if "-m pytest" in line)
    lint = [i for i, line in enumerate(plan) if "ruff check ." in line]
    assert lint and lint[0] < pytest_line
    assert "ruff format --check ." in plan[lint[0]]


def test_a_missing_browser_is_installed_as_root(machine):
    """Debian's chromium, for the test that opens ``aicub view``'s page in a real browser."""
    machine.with_venv()
    out, calls = machine.run(chromium=False)
    assert out.returncode == 0 and installed(calls) == ["chromium"]
    assert "bootstrap: installing chromium (a headless browser" in out.stdout
