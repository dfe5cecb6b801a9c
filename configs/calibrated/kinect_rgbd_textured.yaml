# Calibrated estimator settings: an overlay for `mpgpose estimate --config` (made by
# `mpgpose calibrate`, docs/calibrate.md).
# Made 2026-12-21 20:48 UTC by: mpgpose calibrate /tmp/calib-texture/bench/frames/im000001/000000 /tmp/calib-texture/bench/frames/im000020/000000 /tmp/calib-texture/bench/frames/im000001/000001 /tmp/calib-texture/bench/frames/im000020/000001 /tmp/calib-texture/bench/frames/im000001/000002 /tmp/calib-texture/bench/frames/im000020/000002 /work/shared/realdata/lmo_test_000002_im000003/test/000002 --model /tmp/calib-texture/bench/models/ycbv_000000_from_im000020 --model /tmp/calib-texture/bench/models/ycbv_000000_from_im000001 --model /tmp/calib-texture/bench/models/ycbv_000001_from_im000020 --model /tmp/calib-texture/bench/models/ycbv_000001_from_im000001 --model /tmp/calib-texture/bench/models/ycbv_000002_from_im000020 --model /tmp/calib-texture/bench/models/ycbv_000002_from_im000001 --model /tmp/calib-texture/bench/models/lmo_op -o /tmp/calib-texture/cal/kinect_rgbd_textured.yaml --grid depth_check.n_eff=10,1 --grid twins.n_eff=10,3 --grid appearance.weight=0.5,0.2 --fold ycbv --fold ycbv --fold ycbv --fold ycbv --fold ycbv --fold ycbv --fold lmo
# Calibration data: /tmp/calib-texture/bench/frames/im000001/000000, /tmp/calib-texture/bench/frames/im000020/000000, /tmp/calib-texture/bench/frames/im000001/000001, /tmp/calib-texture/bench/frames/im000020/000001, /tmp/calib-texture/bench/frames/im000001/000002, /tmp/calib-texture/bench/frames/im000020/000002, /work/shared/realdata/lmo_test_000002_im000003/test/000002
# Models: /tmp/calib-texture/bench/models/ycbv_000000_from_im000020, /tmp/calib-texture/bench/models/ycbv_000000_from_im000001, /tmp/calib-texture/bench/models/ycbv_000001_from_im000020, /tmp/calib-texture/bench/models/ycbv_000001_from_im000001, /tmp/calib-texture/bench/models/ycbv_000002_from_im000020, /tmp/calib-texture/bench/models/ycbv_000002_from_im000001, /tmp/calib-texture/bench/models/lmo_op
# Base config: built-in defaults
# Setup (benchmarks/realdata_ycbv.py's work folder /tmp/calib-texture/bench): each of the six
# YCB-V frames is its own one-frame dataset whose models (`mpgpose teach MODELS --views 0
# --no-edges --images OTHER_FRAME --min-obs 1`) carry SIFT taught from the OTHER frame of
# its video ("texture known": optimistic, the frames are 0.6 s apart; not a held-out result
# for the texture); `--fold ycbv` makes each video one leave-one-scene-out fold; LM-O's models
# have no SIFT (auto runs oriented points there). Base config: the defaults (features: auto,
# appearance check and twins step on). Code: commit 4aa8e31 (a worktree, no local changes).
# Run time: 9 min on the shared 2-core machine (load ~8; 7 frames, 34 instances, 8 grid
# points, one feature pass). LOSO settings per fold: kinect_rgbd_textured.loso.json
# (this command's --report).
# Grid tried: depth_check_n_eff [10.0, 1]; twins.n_eff [10.0, 3]; appearance.weight [0.5, 0.2]
# Objective (mean log density of the GT at its twins, nats, 34 instances): 8.99 before, 17.06 after
# Leave-one-scene-out mean log density: 8.99 -> 16.53
# Coverage (GT inside the alpha-highest-density region; before = base config, after =
# this file; per scene: fitted on the other scenes):
#   scored                               n     50% before->after     90% before->after     95% before->after  mean log p before->after
#   lmo/2                                8       0.00 -> 0.12          0.25 -> 0.62          0.25 -> 0.62          8.53 -> 15.54
#   ycbv/0                               6       0.00 -> 0.83          0.33 -> 1.00          0.33 -> 1.00         18.69 -> 22.86
#   ycbv/1                               8       0.00 -> 0.38          0.00 -> 0.62          0.00 -> 0.62          5.76 -> 18.18
#   ycbv/2                              12       0.25 -> 0.75          0.33 -> 0.75          0.33 -> 0.75          6.59 -> 12.93
#   held-out (all)                      34       0.09 -> 0.53          0.24 -> 0.74          0.24 -> 0.74          8.99 -> 16.53
#   in-sample                           34       0.09 -> 0.62          0.24 -> 0.79          0.24 -> 0.79          8.99 -> 17.06
depth_check: {n_eff: 10.0}
twins: {n_eff: 10.0}
appearance: {weight: 0.2}
shared_error: {rot_deg: 1.996, trans_m: 0.001643}
oriented_points: {shared_rot_deg: 2.735, shared_trans_m: 0.002078}
