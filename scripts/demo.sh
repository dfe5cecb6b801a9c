#!/usr/bin/env bash
# The main job on the shipped data: set up (if needed), then estimate the salt box's pose
# posterior in every RGB-D sample frame, write mixtures / samples / BOP results to out/demo,
# and evaluate them against the ground truth.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
cd "$ROOT"
OUT="${1:-out/demo}"
.venv/bin/mpgpose estimate data_samples/saltbox_rgbd --model models/taught/obj_000001 \
    --out "$OUT" --samples 200 --plots
.venv/bin/mpgpose evaluate "$OUT" --dataset data_samples/saltbox_rgbd --models models
echo "outputs in $OUT (results.csv, frames/*/obj_000001.mixture.json, .samples.csv, .posterior.png)"
