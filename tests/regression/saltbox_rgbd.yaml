# Regression bounds for `mpgpose evaluate` on data_samples/saltbox_rgbd (6 synthetic RGB-D frames).
# Measured 2026-12-12 with: mpgpose estimate data_samples/saltbox_rgbd --model models/taught/obj_000001
#   --out OUT; mpgpose evaluate OUT --dataset data_samples/saltbox_rgbd --models models --seed 0
# The bounds are the issue's acceptance targets (2 deg, 5 mm, recall 0.9), not the measured values.
mpgpose:
  rot_err_deg_median: {max: 2.0, measured: 0.60, comment: "2026-12-12, command above"}
  trans_err_mm_median: {max: 5.0, measured: 0.86, comment: "2026-12-12, command above"}
  recall_mssd_0.1d: {min: 0.9, measured: 1.0, comment: "2026-12-12, command above"}
