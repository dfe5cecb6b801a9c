"""Baselines recover known poses from synthetic matches (mpgpose.evaluation.baselines)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpgpose.errors import InputError
from mpgpose.evaluation.baselines import (
    Matches,
    depth_region_points,
    icp_refine,
    kabsch,
    kabsch_icp,
    kabsch_ransac,
    load_matches,
    pnp_ransac,
    sample_surface,
)
from mpgpose.evaluation.metrics import rotation_error_deg

K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])


def box_mesh(sx=0.07, sy=0.04, sz=0.13):
    v = np.array([[x, y, z] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)
                  for z in (-sz / 2, sz / 2)])  # fmt: skip
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    # orient faces outward
    c = v[f].mean(1)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    f[np.sum(n * c, 1) < 0] = f[np.sum(n * c, 1) < 0][:, ::-1]
    return v, f


def scene(rng, n=150, outliers=0.0):
    R = Rotation.random(random_state=rng).as_matrix()
    t = np.r_[0.03, -0.02, 0.55]
    v, f = box_mesh()
    p_obj = sample_surface(v, f, n, rng)[0]
    p_cam = p_obj @ R.T + t
    uv = (p_cam @ K.T)[:, :2] / (p_cam @ K.T)[:, 2:]
    bad = rng.random(n) < outliers
    uv[bad] = rng.uniform([0, 0], [640, 480], (bad.sum(), 2))
    p_cam[bad] = t + rng.uniform(-0.1, 0.1, (bad.sum(), 3))
    return R, t, p_obj, p_cam, uv, bad


def test_kabsch_batched_exact():
    rng = np.random.default_rng(0)
    R = Rotation.random(4, random_state=1).as_matrix()
    t = rng.normal(size=(4, 3))
    P = rng.normal(size=(4, 10, 3))
    Q = np.einsum("bij,bnj->bni", R, P) + t[:, None]
    Re, te = kabsch(P, Q)
    np.testing.assert_allclose(Re, R, atol=1e-12)
    np.testing.assert_allclose(te, t, atol=1e-12)
    # a reflection in the data still yields a proper rotation
    Rr, _ = kabsch(P[0], P[0] * [1, 1, -1])
    assert np.linalg.det(Rr) == pytest.approx(1.0)


@pytest.mark.parametrize("outliers", [0.0, 0.3])
def test_pnp_recovers_pose(outliers):
    rng = np.random.default_rng(1)
    R, t, p_obj, _, uv, bad = scene(rng, outliers=outliers)
    r = pnp_ransac(uv, p_obj, K, np.random.default_rng(5))
    assert r.success
    assert rotation_error_deg(r.R, R) < 1e-6 and np.linalg.norm(r.t - t) < 1e-8
    assert not r.inliers[bad].any() and r.inliers[~bad].all()
    r2 = pnp_ransac(uv, p_obj, K, np.random.default_rng(5))
    np.testing.assert_array_equal(r.R, r2.R)  # seeded


@pytest.mark.parametrize("outliers", [0.0, 0.3])
def test_kabsch_ransac_recovers_pose(outliers):
    rng = np.random.default_rng(2)
    R, t, p_obj, p_cam, _, bad = scene(rng, outliers=outliers)
    p_cam[rng.random(len(p_cam)) < 0.1] = np.nan  # no depth for some
    r = kabsch_ransac(p_obj, p_cam, np.random.default_rng(3))
    assert r.success
    assert rotation_error_deg(r.R, R) < 1e-6 and np.linalg.norm(r.t - t) < 1e-9
    assert not r.inliers[bad].any()
    assert r.info["n_inliers"] == int((~bad & np.isfinite(p_cam).all(1)).sum())


def test_failures_are_reported_not_raised():
    r = pnp_ransac(np.zeros((3, 2)), np.zeros((3, 3)), K, np.random.default_rng(0))
    assert not r.success and np.isnan(r.R).all() and "need 6" in r.info["reason"]
    r = kabsch_ransac(np.zeros((2, 3)), np.zeros((2, 3)), np.random.default_rng(0))
    assert not r.success


def render_box_depth(R, t, H=480, W=640):
    """Exact depth of the box by ray casting (6 planes), 0 = background."""
    v, f = box_mesh()
    half = v.max(0)
    uu, vv = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu, float)], -1)
    # ray in the object frame: o + s·e
    o = -R.T @ t
    e = d @ R  # R^T d
    with np.errstate(divide="ignore", invalid="ignore"):
        s1 = (-half - o) / e
        s2 = (half - o) / e
    near = np.nanmax(np.minimum(s1, s2), -1)
    far = np.nanmin(np.maximum(s1, s2), -1)
    hit = (near <= far) & (near > 0)
    return np.where(hit, near, 0.0)  # z = s because d_z = 1


def test_kabsch_icp_on_depth_refines_a_noisy_start():
    rng = np.random.default_rng(4)
    R = Rotation.from_rotvec([0.4, -0.7, 0.2]).as_matrix()
    t = np.r_[0.02, 0.01, 0.5]
    depth = render_box_depth(R, t)
    assert (depth > 0).sum() > 2000
    v, f = box_mesh()
    surf = sample_surface(v, f, 4000, np.random.default_rng(0))
    # matches whose 3-D points are noisy (2 mm): RANSAC alone is off, ICP on depth fixes it
    p_obj = sample_surface(v, f, 60, rng)[0]
    p_cam = p_obj @ R.T + t + rng.normal(0, 0.002, (60, 3))
    uv = (p_cam @ K.T)[:, :2] / (p_cam @ K.T)[:, 2:]
    m = Matches(uv, p_obj, p_cam, K, np.zeros(60, np.int64))
    diam = float(np.linalg.norm(2 * v.max(0)))
    init = kabsch_ransac(p_obj, p_cam, np.random.default_rng(1))
    r = kabsch_icp(m, np.random.default_rng(1), surf, diam, depth)
    assert r.success and r.info["icp_source"] == "depth"
    e0 = rotation_error_deg(init.R, R) + 1e3 * np.linalg.norm(init.t - t)
    e1 = rotation_error_deg(r.R, R) + 1e3 * np.linalg.norm(r.t - t)
    assert e1 < 0.5 * e0 and np.linalg.norm(r.t - t) < 0.001 and rotation_error_deg(r.R, R) < 0.5
    # region extraction only keeps points near the object
    pts = depth_region_points(depth, K, R, t, surf[0], diam)
    assert len(pts) > 1000 and np.all(np.linalg.norm(pts - t, axis=1) < 0.6 * diam)
    # no depth: falls back to the matched points
    r2 = kabsch_icp(m, np.random.default_rng(1), surf, diam, None)
    assert r2.success and r2.info["icp_source"] == "matches"


def test_icp_refine_point_to_plane_converges():
    v, f = box_mesh()
    pts, nrm = sample_surface(v, f, 3000, np.random.default_rng(0))
    R = Rotation.from_rotvec([0.1, 0.5, -0.3]).as_matrix()
    t = np.r_[0.0, 0.0, 0.6]
    scene_pts = sample_surface(v, f, 800, np.random.default_rng(1))[0] @ R.T + t
    R0 = Rotation.from_rotvec([0.02, -0.01, 0.03]).as_matrix() @ R
    Rr, tr, info = icp_refine(R0, t + [0.004, -0.003, 0.002], scene_pts, pts, nrm, 0.02, 50)
    assert rotation_error_deg(Rr, R) < 0.2 and np.linalg.norm(tr - t) < 0.0005
    assert info["fitness"] > 0.95


def test_load_matches_validates(tmp_path):
    p = tmp_path / "m.npz"
    np.savez(p, uv=np.zeros((4, 2)), p_obj=np.zeros((4, 3)), p_cam=np.zeros((3, 3)), K=K)
    with pytest.raises(InputError, match="p_cam"):
        load_matches(p)
    np.savez(p, uv=np.zeros((4, 2)), p_obj=np.zeros((4, 3)), K=K)
    with pytest.raises(InputError, match="p_cam"):
        load_matches(p)
    np.savez(p, uv=np.zeros((4, 2)), p_obj=np.zeros((4, 3)), p_cam=np.zeros((4, 3)), K=K)
    assert load_matches(p).kind.shape == (4,)
