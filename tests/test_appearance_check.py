"""Guided matching (perception/guided_matching.py) and the appearance check of modes
(pipeline/appearance_check.py).

References: brute force (every prediction against every keypoint, every feature one by one),
Monte Carlo for the projected pixel sd, and ground-truth poses of shipped samples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mpgpose.geometry.quaternion import matrix_to_quat, quat_to_matrix
from mpgpose.perception.guided_matching import guided_match, predict_features
from mpgpose.pipeline.appearance_check import (
    AppearanceCheck,
    bin_log_ratios,
    indistinguishable,
    projected_sd_px,
)
from mpgpose.pipeline.config import EstimateConfig
from mpgpose.pipeline.frame_task import load_models
from mpgpose.pipeline.frames import SceneFrames

ROOT = Path(__file__).resolve().parents[1]


def _unit_rows(a: np.ndarray) -> np.ndarray:
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def test_guided_match_equals_brute_force():
    rng = np.random.default_rng(3)
    Q, P, D = 300, 200, 16
    xy = rng.uniform(0, 100, (Q, 2))
    size = rng.uniform(1, 12, Q)
    desc = _unit_rows(rng.uniform(0, 1, (Q, D)))
    # half the predictions sit next to a keypoint with a similar descriptor, half anywhere
    src = rng.integers(0, Q, P)
    uv = np.where(np.arange(P)[:, None] % 2 == 0, xy[src] + rng.normal(0, 2, (P, 2)),
                  rng.uniform(0, 100, (P, 2)))  # fmt: skip
    taught = _unit_rows(desc[src] + rng.normal(0, 0.04, (P, D)))
    radius = rng.uniform(1, 6, P)
    size_pred = size[src] * rng.uniform(0.4, 2.5, P)
    matched, best = guided_match(uv, radius, size_pred, taught, xy, size, desc, 0.3, 2.0)
    ref = np.full(P, np.inf)
    for p in range(P):
        for q in range(Q):
            r = size[q] / size_pred[p]
            if np.linalg.norm(uv[p] - xy[q]) <= radius[p] and 0.5 <= r <= 2.0:
                ref[p] = min(ref[p], np.linalg.norm(taught[p] - desc[q]))
    assert np.array_equal(np.isfinite(best), np.isfinite(ref))
    assert np.allclose(best[np.isfinite(ref)], ref[np.isfinite(ref)], atol=1e-9)
    assert np.array_equal(matched, ref <= 0.3)
    assert 10 < matched.sum() < P - 10  # both outcomes occur


def test_predict_features_equals_per_feature_rules():
    rng = np.random.default_rng(4)
    N, M, H, W = 150, 3, 60, 80
    K = np.array([[200.0, 0, 40], [0, 200.0, 30], [0, 0, 1]])
    pos = rng.uniform(-0.05, 0.05, (N, 3))
    nrm = _unit_rows(rng.normal(size=(N, 3)))
    scales = rng.uniform(0.001, 0.01, N)
    cone = rng.uniform(20, 80, N)
    R = quat_to_matrix(_unit_rows(rng.normal(size=(M, 4))))
    t = np.array([[0.0, 0, 0.4], [0.02, -0.01, 0.5], [0.3, 0, 0.3]])
    depth = rng.uniform(0.3, 0.7, (H, W))
    depth[rng.uniform(size=(H, W)) < 0.1] = np.nan
    pr = predict_features(R, t, pos, nrm, scales, cone, K, depth, 0.015, 3.0)
    for m in range(M):
        for i in range(N):
            p = R[m] @ pos[i] + t[m]
            n = R[m] @ nrm[i]
            u, v = K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]
            ang = np.degrees(np.arccos(np.clip(-n @ p / np.linalg.norm(p), -1, 1)))
            ok = ang < cone[i] and scales[i] * K[0, 0] / p[2] >= 3.0
            ok = ok and -0.5 <= u < W - 0.5 and -0.5 <= v < H - 0.5
            if ok:
                d = depth[int(round(v)), int(round(u))]
                ok = not (d < p[2] - 0.015)
            assert pr.expected[m, i] == ok, (m, i)
            assert np.allclose(pr.uv[m, i], [u, v])
    assert 0 < pr.expected.sum() < M * N


def test_projected_sd_matches_monte_carlo():
    rng = np.random.default_rng(5)
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    pos = np.array([[0.03, 0.02, 0.01], [-0.04, 0.0, 0.02]])
    tangent = matrix_to_quat(quat_to_matrix(_unit_rows(rng.normal(size=(1, 4)))))
    mean = np.array([[0.01, -0.02, 0.005, 0.05, -0.02, 0.8]])
    A = rng.normal(size=(6, 6)) * np.array([0.004] * 3 + [0.001] * 3)[:, None]
    cov = (A @ A.T)[None]
    sd = projected_sd_px(tangent, mean, cov, pos, K)[0]
    # reference: Monte Carlo of the chart Gaussian (narrow: the projection is near-linear)
    from mpgpose.sensors.depth_check import component_poses

    y = rng.multivariate_normal(mean[0], cov[0], 20000)
    Rs, ts = component_poses(np.repeat(tangent, len(y), 0), y)
    p = np.einsum("kij,nj->kni", Rs, pos) + ts[:, None]
    uv = np.stack([K[0, 0] * p[..., 0] / p[..., 2], K[1, 1] * p[..., 1] / p[..., 2]], -1)
    for i in range(len(pos)):
        lam = np.linalg.eigvalsh(np.cov(uv[:, i].T)).max()
        assert abs(sd[i] / np.sqrt(lam) - 1) < 0.03


def test_indistinguishable_groups_by_brute_force():
    rng = np.random.default_rng(6)
    base = rng.uniform(0, 100, (40, 2))
    shifts = np.array([0.0, 2.0, 3.9, 30.0, 31.0, 80.0])  # chain 0-1-2 (steps <= 2), 3-4, 5
    uv = base[None] + shifts[:, None, None] * np.array([1.0, 0.0])
    uv[1, :3] = np.nan  # behind the camera for a few features: the median still decides
    same = indistinguishable(uv, 2.0)
    ref = np.zeros((6, 6), bool)
    for group in ([0, 1, 2], [3, 4], [5]):
        ref[np.ix_(group, group)] = True
    assert np.array_equal(same, ref)


def test_bin_log_ratios():
    hit, miss = bin_log_ratios([0.2, 0.5], [0.01, 0.05])
    assert np.allclose(hit, [np.log(20), np.log(10)])
    assert np.allclose(miss, [np.log(0.8 / 0.99), np.log(0.5 / 0.95)])


def _rgbd_sample():
    model = load_models([ROOT / "models" / "taught" / "obj_000001"])[1]
    sf = SceneFrames(ROOT / "data_samples" / "saltbox_rgbd", 0)
    return model, sf.load(0, [1]).frame, sf.gt[0][0]


def test_true_pose_has_more_appearance_evidence_than_displaced_ones():
    model, frame, gt = _rgbd_sample()
    cfg = EstimateConfig()
    chk = AppearanceCheck(frame, model, cfg)
    q = matrix_to_quat(gt.R_cam_obj)
    turn = quat_to_matrix(np.array([np.cos(0.3), 0, np.sin(0.3), 0])) @ gt.R_cam_obj
    qs = np.stack([q, q, matrix_to_quat(turn)])
    t = gt.t_cam_obj
    mean = np.zeros((3, 6))
    mean[:, 3:] = [t, t + [0.06, 0.0, 0.0], t]
    cov = np.repeat(np.diag([1e-6] * 3 + [1e-6] * 3)[None], 3, 0)
    dlog = chk.log_factor(qs, mean, cov)
    expected, hits, _ = chk.counts(qs, mean, cov)
    assert hits[0].sum() > 20 and hits[0].sum() > 5 * hits[1:].sum(1).max()
    assert dlog[0] == 0.0 and dlog[1] < -10 and dlog[2] < -10
    # one component: nothing to compare, no change (and no work)
    one = AppearanceCheck(frame, model, cfg)
    assert np.array_equal(one.log_factor(qs[:1], mean[:1], cov[:1]), [0.0])
    assert one._kp is None


def test_stereo_sample_tie_is_decided_by_appearance():
    """saltbox_stereo image 3: three SIFT matches, two on clutter; the depth leaves the true
    mode (1.13 m) and a wrong one (1.65 m, flat on the background) at equal mass. Guided
    matching decides for the GT pose."""
    from mpgpose.pipeline.estimator import estimate_object, prepare_frame
    from mpgpose.pipeline.frames import FrameConfig

    model = load_models([ROOT / "models" / "taught" / "obj_000001"])[1]
    sf = SceneFrames(ROOT / "data_samples" / "saltbox_stereo", 0, "stereo", FrameConfig())
    frame, gt = sf.load(3, [1]).frame, sf.gt[3][0]
    out = {}
    for on in (False, True):
        cfg = EstimateConfig(features=["sift"], appearance={"enabled": on})
        m = estimate_object(frame, model, cfg, prepare_frame(frame, cfg)).mixture
        w = np.exp(m.log_weight)
        near = np.linalg.norm(m.mean[:, 3:] - gt.t_cam_obj, axis=1) < 0.02
        out[on] = (w[near].sum(), w[~near].max(initial=0.0))
    right_off, wrong_off = out[False]
    assert wrong_off > 0.3 and abs(right_off - wrong_off) < 0.02  # the tie
    right_on, wrong_on = out[True]
    assert right_on > 0.6 and wrong_on < 0.05


def test_model_without_taught_features_changes_nothing():
    model, frame, gt = _rgbd_sample()
    model.features = model.features.subset(np.zeros(len(model.features), bool))
    q = np.stack([matrix_to_quat(gt.R_cam_obj)] * 2)
    mean = np.zeros((2, 6))
    mean[:, 3:] = gt.t_cam_obj
    mean[1, 3] += 0.05
    cov = np.repeat(np.eye(6)[None] * 1e-6, 2, 0)
    chk = AppearanceCheck(frame, model, EstimateConfig())
    assert np.array_equal(chk.log_factor(q, mean, cov), [0.0, 0.0])
    model.features = None  # a mesh-only model (ObjectModel(..., features=None)), as on LM-O
    chk = AppearanceCheck(frame, model, EstimateConfig())
    assert np.array_equal(chk.log_factor(q, mean, cov), [0.0, 0.0])
    # the near-mode grouping alone: every mode is its own group even with nothing to compare
    assert np.array_equal(indistinguishable(np.zeros((3, 0, 2)), 3.0), np.eye(3, dtype=bool))
