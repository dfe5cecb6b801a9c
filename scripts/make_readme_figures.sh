#!/usr/bin/env bash
# Make the README figures docs/images/flags_saltbox.png and docs/images/overlay_saltbox.png
# from data_samples/saltbox_rgbd, image 4 (salt box fully visible, 0.6 m away).
#
# The posterior drawn is *constructed*, not estimated (until `mpgpose estimate` exists): a
# projected Gaussian at the ground-truth pose (rotation sigma about 3 deg per axis, translation
# sigma 3 mm across and 8 mm along the viewing ray), a second component of weight 0.15 turned
# 180 deg about the box's long (z) axis (the front/back ambiguity of a box), and a uniform
# component of weight 0.05 over a 40 cm box around it. Deterministic: same bytes every run on the same machine and lock.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
MP=(.venv/bin/python -m mpgpose.cli.main)
SCENE=data_samples/saltbox_rgbd
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

.venv/bin/python - "$SCENE" "$TMP/saltbox_posterior.json" <<'PY'
import sys

import numpy as np

from mpgpose.geometry import matrix_to_quat, qmul
from mpgpose.io.bop import read_scene_gt
from mpgpose.mpg.mixture import MPG

scene, out = sys.argv[1], sys.argv[2]
gt = read_scene_gt(f"{scene}/scene_gt.json")[4][0]
q = matrix_to_quat(gt.R_cam_obj)
t = gt.t_cam_obj
q_flip = qmul(q, np.array([0.0, 0.0, 0.0, 1.0]))  # 180 deg about the object's z axis
s_rot = np.tan(np.deg2rad(3.0) / 2)  # Gibbs coordinate of 3 deg
ray = t / np.linalg.norm(t)
cov_t = 0.003**2 * (np.eye(3) - np.outer(ray, ray)) + 0.008**2 * np.outer(ray, ray)
cov = np.zeros((6, 6))
cov[:3, :3] = s_rot**2 * np.eye(3)
cov[3:, 3:] = cov_t
m = MPG.from_weights(
    np.stack([q, q_flip]),
    np.stack([np.r_[0, 0, 0, t], np.r_[0, 0, 0, t]]),
    np.stack([cov, cov]),
    [0.80, 0.15],
    0.05,
    (t - 0.2, t + 0.2),
    meta={"note": "constructed around the ground truth of saltbox_rgbd image 4"},
)
m.save(out)
PY

"${MP[@]}" plot "$TMP/saltbox_posterior.json" --labels "salt box posterior (constructed)" \
    --model models/taught/obj_000001 --samples 150 --seed 1 \
    --width-px 800 --height-px 600 -o docs/images/flags_saltbox.png
"${MP[@]}" plot "$TMP/saltbox_posterior.json" --labels "salt box posterior (constructed)" \
    --model models/taught/obj_000001 --samples 40 --seed 1 --faint 6 \
    --overlay "$SCENE/rgb/000004.jpg" --camera "$SCENE/scene_camera.json" \
    -o docs/images/overlay_saltbox.png
