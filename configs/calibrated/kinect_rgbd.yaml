# Calibrated estimator settings: an overlay for `mpgpose estimate --config` (made by
# `mpgpose calibrate`, docs/calibrate.md).
# Made 2026-12-18 23:54 UTC by: mpgpose calibrate /work/shared/realdata/ycbv_train_real/train_real /work/shared/realdata/lmo_test_000002_im000003/test/000002 --model out/calib/models_ycbv --model out/calib/models_lmo -o out/calib/kinect_rgbd.yaml --config out/calib/op.yaml --grid depth_check_n_eff=10,3,1 --grid verify_n_eff=100,10
# Calibration data: /work/shared/realdata/ycbv_train_real/train_real, /work/shared/realdata/lmo_test_000002_im000003/test/000002
# Models: out/calib/models_ycbv, out/calib/models_lmo
# Base config: out/calib/op.yaml, which held only `features: [oriented_points]` (carried below).
# Models: copies of each dataset's models/ taught into out/calib with `mpgpose teach MODELS --views 0 --no-edges`.
# Run time: 46 min on the shared 2-core machine under load 7-11 (7 frames, 34 instances,
# 6 grid points; the reasoning per object and grid point dominates).
# Grid tried: depth_check_n_eff [10.0, 3, 1]; verify_n_eff [100.0, 10]
# Objective (mean log density of the GT at its twins, nats, 34 instances): 4.94 before, 11.58 after
# Leave-one-scene-out mean log density: 4.94 -> 8.43
# Coverage (GT inside the alpha-highest-density region; before = base config, after =
# this file; per scene: fitted on the other scenes):
#   scored                               n     50% before->after     90% before->after     95% before->after  mean log p before->after
#   0/0                                  6       0.00 -> 0.33          0.33 -> 0.33          0.33 -> 0.33         -3.74 -> -1.41
#   0/1                                  8       0.00 -> 0.50          0.25 -> 0.62          0.25 -> 0.62          1.54 -> 10.16
#   0/2                                 12       0.08 -> 0.67          0.25 -> 0.75          0.25 -> 0.75         12.26 -> 8.06
#   1/2                                  8       0.00 -> 0.12          0.25 -> 0.50          0.25 -> 0.50          3.88 -> 14.66
#   held-out (all)                      34       0.03 -> 0.44          0.26 -> 0.59          0.26 -> 0.59          4.94 -> 8.43
#   in-sample                           34       0.03 -> 0.38          0.26 -> 0.56          0.26 -> 0.65          4.94 -> 11.58
features: [oriented_points]
depth_check: {n_eff: 1.0}
verification: {n_eff: 100.0}
shared_error: {rot_deg: 0.2, trans_m: 0.0004}
oriented_points: {shared_rot_deg: 2.518, shared_trans_m: 0.001844}
