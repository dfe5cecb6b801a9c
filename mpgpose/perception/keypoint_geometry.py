"""Image keypoints measured in 3-D from a depth image: point, covariance, normal, direction.

For keypoints at pixels ``uv (n,2)`` with image angles ``angle (n,)`` (rad, image axes x right,
y down) and a depth image with its per-pixel sd, :func:`measure_keypoints` gives, in the
camera frame (OpenCV axes, metres; the camera model of :mod:`mpgpose.geometry.camera`):

* the 3-D point: the median depth of a ``(2r+1)²`` window, back-projected; keypoints whose
  window lies across a depth edge (robust spread too large) or is mostly without depth are
  dropped;
* its covariance: the depth sd along the viewing ray plus the pixel localization sd across it;
* the surface normal from a plane fit of the local inverse depth (:func:`plane_normals`),
  towards the camera, or the visibility-cone prior (the viewing direction) where no plane fits;
* the direction of the keypoint angle on the tangent plane (the teaching used the same
  construction).

Plain arrays and numbers in, plain arrays out: the pipeline's SIFT sources unpack their
configuration and call these (:mod:`mpgpose.pipeline.sift_matches`).
"""

from __future__ import annotations

import warnings

import numpy as np

from ..geometry.camera import back_project_jacobian, pixel_rays

__all__ = [
    "keypoint_depths", "keypoint_normals", "measure_keypoints", "pixel_windows", "plane_normals",
    "point_covariances", "tangent_directions",
]  # fmt: skip


def pixel_windows(img: np.ndarray, uv: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """Values ``(n, (2r+1)²)`` of ``img (H,W)`` around the rounded pixels ``uv (n,2)``, and
    their pixel coordinates ``(n, (2r+1)², 2)`` (clamped to the image)."""
    H, W = img.shape
    off = np.arange(-r, r + 1)
    du, dv = np.meshgrid(off, off)
    u = np.clip(np.rint(uv[:, 0]).astype(int)[:, None] + du.ravel()[None], 0, W - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int)[:, None] + dv.ravel()[None], 0, H - 1)
    return img[v, u], np.stack([u, v], axis=-1).astype(float)


def plane_normals(
    depth: np.ndarray, depth_sd: np.ndarray, K: np.ndarray, uv: np.ndarray, z: np.ndarray,
    gate: np.ndarray, r: int, iterations: int = 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Surface normals at pixels ``uv (n,2)`` from a plane fit of the local inverse depth.

    A plane ``n·X = h`` seen by camera ``K`` has inverse depth affine in the pixel coordinates,
    ``1/z = w·(u, v, 1)`` with ``w = K⁻ᵀ n / h``; so the fit is linear and exact for a plane,
    and ``n ∝ Kᵀ w`` (skew included). Inverse depth is (up to ``f B``) disparity, in which
    stereo errors are homogeneous; for RGB-D it is as good as a fit in depth. Weighted least
    squares over the ``(2r+1)²`` window (weights ``1/sd(1/z)² = z⁴/sd_z²``; pixels farther
    than ``gate (n,)`` from the keypoint depth ``z (n,)`` are left out), then ``iterations``
    Huber re-weightings (threshold 2.5 robust sd), which stops a few outlying pixels (a
    speckle, a neighbouring surface) from tilting the plane.

    Returns ``normal (n,3)`` (unit, sign not fixed), the tilt sd (rad) propagated from the
    fit covariance (scaled by the robust residual level when that exceeds the claimed depth
    noise; NaN where the fit is degenerate) and the fraction of window pixels used.
    """
    zp, pix = pixel_windows(depth, uv, r)
    sdp, _ = pixel_windows(depth_sd, uv, r)
    ok = np.isfinite(zp) & np.isfinite(sdp) & (sdp > 0) & (np.abs(zp - z[:, None]) < gate[:, None])
    zs = np.where(ok, zp, 1.0)
    y = np.where(ok, 1.0 / zs, 0.0)  # inverse depth (1/m)
    sy = np.where(ok, sdp, 1.0) / zs**2  # its sd
    A = np.stack([pix[..., 0] - uv[:, None, 0], pix[..., 1] - uv[:, None, 1],
                  np.ones(zp.shape)], axis=-1)  # fmt: skip
    theta, cov = _robust_plane_fit(A, y, sy, ok, iterations)
    return (*_plane_normal_from_fit(K, uv, theta, cov), ok.mean(axis=1))


def _robust_plane_fit(
    A: np.ndarray, y: np.ndarray, sy: np.ndarray, ok: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares ``A (n,p,3) θ ≈ y (n,p)`` (sd ``sy``, rows ``ok``) with Huber
    re-weightings; ``θ (n,3)`` and its covariance ``(n,3,3)`` scaled by the residual level."""
    w0 = np.where(ok, 1.0 / sy**2, 0.0)
    w = w0
    eye = 1e-9 * np.eye(3)
    for it in range(iterations + 1):
        M = np.einsum("npi,np,npj->nij", A, w, A)
        scale = np.trace(M, axis1=1, axis2=2)[:, None, None] + 1e-300
        theta = np.linalg.solve(M + eye * scale, np.einsum("npi,np->ni", A, w * y)[..., None])
        zr = (y - np.einsum("npi,ni->np", A, theta[..., 0])) / sy  # normalized residuals
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            s = 1.4826 * np.nanmedian(np.where(ok, np.abs(zr), np.nan), axis=1)
        s = np.maximum(np.nan_to_num(s, nan=1.0), 1.0)  # residual level, >= the claimed noise
        if it < iterations:
            c = 2.5 * s[:, None]
            w = w0 * np.minimum(1.0, c / np.maximum(np.abs(zr), 1e-12))
    with np.errstate(all="ignore"):
        cov = np.linalg.inv(M + eye * scale) * (s**2)[:, None, None]
    return theta[..., 0], cov


def _plane_normal_from_fit(
    K: np.ndarray, uv: np.ndarray, theta: np.ndarray, cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Unit normal ``(n,3)`` and its tilt sd ``(n,)`` (rad) of the fitted inverse-depth planes
    ``1/z = a (u − u0) + b (v − v0) + c`` (``θ = (a, b, c)`` about each keypoint ``uv``)."""
    # back to absolute pixels: 1/z = a u + b v + (c - a u0 - b v0); g = Kᵀ w ∝ n
    T = np.broadcast_to(np.eye(3), (len(uv), 3, 3)).copy()
    T[:, 2, 0], T[:, 2, 1] = -uv[:, 0], -uv[:, 1]
    J = np.einsum("ji,njk->nik", K, T)  # dg/dtheta = Kᵀ T
    g = np.einsum("nij,nj->ni", J, theta)
    gn = np.linalg.norm(g, axis=1)
    with np.errstate(all="ignore"):
        normal = g / gn[:, None]
        Jn = (np.eye(3)[None] - normal[:, :, None] * normal[:, None, :]) @ J / gn[:, None, None]
        Cn = Jn @ cov @ np.transpose(Jn, (0, 2, 1))
        sd = np.arctan(np.sqrt(np.maximum(np.trace(Cn, axis1=1, axis2=2) / 2.0, 0.0)))
    bad = ~(np.isfinite(normal).all(axis=1) & np.isfinite(sd))
    normal[bad] = 0.0
    sd[bad] = np.nan
    return normal, sd


def keypoint_depths(
    depth: np.ndarray, depth_sd: np.ndarray, uv: np.ndarray, window_px: int,
    max_spread_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Depth ``z (n,)`` (median of the ``(2r+1)²`` window, ``r = window_px``) and its sd
    ``(n,)`` (the centre pixel's; 2 mm where unknown) at pixels ``uv (n,2)``, and ``keep (n,)``:
    a finite depth, at least half the window valid, and a robust spread (20-80 % range) within
    ``max(max_spread_m, 4 sd)`` (a window across a depth edge is not one surface)."""
    z_patch, _ = pixel_windows(depth, uv, window_px)
    sd_patch, _ = pixel_windows(depth_sd, uv, 0)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows: no depth there
        z = np.nanmedian(z_patch, axis=1)
        spread = np.nanpercentile(z_patch, 80, axis=1) - np.nanpercentile(z_patch, 20, axis=1)
    sd_z = np.where(np.isfinite(sd_patch[:, 0]), sd_patch[:, 0], 0.002)
    valid_frac = np.mean(np.isfinite(z_patch), axis=1)
    max_spread = np.maximum(max_spread_m, 4.0 * sd_z)
    keep = np.isfinite(z) & (valid_frac >= 0.5) & (spread <= max_spread)
    return z, sd_z, keep


def point_covariances(
    K: np.ndarray, P: np.ndarray, sd_z: np.ndarray, pixel_sd_px: float
) -> np.ndarray:
    """``Σ_P (n,3,3)`` of back-projected points ``P (n,3)``: the depth sd ``sd_z (n,)`` along
    ``∂P/∂z`` (the z = 1 ray) plus ``pixel_sd_px`` across it (``∂P/∂(u, v) = z K⁻¹[:, :2]``)."""
    ray = P / P[:, 2:3]  # dP/dz
    J = back_project_jacobian(K, P[:, 2])
    return sd_z[:, None, None] ** 2 * ray[:, :, None] * ray[:, None, :] + pixel_sd_px**2 * (
        np.einsum("nik,njk->nij", J, J)
    )


def keypoint_normals(
    depth: np.ndarray, depth_sd: np.ndarray, K: np.ndarray, uv: np.ndarray, P: np.ndarray,
    gate: np.ndarray, *, window_px: int, iterations: int, sd_margin: float,
    max_tilt_deg: float, sd_min_deg: float, cone_prior_deg: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Normals ``(n,3)`` towards the camera, their tilt sd ``(n,)`` (rad) and ``fitted (n,)``.

    The plane fit (:func:`plane_normals`, ``window_px``, ``iterations``; its sd times
    ``sd_margin``, floored at ``sd_min_deg``) where at least half the window is used and the
    normal is tilted less than ``max_tilt_deg`` from the viewing direction; elsewhere the
    visibility-cone prior: the viewing direction with sd ``cone_prior_deg``.
    """
    normal, fit_sd, frac = plane_normals(
        depth, depth_sd, K, uv, P[:, 2], gate, window_px, iterations
    )
    normal = np.where((np.sum(normal * P, axis=1) > 0)[:, None], -normal, normal)  # face camera
    fit_sd = sd_margin * fit_sd
    view = -P / np.linalg.norm(P, axis=1, keepdims=True)
    tilt = np.arccos(np.clip(np.sum(normal * view, axis=1), -1, 1))
    fitted = (frac >= 0.5) & np.isfinite(fit_sd) & (tilt < np.deg2rad(max_tilt_deg))
    normal = np.where(fitted[:, None], normal, view)
    normal_sd = np.where(
        fitted, np.maximum(fit_sd, np.deg2rad(sd_min_deg)), np.deg2rad(cone_prior_deg)
    )
    return normal, normal_sd, fitted


def tangent_directions(
    K: np.ndarray, uv: np.ndarray, angle: np.ndarray, P: np.ndarray, normal: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Direction ``(n,3)`` of the image angle ``angle (n,)`` on the plane through ``P (n,3)``
    with ``normal (n,3)``: the pixel 5 px along the angle cast onto that plane, minus ``P``,
    projected onto the plane (not normalized); and ``good (n,)``: finite, non-zero, in front."""
    uv2 = uv + 5.0 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    ray2 = pixel_rays(K, uv2)
    s = np.sum(P * normal, axis=1) / np.sum(ray2 * normal, axis=1)
    dir_cam = ray2 * s[:, None] - P
    dir_cam -= np.sum(dir_cam * normal, axis=1, keepdims=True) * normal
    good = np.isfinite(dir_cam).all(axis=1) & (np.linalg.norm(dir_cam, axis=1) > 1e-9) & (s > 0)
    return dir_cam, good


def measure_keypoints(
    depth: np.ndarray, depth_sd: np.ndarray, K: np.ndarray, uv: np.ndarray, angle: np.ndarray,
    *, depth_window_px: int, max_depth_spread_m: float, pixel_sd_px: float,
    normal_window_px: int, normal_fit_iterations: int, normal_sd_margin: float,
    normal_max_tilt_deg: float, normal_sd_min_deg: float, cone_prior_deg: float,
) -> tuple[dict, np.ndarray]:  # fmt: skip
    """3-D points, covariances, normals and directions of keypoints (module docstring).

    Parameters
    ----------
    depth, depth_sd : (H,W)
        Depth (m, NaN where missing) and its sd (m).
    K : (3,3)
        Intrinsics.
    uv : (n,2), angle : (n,)
        Keypoint pixels (px) and image angles (rad).
    depth_window_px, max_depth_spread_m
        :func:`keypoint_depths`. ``pixel_sd_px``: :func:`point_covariances`.
    normal_window_px, normal_fit_iterations, normal_sd_margin, normal_max_tilt_deg,
    normal_sd_min_deg, cone_prior_deg
        :func:`keypoint_normals`.

    Returns
    -------
    dict, keep
        Arrays of the kept keypoints: ``uv (m,2)``, ``P (m,3)``, ``cov_P (m,3,3)``,
        ``normal (m,3)``, ``normal_sd (m,)`` (rad), ``dir (m,3)``, ``fitted (m,)``; and
        ``keep (n,)`` bool, which input keypoints they are.
    """
    z, sd_z, keep = keypoint_depths(depth, depth_sd, uv, depth_window_px, max_depth_spread_m)
    uv, angle, z, sd_z = uv[keep], angle[keep], z[keep], sd_z[keep]
    P = pixel_rays(K, uv) * z[:, None]  # back-projected (z times the z = 1 ray)
    cov_P = point_covariances(K, P, sd_z, pixel_sd_px)
    gate = 3 * np.maximum(max_depth_spread_m, 4 * sd_z)  # plane-fit pixels: near the keypoint
    normal, normal_sd, fitted = keypoint_normals(
        depth, depth_sd, K, uv, P, gate, window_px=normal_window_px,
        iterations=normal_fit_iterations, sd_margin=normal_sd_margin,
        max_tilt_deg=normal_max_tilt_deg, sd_min_deg=normal_sd_min_deg,
        cone_prior_deg=cone_prior_deg,
    )  # fmt: skip
    dir_cam, good = tangent_directions(K, uv, angle, P, normal)
    idx = np.nonzero(keep)[0][good]
    keep = np.zeros(len(keep), bool)
    keep[idx] = True
    return {
        "uv": uv[good], "P": P[good], "cov_P": cov_P[good], "normal": normal[good],
        "normal_sd": normal_sd[good], "dir": dir_cam[good], "fitted": fitted[good],
    }, keep  # fmt: skip
