# Calibrated estimator settings: an overlay for `mpgpose estimate --config` (made by
# `mpgpose calibrate`, docs/calibrate.md).
# Made 2026-12-21 21:27 UTC by: mpgpose calibrate /tmp/calib-texture/bench2/frames/im000001/000000 /tmp/calib-texture/bench2/frames/im000020/000000 /tmp/calib-texture/bench2/frames/im000001/000001 /tmp/calib-texture/bench2/frames/im000020/000001 /tmp/calib-texture/bench2/frames/im000001/000002 /tmp/calib-texture/bench2/frames/im000020/000002 /work/shared/realdata/lmo_test_000002_im000003/test/000002 --model /tmp/calib-texture/bench2/models/ycbv_000000_from_im000020 --model /tmp/calib-texture/bench2/models/ycbv_000000_from_im000001 --model /tmp/calib-texture/bench2/models/ycbv_000001_from_im000020 --model /tmp/calib-texture/bench2/models/ycbv_000001_from_im000001 --model /tmp/calib-texture/bench2/models/ycbv_000002_from_im000020 --model /tmp/calib-texture/bench2/models/ycbv_000002_from_im000001 --model /tmp/calib-texture/bench2/models/lmo_op -o /tmp/calib-texture/cal3/kinect_rgbd_textured.yaml --grid covariance_inflation=1,2,3 --grid depth_check.n_eff=10,1 --fold ycbv --fold ycbv --fold ycbv --fold ycbv --fold ycbv --fold ycbv --fold lmo
# Calibration data: /tmp/calib-texture/bench2/frames/im000001/000000, /tmp/calib-texture/bench2/frames/im000020/000000, /tmp/calib-texture/bench2/frames/im000001/000001, /tmp/calib-texture/bench2/frames/im000020/000001, /tmp/calib-texture/bench2/frames/im000001/000002, /tmp/calib-texture/bench2/frames/im000020/000002, /work/shared/realdata/lmo_test_000002_im000003/test/000002
# Models: /tmp/calib-texture/bench2/models/ycbv_000000_from_im000020, /tmp/calib-texture/bench2/models/ycbv_000000_from_im000001, /tmp/calib-texture/bench2/models/ycbv_000001_from_im000020, /tmp/calib-texture/bench2/models/ycbv_000001_from_im000001, /tmp/calib-texture/bench2/models/ycbv_000002_from_im000020, /tmp/calib-texture/bench2/models/ycbv_000002_from_im000001, /tmp/calib-texture/bench2/models/lmo_op
# Base config: built-in defaults
# Setup (benchmarks/realdata_ycbv.py's work folder /tmp/calib-texture/bench2): each of the six
# YCB-V frames is its own one-frame dataset whose models (`mpgpose teach MODELS --views 0
# --no-edges --images OTHER_FRAME --min-obs 1`) carry SIFT taught from the OTHER frame of
# its video ("texture known": optimistic, the frames are 0.6 s apart; not a held-out result
# for the texture); `--fold ycbv` makes each video one leave-one-scene-out fold; LM-O's models
# have no SIFT (auto runs oriented points there). Base config: the defaults (features: auto,
# appearance check, twins step, texture check on). Code: commit 247ea0c (a worktree, no local
# changes). Run time: 20 min on the shared 2-core machine (load ~10; 7 frames, 34 instances,
# 6 grid points, 3 feature passes). LOSO settings per fold: kinect_rgbd_textured.loso.json
# (this command's --report). docs/calibrate.md has the figures and what they mean.
# Grid tried: covariance_inflation [1.0, 2, 3]; depth_check_n_eff [10.0, 1]
# Objective (mean log density of the GT at its twins, nats, 34 instances): 9.30 before, 18.42 after
# Leave-one-scene-out mean log density: 9.30 -> 16.68
# Coverage (GT inside the alpha-highest-density region; before = base config, after =
# this file; per scene: fitted on the other scenes):
#   scored                               n     50% before->after     90% before->after     95% before->after  mean log p before->after
#   lmo/2                                8       0.00 -> 0.50          0.25 -> 0.75          0.25 -> 0.88          8.74 -> 15.24
#   ycbv/0                               6       0.00 -> 1.00          0.33 -> 1.00          0.33 -> 1.00         19.33 -> 23.55
#   ycbv/1                               8       0.00 -> 0.00          0.00 -> 0.50          0.00 -> 0.50          6.09 -> 18.51
#   ycbv/2                              12       0.25 -> 0.75          0.33 -> 0.75          0.33 -> 0.75          6.81 -> 12.98
#   held-out (all)                      34       0.09 -> 0.56          0.24 -> 0.74          0.24 -> 0.76          9.30 -> 16.68
#   in-sample                           34       0.09 -> 0.53          0.24 -> 0.74          0.24 -> 0.79          9.30 -> 18.42
shared_error: {covariance_inflation: 3.0, rot_deg: 1.829, trans_m: 0.001441}
depth_check: {n_eff: 10.0}
oriented_points: {shared_rot_deg: 1.415, shared_trans_m: 0.002675}
