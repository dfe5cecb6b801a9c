# Regression bounds for `mpgpose evaluate` on data_samples/saltbox_stereo (4 synthetic stereo pairs).
# Measured 2026-12-12 with: mpgpose estimate data_samples/saltbox_stereo --source stereo
#   --model models/taught/obj_000001 --out OUT; mpgpose evaluate OUT --dataset data_samples/saltbox_stereo
#   --models models --seed 0
# Per image 1.5 / 1.9 / 2.9 / 4.7 deg (image 3 has only 3 SIFT matches). The rotation and
# translation bounds are the issue's stereo acceptance targets (3 deg, 10 mm); recall allows one
# of the 4 pairs to miss (before the inverse-depth plane fit and the sub-pixel refinement:
# 5.78 deg, 4.31 mm, recall 0.75).
mpgpose:
  rot_err_deg_median: {max: 3.0, measured: 2.38, comment: "2026-12-12, command above (target 3.0)"}
  trans_err_mm_median: {max: 10.0, measured: 1.80, comment: "2026-12-12, command above (target 10)"}
  recall_mssd_0.1d: {min: 0.75, measured: 1.0, comment: "2026-12-12, command above"}
