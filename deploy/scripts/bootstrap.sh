#!/usr/bin/env bash
# Prepare a fresh machine: headless OpenGL for MuJoCo, and a virtual environment with aicub.
# Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}

need_gl() { ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1'; }
if need_gl; then
  echo "bootstrap: installing headless OpenGL (Mesa EGL) for MuJoCo"
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
      libegl1 libgl1-mesa-dri libgbm1 >/dev/null
  else
    echo "bootstrap: libEGL.so.1 is missing; install libegl1 libgl1-mesa-dri libgbm1" >&2
    exit 1
  fi
fi

stamp="$VENV/.aicub-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "bootstrap: creating $VENV and installing aicub"
  [ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
  "$VENV/bin/python" -m pip install -q -e ".[test]"
  touch "$stamp"
fi
