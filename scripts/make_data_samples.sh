#!/usr/bin/env bash
# Regenerate data_samples/ (one `mpgpose synth` command per set). Deterministic: same bytes on the same machine and lock
# (other CPUs: the same values within the tolerances of tests/regen_compare.py).
# Run from anywhere; uses the repository's .venv.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
MP=(.venv/bin/python -m mpgpose.cli.main)
# 6 RGB-D frames of the salt box, 0.4-1.2 m, occluders and distractors
"${MP[@]}" synth -o data_samples/saltbox_rgbd --config configs/synth_samples.yaml --obj-id 1 --frames 6 --seed 11 --no-progress
# 4 rectified stereo pairs (left/, right/, 6 cm baseline) + depth of the salt box
"${MP[@]}" synth -o data_samples/saltbox_stereo --config configs/synth_samples.yaml --obj-id 1 --frames 4 --seed 12 --stereo --no-rgb --no-progress
# 4 RGB-D frames of the 3-fold symmetric can
"${MP[@]}" synth -o data_samples/can_rgbd --config configs/synth_samples.yaml --obj-id 2 --frames 4 --seed 13 --no-progress
