"""Keypoint measurement (mpgpose.perception.keypoint_geometry) with a skewed camera, against an
independent reference: the plane's depth image and 3-D points by a per-pixel linear solve
with K, and the pixel-noise covariance by Monte Carlo."""

from __future__ import annotations

import numpy as np

from mpgpose.perception.keypoint_geometry import measure_keypoints, point_covariances

K_SKEW = np.array([[600.0, 12.0, 319.5], [0.0, 590.0, 239.5], [0.0, 0.0, 1.0]])
N_TRUE = np.array([0.3, -0.4, -1.0]) / np.linalg.norm([0.3, -0.4, -1.0])
X0 = np.array([0.05, 0.02, 0.8])  # a point of the plane n·X = n·X0


def _plane_depth(K: np.ndarray, H: int = 480, W: int = 640) -> np.ndarray:
    """Depth of the plane at every pixel: ray K⁻¹(u, v, 1) by np.linalg.solve, scaled to it."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    ray = np.linalg.solve(K, pix).T  # (HW,3), z = 1
    return ((N_TRUE @ X0) / (ray @ N_TRUE)).reshape(H, W)


def test_points_and_normals_on_a_plane_with_skew():
    """On an exact plane seen by a skewed camera: points on the plane where the reference
    solve puts them, normals exact (the inverse-depth fit is linear in pixels for any K)."""
    depth = _plane_depth(K_SKEW)
    sd = np.full_like(depth, 0.001)
    uv = np.array([[200.0, 150.0], [320.0, 240.0], [450.0, 300.0], [100.0, 400.0]])
    angle = np.array([0.0, 0.7, -1.2, 2.5])
    meas, keep = measure_keypoints(
        depth, sd, K_SKEW, uv, angle, depth_window_px=2, max_depth_spread_m=0.01,
        pixel_sd_px=1.0, normal_window_px=6, normal_fit_iterations=2, normal_sd_margin=2.0,
        normal_max_tilt_deg=80.0, normal_sd_min_deg=4.0, cone_prior_deg=20.0,
    )  # fmt: skip
    assert keep.all()
    z = depth[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    ref = np.stack(
        [np.linalg.solve(K_SKEW, [u, v, 1.0]) * zi for (u, v), zi in zip(uv, z, strict=True)]
    )
    # the window median of an affine inverse depth is within a hair of the centre's depth
    np.testing.assert_allclose(meas["P"], ref, rtol=0, atol=2e-5)
    n = meas["normal"]
    n = np.where((n @ N_TRUE < 0)[:, None], -n, n)
    assert np.all(np.arccos(np.clip(n @ N_TRUE, -1, 1)) < 1e-6)
    assert meas["fitted"].all()
    # directions lie in the plane and are seen along the keypoint angle (projected with K,
    # written out: u = (fx x + s y)/z + cx, v = fy y/z + cy)
    d = meas["dir"]
    assert np.all(np.abs(d @ N_TRUE) < 1e-6 * np.linalg.norm(d, axis=1))

    def pix(X):
        return np.stack([(K_SKEW[0, 0] * X[:, 0] + K_SKEW[0, 1] * X[:, 1]) / X[:, 2] + K_SKEW[0, 2],
                         K_SKEW[1, 1] * X[:, 1] / X[:, 2] + K_SKEW[1, 2]], axis=1)  # fmt: skip

    step = pix(meas["P"] + d) - pix(meas["P"])
    seen = np.arctan2(step[:, 1], step[:, 0])
    assert np.all(np.abs(np.angle(np.exp(1j * (seen - angle)))) < 1e-3)


def test_pixel_covariance_matches_monte_carlo_with_skew():
    """Σ_P with no depth noise: the spread of back-projected points of pixels jittered by
    pixel_sd (Monte Carlo, per-pixel solves with K) at a fixed depth; a large skew makes the
    x-y coupling measurable."""
    rng = np.random.default_rng(5)
    K = K_SKEW.copy()
    K[0, 1] = 60.0
    uv, z, s_px, n = np.array([410.0, 120.0]), 1.3, 1.5, 200_000
    P = np.linalg.solve(K, [uv[0], uv[1], 1.0]) * z
    cov = point_covariances(K, P[None], np.zeros(1), s_px)[0]
    jit = uv + s_px * rng.standard_normal((n, 2))
    pts = np.linalg.solve(K, np.stack([jit[:, 0], jit[:, 1], np.ones(n)])).T * z
    emp = np.cov(pts.T)
    # variances: Monte Carlo relative sd sqrt(2/n) = 0.3 %; covariance: sd sqrt(c00 c11 / n)
    np.testing.assert_allclose(np.diag(cov)[:2], np.diag(emp)[:2], rtol=0.02)
    assert abs(cov[0, 1] - emp[0, 1]) < 5 * np.sqrt(cov[0, 0] * cov[1, 1] / n)
    assert abs(cov[0, 1]) > 20 * np.sqrt(cov[0, 0] * cov[1, 1] / n)  # the skew couples x, y
    assert np.all(cov[2] == 0.0) and np.all(cov[:, 2] == 0.0)  # no depth noise: none along z
