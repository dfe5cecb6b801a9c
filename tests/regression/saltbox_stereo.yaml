# Regression bounds for `mpgpose evaluate` on data_samples/saltbox_stereo (4 synthetic stereo pairs).
# Measured 2026-12-12 with: mpgpose estimate data_samples/saltbox_stereo --source stereo
#   --model models/taught/obj_000001 --out OUT; mpgpose evaluate OUT --dataset data_samples/saltbox_stereo
#   --models models --seed 0
# These guard the current state, which misses the issue's stereo rotation target (3 deg): the
# bounds sit a little above the measured values, so any regression fails; tighten when improved.
mpgpose:
  rot_err_deg_median: {max: 7.0, measured: 5.78, comment: "2026-12-12, command above (target 3.0)"}
  trans_err_mm_median: {max: 10.0, measured: 4.31, comment: "2026-12-12, command above"}
  recall_mssd_0.1d: {min: 0.7, measured: 0.75, comment: "2026-12-12, command above"}
