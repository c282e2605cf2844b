#!/usr/bin/env bash
# Set up this checkout on a fresh machine (idempotent, quick when already done):
# the system packages (open3d's library, a virtual display for the window test), a virtual
# environment in .venv, and the project installed editable with its development tools.
set -euo pipefail
cd "$(dirname "$0")/.."

# libusb: open3d's wheels need it; xvfb + xdotool: the test of unic annotate's window
# (tests/test_annotate.py clicks in it on a virtual display).
missing=()
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || missing+=(libusb-1.0-0)
command -v Xvfb >/dev/null 2>&1 || missing+=(xvfb)
command -v xdotool >/dev/null 2>&1 || missing+=(xdotool)
if [ ${#missing[@]} -gt 0 ]; then
  sudo=""
  if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
  $sudo apt-get update -qq
  $sudo apt-get install -y -qq "${missing[@]}"
fi

# Python 3.11 or newer (pyproject's requires-python): $PYTHON when set, else python3.11, else
# python3. A .venv of an older Python (made before it was installed) is made again.
new_enough() { "$1" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; }
python="${PYTHON:-python3.11}"
if [ -z "${PYTHON:-}" ] && ! command -v "$python" >/dev/null 2>&1; then python=python3; fi
if ! new_enough "$python"; then
  echo "error: $python is not Python 3.11 or newer (set PYTHON to one)" >&2
  exit 1
fi
if [ -x .venv/bin/python ] && ! new_enough .venv/bin/python; then
  echo "setup: .venv holds an older Python; making it again with $python"
  rm -rf .venv
fi
if [ ! -x .venv/bin/python ]; then
  "$python" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# torch is pinned to 2.13.0 in pyproject.toml: pip takes the CPU wheel from the machine's disk.
.venv/bin/python -m pip install --quiet --editable ".[dev]"
