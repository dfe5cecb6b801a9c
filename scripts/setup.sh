#!/usr/bin/env bash
# One-time (idempotent) set-up of a fresh machine: system libraries, a virtual environment in
# .venv with the locked dependencies (requirements.lock) and the package with its test extras.
# Every other script runs this one first.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
# Open3D needs libusb-1.0 (and libgomp/libGL on slim images); install them once.
if ! ldconfig -p | grep -q libusb-1.0.so.0 || ! ldconfig -p | grep -q libgomp.so.1; then
    if command -v apt-get >/dev/null; then
        SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
        $SUDO apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 libgomp1 libgl1 >/dev/null
    else
        echo "setup: please install libusb-1.0 and libgomp (needed by Open3D)" >&2
    fi
fi
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
# Install the exact versions of requirements.lock (scripts/lock.sh makes it), then mpgpose itself
# (editable, no dependencies, built with the locked setuptools). Reinstall only when the lock or
# pyproject.toml changed since the last install (their hashes are kept in the stamp file).
STAMP=.venv/.mpgpose-installed
WANT="$(cat requirements.lock pyproject.toml | sha256sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
    .venv/bin/python -m pip install -q -r requirements.lock
    .venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
    echo "$WANT" > "$STAMP"
fi
