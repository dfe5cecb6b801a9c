"""The pinhole camera model (mpgpose.geometry.camera), skew included, against independent
references: a per-pixel linear solve with K, the projection written out per point, finite
differences, and round trips."""

from __future__ import annotations

import numpy as np
import pytest

from mpgpose.geometry.camera import back_project, back_project_jacobian, pixel_rays, project


def _K(skew: float) -> np.ndarray:
    return np.array([[612.3, skew, 321.7], [0.0, 598.9, 243.1], [0.0, 0.0, 1.0]])


def _pixels(rng: np.random.Generator, shape=(50,)) -> np.ndarray:
    return rng.uniform([0.0, 0.0], [640.0, 480.0], size=(*shape, 2))


@pytest.mark.parametrize("skew", [0.0, 3.7, -25.0])
def test_pixel_rays_solve_K_per_pixel(skew):
    """The ray of every pixel is ``K⁻¹ (u, v, 1)``, here by np.linalg.solve one pixel at a time;
    its third component is 1."""
    rng = np.random.default_rng(1)
    K = _K(skew)
    uv = _pixels(rng)
    ray = pixel_rays(K, uv)
    for i in range(len(uv)):
        ref = np.linalg.solve(K, np.array([uv[i, 0], uv[i, 1], 1.0]))
        np.testing.assert_allclose(ray[i], ref, rtol=1e-12, atol=1e-15)
    assert np.all(ray[:, 2] == 1.0)


@pytest.mark.parametrize("skew", [0.0, 3.7, -25.0])
def test_project_is_the_written_out_pinhole(skew):
    """``u = (fx x + s y)/z + cx``, ``v = fy y/z + cy``, point by point."""
    rng = np.random.default_rng(2)
    K = _K(skew)
    p = rng.uniform([-0.3, -0.2, 0.3], [0.3, 0.2, 2.5], size=(40, 3))
    uv = project(K, p)
    for i, (x, y, z) in enumerate(p):
        u_ref = (K[0, 0] * x + K[0, 1] * y) / z + K[0, 2]
        v_ref = K[1, 1] * y / z + K[1, 2]
        np.testing.assert_allclose(uv[i], [u_ref, v_ref], rtol=1e-12)


@pytest.mark.parametrize("skew", [0.0, 3.7, -25.0])
def test_round_trips_with_skew(skew):
    """project(back_project(uv, z)) = uv; back_project(project(p), z(p)) = p; the depth of a
    back-projected point is the z asked for."""
    rng = np.random.default_rng(3)
    K = _K(skew)
    uv = _pixels(rng, (7, 9))  # leading axes broadcast
    z = rng.uniform(0.2, 3.0, size=(7, 9))
    P = back_project(K, uv, z)
    assert P.shape == (7, 9, 3)
    np.testing.assert_allclose(P[..., 2], z, rtol=1e-15)
    np.testing.assert_allclose(project(K, P), uv, rtol=0, atol=1e-9)
    p = rng.uniform([-0.3, -0.2, 0.3], [0.3, 0.2, 2.5], size=(30, 3))
    np.testing.assert_allclose(back_project(K, project(K, p), p[:, 2]), p, rtol=0, atol=1e-12)


def test_skew_matters():
    """With skew the rays differ from the skew-free ones (the model does not drop K[0,1])."""
    uv = np.array([[100.0, 400.0]])
    assert abs(pixel_rays(_K(10.0), uv)[0, 0] - pixel_rays(_K(0.0), uv)[0, 0]) > 1e-3


@pytest.mark.parametrize("skew", [0.0, -25.0])
def test_back_project_jacobian_matches_finite_differences(skew):
    """∂p/∂(u, v) at fixed depth, against central differences of back_project (exact for a
    map linear in the pixel, up to rounding) and against z K⁻¹[:, :2] from np.linalg.inv."""
    rng = np.random.default_rng(4)
    K = _K(skew)
    uv = _pixels(rng, (20,))
    z = rng.uniform(0.2, 3.0, size=20)
    J = back_project_jacobian(K, z)
    assert J.shape == (20, 3, 2)
    h = 0.5
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd = (back_project(K, uv + e, z) - back_project(K, uv - e, z)) / (2 * h)
        np.testing.assert_allclose(J[..., k], fd, rtol=0, atol=1e-12)
    ref = z[:, None, None] * np.linalg.inv(K)[None, :, :2]
    np.testing.assert_allclose(J, ref, rtol=1e-12, atol=1e-18)
