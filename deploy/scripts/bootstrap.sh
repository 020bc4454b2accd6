#!/usr/bin/env bash
# Prepare a fresh machine: headless OpenGL for MuJoCo, and a virtual environment with aicub.
# Idempotent, and silent when everything is there (it runs before every `make test`).
#
# Headless OpenGL: Mesa's EGL (libEGL.so.1, libgbm.so.1 and its software DRI driver, swrast
# or llvmpipe); with MUJOCO_GL=osmesa also libOSMesa. Headless Chromium (Debian's chromium),
# for the test that opens `aicub view`'s page in a real browser. The virtual environment needs Python's
# ensurepip (Debian and Ubuntu ship it in python3-venv). What is missing is installed with
# apt-get when running as root or with password-less sudo; otherwise the script says which
# packages to install and stops.
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
#: Where Mesa's DRI drivers may live (colon-separated directories).
DRI_PATH=${DRI_PATH:-$(printf '%s:' /usr/lib/*/dri /usr/lib64/dri /usr/lib/dri)}

# The linker's cache, read once (`ldconfig -p | grep -q` would fail under pipefail whenever
# grep stops reading early).
linker_cache=$(ldconfig -p 2>/dev/null || true)
have_lib() { [[ $linker_cache == *"$1"* ]]; }

have_software_dri() {
  local dir name dirs
  IFS=: read -ra dirs <<<"$DRI_PATH"
  for dir in "${dirs[@]}"; do
    for name in swrast kms_swrast llvmpipe; do
      [ -e "$dir/${name}_dri.so" ] && return 0
    done
  done
  return 1
}

# install WHY PACKAGE...: apt-get them, or stop saying what to install.
install() {
  local why=$1
  shift
  local as_root=()
  if [ "$(id -u)" != 0 ] && command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
    as_root=(sudo -n)
  fi
  if command -v apt-get >/dev/null && { [ "$(id -u)" = 0 ] || [ ${#as_root[@]} -gt 0 ]; }; then
    echo "bootstrap: installing $* ($why)"
    "${as_root[@]}" apt-get update -qq
    "${as_root[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
  else
    echo "bootstrap: $why; install the package(s): $* (e.g. sudo apt-get install $*)" >&2
    exit 1
  fi
}

missing=()
have_lib 'libEGL.so.1' || missing+=(libegl1)
have_lib 'libgbm.so.1' || missing+=(libgbm1)
have_software_dri || missing+=(libgl1-mesa-dri)
if [ "${MUJOCO_GL:-egl}" = osmesa ] && ! have_lib 'libOSMesa.so'; then
  missing+=(libosmesa6)
fi
if [ ${#missing[@]} -gt 0 ]; then
  install "headless OpenGL for MuJoCo (MUJOCO_GL=${MUJOCO_GL:-egl})" "${missing[@]}"
fi
if ! command -v "${CHROMIUM:-chromium}" >/dev/null; then
  install "a headless browser for the live view's test" chromium
fi

stamp="$VENV/.aicub-installed"
# A venv made without ensurepip has a python but no pip: check for pip.
if [ ! -x "$VENV/bin/pip" ] || [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "bootstrap: creating $VENV and installing aicub"
  if [ ! -x "$VENV/bin/pip" ]; then
    if ! "$PYTHON" -c 'import ensurepip' 2>/dev/null; then
      install "$PYTHON -m venv needs ensurepip" python3-venv
    fi
    "$PYTHON" -m venv "$VENV"
  fi
  "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
  "$VENV/bin/python" -m pip install -q -e ".[test,view]"
  touch "$stamp"
fi
