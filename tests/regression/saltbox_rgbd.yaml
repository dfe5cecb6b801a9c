# Regression bounds for `mpgpose evaluate` on data_samples/saltbox_rgbd (6 synthetic RGB-D frames).
# Measured 2026-12-12 with: mpgpose estimate data_samples/saltbox_rgbd --model models/taught/obj_000001
#   --out OUT; mpgpose evaluate OUT --dataset data_samples/saltbox_rgbd --models models --seed 0
# The accuracy bounds are the issue's acceptance targets (2 deg, 5 mm, recall 0.9), not the measured
# values; the coverage bound allows one of the 6 frames outside its 90 % region (target 0.80-0.98
# on >= 100 frames, see benchmarks/pipeline.py). Before the inverse-depth plane fit, depth checks
# and shared-error floor (session 1): 0.60 deg, 0.86 mm, coverage90 0.83.
mpgpose:
  rot_err_deg_median: {max: 2.0, measured: 0.41, comment: "2026-12-12, command above"}
  trans_err_mm_median: {max: 5.0, measured: 0.70, comment: "2026-12-12, command above"}
  recall_mssd_0.1d: {min: 0.9, measured: 1.0, comment: "2026-12-12, command above"}
  coverage_90: {min: 0.8, measured: 1.0, comment: "2026-12-12, command above (6 frames)"}
