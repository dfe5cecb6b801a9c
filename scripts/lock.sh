#!/usr/bin/env bash
# Regenerate requirements.lock: every transitive dependency of mpgpose[test] pinned to one exact
# version for CPython >= 3.11 (one version per package for all supported Pythons; markers only for
# platform-only packages), resolved from PyPI by uv's `pip compile`. Commit the result; setup.sh
# reinstalls .venv when it changes. Extra arguments go to uv, e.g. `--upgrade-package numpy`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
UV_VERSION=0.13.15
TOOLS=.lock-tools
if [ ! -x "$TOOLS/bin/uv" ] || [ "$("$TOOLS/bin/uv" --version | cut -d' ' -f2)" != "$UV_VERSION" ]; then
    "${PYTHON:-python3}" -m venv "$TOOLS"
    "$TOOLS/bin/python" -m pip install -q "uv==$UV_VERSION"
fi
"$TOOLS/bin/uv" pip compile pyproject.toml --extra test --universal --fork-strategy fewest \
    --python-version 3.11 --index-url https://pypi.org/simple --no-header --quiet "$@" \
    -o requirements.lock.body
{
    echo "# requirements.lock: exact versions of every dependency of mpgpose[test] (CPython >= 3.11)."
    echo "# Made by scripts/lock.sh (uv $UV_VERSION pip compile pyproject.toml --extra test"
    echo "# --universal --fork-strategy fewest --python-version 3.11). Do not edit by hand."
    cat requirements.lock.body
} > requirements.lock.tmp
rm -f requirements.lock.body
mv requirements.lock.tmp requirements.lock
echo "lock: $(grep -c '==' requirements.lock) pinned packages in requirements.lock"
