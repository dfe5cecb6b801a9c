# Calibrated estimator settings: an overlay for `mpgpose estimate --config` (made by
# `mpgpose calibrate`, docs/calibrate.md).
# Made 2026-12-21 18:45 UTC by: mpgpose calibrate /work/shared/realdata/ycbv_train_real/train_real /work/shared/realdata/lmo_test_000002_im000003/test/000002 --model /tmp/twins/bench/models/ycbv_op --model /tmp/twins/bench/models/lmo_op -o /tmp/twins/calib/kinect_rgbd.yaml --config /tmp/twins/bench/op.yaml --grid depth_check.n_eff=10,1 --grid twins.n_eff=10,3,1 --grid verification.n_eff=100
# Calibration data: /work/shared/realdata/ycbv_train_real/train_real, /work/shared/realdata/lmo_test_000002_im000003/test/000002
# Models: /tmp/twins/bench/models/ycbv_op, /tmp/twins/bench/models/lmo_op
# Base config: /tmp/twins/bench/op.yaml
# (op.yaml held only `features: [oriented_points]`, carried below.) Models: each dataset's
# models/ taught with `mpgpose teach MODELS --views 0 --no-edges` (benchmarks/realdata_ycbv.py's
# copies). Run time: 33 min on the shared 2-core machine under load 10-15 (7 frames,
# 34 instances, 6 grid points). Fitted with the twins step (pipeline/twins.py) in place.
# Grid tried: depth_check_n_eff [10.0, 1]; twins.n_eff [10.0, 3, 1]; verify_n_eff [100.0]
# Objective (mean log density of the GT at its twins, nats, 34 instances): 14.51 before, 18.33 after
# Leave-one-scene-out mean log density: 14.51 -> 17.60
# Coverage (GT inside the alpha-highest-density region; before = base config, after =
# this file; per scene: fitted on the other scenes):
#   scored                               n     50% before->after     90% before->after     95% before->after  mean log p before->after
#   0/0                                  6       0.67 -> 1.00          0.83 -> 1.00          0.83 -> 1.00         24.29 -> 21.63
#   0/1                                  8       0.00 -> 0.50          0.25 -> 0.88          0.25 -> 0.88         13.58 -> 19.60
#   0/2                                 12       0.17 -> 0.67          0.25 -> 0.83          0.33 -> 0.83         14.24 -> 16.77
#   1/2                                  8       0.00 -> 0.25          0.25 -> 0.62          0.25 -> 0.62          8.53 -> 13.82
#   held-out (all)                      34       0.18 -> 0.59          0.35 -> 0.82          0.38 -> 0.82         14.51 -> 17.60
#   in-sample                           34       0.18 -> 0.65          0.35 -> 0.82          0.38 -> 0.85         14.51 -> 18.33
features: [oriented_points]
depth_check: {n_eff: 1.0}
twins: {n_eff: 10.0}
verification: {n_eff: 100.0}
shared_error: {rot_deg: 0.2, trans_m: 0.0004}
oriented_points: {shared_rot_deg: 1.758, shared_trans_m: 0.002205}
