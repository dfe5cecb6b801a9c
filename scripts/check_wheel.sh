#!/usr/bin/env bash
# A normal (non-editable) install works: build the wheel, install it with the locked
# dependencies into a fresh virtual environment, and from another working directory run
# `mpgpose estimate` on data_samples (two frames), `mpgpose evaluate`, `mpgpose sample` and
# `mpgpose density` (which needs the normalizer's coefficient sets, shipped as package data).
# Run by .ci/run after the tests; needs scripts/setup.sh first (it uses .venv to build).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
.venv/bin/python -m build --wheel --no-isolation --outdir "$TMP/dist" . >"$TMP/build.log" 2>&1 ||
    { cat "$TMP/build.log"; exit 1; }
WHEEL="$(ls "$TMP"/dist/mpgpose-*.whl)"
"${PYTHON:-python3}" -m venv "$TMP/venv"
"$TMP/venv/bin/python" -m pip install -q -r requirements.lock "$WHEEL"
mkdir "$TMP/elsewhere"
cd "$TMP/elsewhere"
MP="$TMP/venv/bin/mpgpose"
# The package must come from the wheel, not from the source tree.
"$TMP/venv/bin/python" -c "import mpgpose, sys; p = mpgpose.__file__; print('mpgpose from', p);
sys.exit(0 if '$TMP/venv' in p else 1)"
"$MP" estimate "$ROOT/data_samples/saltbox_rgbd" --model "$ROOT/models/taught/obj_000001" \
    --out run --max-frames 2 --samples 20 --no-progress
"$MP" evaluate run --dataset "$ROOT/data_samples/saltbox_rgbd" --models "$ROOT/models" --seed 0
M="$(ls run/frames/*/obj_000001.mixture.json | head -1)"
"$MP" sample "$M" -n 50 --seed 0 -o samples.csv
"$MP" density "$M" --poses samples.csv -o density.csv
"$TMP/venv/bin/python" - <<'PY'
import csv, math
rows = list(csv.DictReader(open("density.csv")))
assert len(rows) == 50 and all(math.isfinite(float(r["log_density"])) for r in rows), rows[:2]
print(f"wheel install: estimate, evaluate, sample and density ran ({len(rows)} densities)")
PY
