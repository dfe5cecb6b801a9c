"""Point-only features: the covering mixture over SO(3) against brute-force references."""

from __future__ import annotations

import numpy as np
import pytest

from mpgpose.geometry import qmul, quat_distance, quat_to_matrix, to_chart
from mpgpose.mpg.normalization import log_normalizer
from mpgpose.pipeline.feature_set import KIND_POINT
from mpgpose.sensors.point import covering_sd, icosahedral_group, point_mixtures, so3_covering

P = np.array([[0.1, -0.05, 0.6]])
p_obj = np.array([[0.035, 0.02, 0.065]])  # a corner of the salt box: the longest lever arm
COV_P = np.diag([1e-6, 1e-6, 4e-6])


def _random_quats(n, rng):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _rotation_marginal(m, q):
    """Rotation marginal of ``m`` at ``q (n,4)``: translation integrated out, per component
    ``N(x; μ_r, Σ_rr) / Z`` (w.r.t. dS), weighted — computed here from the arrays directly."""
    x = to_chart(m.tangent[None], q[:, None])  # (n,K,3)
    dx = x - m.mean[None, :, :3]
    S = m.cov[:, :3, :3]
    Si = np.linalg.inv(S)
    ll = (-0.5 * np.einsum("nki,kij,nkj->nk", dx, Si, dx) - 0.5 * np.linalg.slogdet(
        2 * np.pi * S)[1][None] - log_normalizer(m.mean[:, :3], S)[None])  # fmt: skip
    return np.exp(ll + m.log_weight[None]).sum(axis=1)


def test_icosahedral_group_is_a_group_of_60_rotations_72_degrees_apart():
    q = icosahedral_group()
    assert q.shape == (60, 4)
    d = quat_distance(q[:, None], q[None])
    np.fill_diagonal(d, np.inf)
    assert np.allclose(np.degrees(d.min()), 72.0)
    # closed under products (up to sign)
    prod = qmul(q[:, None], q[None]).reshape(-1, 4)
    nearest = np.max(np.abs(prod @ q.T), axis=1)
    assert np.allclose(nearest, 1.0)
    assert so3_covering(60).shape == (60, 4) and so3_covering(72).shape == (72, 4)


@pytest.mark.parametrize("n, max_cv", [(60, 0.03), (72, 0.10)])
def test_covering_marginal_is_nearly_uniform_over_so3(n, max_cv):
    rng = np.random.default_rng(7)
    m = point_mixtures(P, COV_P, p_obj, p_wrong=0.0, n_rotations=n)[0]
    assert len(m) == n and m.uniform_weight == 0.0
    q = _random_quats(20_000, rng)
    dens = _rotation_marginal(m, q) * np.pi**2  # 1 for the exact uniform
    assert abs(dens.mean() - 1.0) < 0.01  # the Monte-Carlo mean of a density / uniform
    assert dens.std() / dens.mean() < max_cv
    assert dens.min() > 0.85 and dens.max() < 1.25 if n == 60 else True


def test_samples_are_uniform_in_rotation_and_translation_follows_P_minus_Rp():
    rng = np.random.default_rng(11)
    m = point_mixtures(P, COV_P, p_obj, p_wrong=0.0)[0]
    q, t, _ = m.sample(40_000, rng)
    # uniform rotations: E[R] = 0 and E[q qᵀ] = I/4 (q up to sign)
    R = quat_to_matrix(q)
    assert np.abs(R.mean(axis=0)).max() < 0.03
    qq = np.einsum("ni,nj->ij", q, q) / len(q)
    assert np.abs(qq - np.eye(4) / 4).max() < 0.02
    # t = P − R p up to noise: the residual is centred and far smaller than the lever arm
    res = t - (P[0] - R @ p_obj[0])
    assert np.linalg.norm(res.mean(axis=0)) < 5e-4
    assert np.sqrt(np.mean(np.sum(res**2, axis=1))) < 0.35 * np.linalg.norm(p_obj)


def test_density_at_the_true_manifold_is_flat_and_peaked_in_translation():
    rng = np.random.default_rng(3)
    m = point_mixtures(P, COV_P, p_obj, p_wrong=0.25)[0]
    q = _random_quats(3000, rng)
    t_true = P[0] - quat_to_matrix(q) @ p_obj[0]
    lt = m.log_pdf(q, t_true)
    assert lt.std() < 0.6  # nearly the same density along the whole manifold
    # off the manifold (at the same rotation) the density falls; the resolution is that of
    # 60 wide components (measured: median drop 2.4 nats at 3 cm, 6.4 at 5 cm, 14 at 10 cm)
    dirs = rng.normal(size=q.shape[:1] + (3,))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    drop = {dx: lt - m.log_pdf(q, t_true + dx * dirs) for dx in (0.03, 0.05, 0.1)}
    assert np.median(drop[0.03]) > 1.5 and np.median(drop[0.05]) > 5.0
    assert np.percentile(drop[0.1], 1) > 7.0
    # conditional translation mean at a given rotation ≈ P − R p
    comp = m.component_log_pdf(q, t_true)  # responsibilities at the true pose
    x = to_chart(m.tangent[None], q[:, None])
    S = m.cov
    cond = m.mean[None, :, 3:] + np.einsum(
        "kij,kjl,nkl->nki", S[:, 3:, :3], np.linalg.inv(S[:, :3, :3]), x - m.mean[None, :, :3]
    )
    r = np.exp(comp - comp.max(axis=1, keepdims=True))
    r /= r.sum(axis=1, keepdims=True)
    err = np.linalg.norm((r[..., None] * cond).sum(axis=1) - t_true, axis=1)
    assert np.median(err) < 0.1 * np.linalg.norm(p_obj)


def test_symmetric_copies_and_weights():
    # two hypotheses for one feature, one for another: 120 + 60 components, weights shared
    pts = np.array([[0.0, 0.0, 0.5], [0.1, 0.0, 0.6]])
    p_h = np.array([[0.03, 0, 0], [-0.03, 0, 0], [0, 0.02, 0.0]])
    ms = point_mixtures(pts, COV_P, p_h, p_wrong=[0.2, 0.5], hyp_feature=np.array([0, 0, 1]))
    assert [len(m) for m in ms] == [120, 60]
    assert np.isclose(ms[0].uniform_weight, 0.2) and np.isclose(ms[1].uniform_weight, 0.5)
    assert np.allclose(ms[0].weights, 0.8 / 120) and np.allclose(ms[1].weights, 0.5 / 60)
    assert covering_sd(60) == pytest.approx(0.27)


def test_point_source_on_a_sample_frame():
    from mpgpose.objects import load_model
    from mpgpose.pipeline import point_source
    from mpgpose.pipeline.config import EstimateConfig
    from mpgpose.pipeline.frames import SceneFrames

    sf = SceneFrames("data_samples/saltbox_rgbd", 0)
    frame = sf.load(3, [1]).frame
    model = load_model("models/taught/obj_000001")
    cfg = EstimateConfig(features=["points"], sift={"max_features": 10})
    fs = point_source.features(frame, model, cfg, point_source.prepare(frame, cfg), None)
    assert 0 < len(fs) <= 10
    assert np.all((fs.rank >= 0) & (fs.rank <= 1)) and np.all(np.diff(fs.rank) >= 0)
    assert np.all(fs.matches["kind"] == KIND_POINT)
    # the ground truth lies on most features' manifold: high density there
    gt = sf.gt[3][0]
    from mpgpose.geometry import matrix_to_quat

    qg, tg = matrix_to_quat(gt.R_cam_obj)[None], gt.t_cam_obj[None]
    ll = np.array([m.log_pdf(qg, tg)[0] for m in fs.mixtures])
    uniform = np.log(0.25) - np.log(np.pi**2 * fs.mixtures[0].box.volume)
    assert np.mean(ll > uniform + 3.0) > 0.7


def test_point_source_copies_follow_the_models_info_symmetries():
    """The can (obj 2) has two discrete symmetries in models_info: three copies per match,
    the same hypotheses the SIFT source makes (sift_source.symmetric_hypotheses)."""
    from mpgpose.objects import load_model
    from mpgpose.pipeline import point_source, sift_source
    from mpgpose.pipeline.config import EstimateConfig
    from mpgpose.pipeline.frames import SceneFrames

    sf = SceneFrames("data_samples/can_rgbd", 0)
    frame = sf.load(0, [2]).frame
    model = load_model("models/taught/obj_000002")
    syms = model.info.symmetries_discrete
    assert len(syms) == 2
    cfg = EstimateConfig(features=["points"], sift={"max_features": 6})
    fs = point_source.features(frame, model, cfg, point_source.prepare(frame, cfg), None)
    assert len(fs) > 0
    assert all(len(m) == 3 * cfg.point_rotations for m in fs.mixtures)
    taught = np.array([int(lab.split(":")[1]) for lab in fs.labels])
    hyp_f, p_hyp, _, _ = sift_source.symmetric_hypotheses(model, taught)
    S = np.asarray(syms[0], float)
    p0 = model.features.positions[taught[0]]
    assert np.allclose(p_hyp[hyp_f == 0][1], S[:3, :3] @ p0 + S[:3, 3])
