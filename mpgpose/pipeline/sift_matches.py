"""SIFT keypoints of a frame matched to a model and measured in 3-D (camera frame).

Shared by the SIFT source (:mod:`mpgpose.pipeline.sift_source`: feature poses with normals and
directions) and the point-only source (:mod:`mpgpose.pipeline.point_source`: bare points):
detection once per frame (:func:`detect_keypoints`), matching to the taught descriptors in an
object's region, measurement from the depth (:func:`measure_keypoints`: point, covariance,
plane-fit normal, direction of the keypoint angle) and the cap ``max_features``
(:func:`matched_keypoints`).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..objects.model import model_cached
from ..perception.matching import match_sift, sift_index
from ..perception.sift import detect_sift
from .config import EstimateConfig
from .source_common import in_region
from .types import Frame


@dataclass
class FrameKeypoints:
    """SIFT keypoints of one frame: ``xy (n,2)`` px, ``angle (n,)`` rad, ``desc (n,128)``, and
    the ``seconds`` their detection took (shared by all objects of the frame)."""

    xy: np.ndarray
    angle: np.ndarray
    desc: np.ndarray
    seconds: float


def detect_keypoints(frame: Frame, cfg: EstimateConfig) -> FrameKeypoints:
    """Detect the frame's SIFT keypoints (once per frame; every object uses them)."""
    t0 = time.perf_counter()
    kp, desc = detect_sift(frame.rgb, contrast_threshold=cfg.sift_contrast_threshold)
    return FrameKeypoints(kp.xy, np.deg2rad(kp.angle_deg), desc, time.perf_counter() - t0)


def back_project(K: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Camera-frame points ``(n,3)`` of pixels ``uv (n,2)`` at depths ``z (n,)``."""
    x = (uv[:, 0] - K[0, 2]) / K[0, 0]
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([x * z, y * z, z], axis=1)


def _patches(img: np.ndarray, uv: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """Values ``(n, (2r+1)²)`` of ``img`` around rounded pixels and their pixel coords."""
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
    and ``n ∝ Kᵀ w``. Inverse depth is (up to ``f B``) disparity, in which stereo errors are
    homogeneous; for RGB-D it is as good as a fit in depth. Weighted least squares over the
    ``(2r+1)²`` window (weights ``1/sd(1/z)² = z⁴/sd_z²``; pixels farther than ``gate (n,)``
    from the keypoint depth ``z (n,)`` are left out), then ``iterations`` Huber re-weightings
    (threshold 2.5 robust sd), which stops a few outlying pixels (a speckle, a neighbouring
    surface) from tilting the plane.

    Returns ``normal (n,3)`` (unit, sign not fixed), the tilt sd (rad) propagated from the
    fit covariance (scaled by the robust residual level when that exceeds the claimed depth
    noise; NaN where the fit is degenerate) and the fraction of window pixels used.
    """
    zp, pix = _patches(depth, uv, r)
    sdp, _ = _patches(depth_sd, uv, r)
    ok = np.isfinite(zp) & np.isfinite(sdp) & (sdp > 0) & (np.abs(zp - z[:, None]) < gate[:, None])
    zs = np.where(ok, zp, 1.0)
    y = np.where(ok, 1.0 / zs, 0.0)  # inverse depth (1/m)
    sy = np.where(ok, sdp, 1.0) / zs**2  # its sd
    A = np.stack([pix[..., 0] - uv[:, None, 0], pix[..., 1] - uv[:, None, 1],
                  np.ones(zp.shape)], axis=-1)  # fmt: skip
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
    theta = theta[..., 0]
    with np.errstate(all="ignore"):
        cov = np.linalg.inv(M + eye * scale) * (s**2)[:, None, None]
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
    return normal, sd, ok.mean(axis=1)


def measure_keypoints(frame: Frame, uv: np.ndarray, angle: np.ndarray, cfg: EstimateConfig):
    """3-D points, covariances, normals and directions of keypoints (camera frame).

    Returns a dict of arrays for the kept keypoints and ``keep`` (bool mask over the input).
    """
    K = frame.K
    z_patch, _ = _patches(frame.depth, uv, cfg.depth_window_px)
    sd_patch, _ = _patches(frame.depth_sd, uv, 0)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows: no depth there
        z = np.nanmedian(z_patch, axis=1)
        # robust spread (20-80 % range): a window across a depth edge is not one surface
        spread = np.nanpercentile(z_patch, 80, axis=1) - np.nanpercentile(z_patch, 20, axis=1)
    sd_z = np.where(np.isfinite(sd_patch[:, 0]), sd_patch[:, 0], 0.002)
    valid_frac = np.mean(np.isfinite(z_patch), axis=1)
    max_spread = np.maximum(cfg.max_depth_spread_m, 4.0 * sd_z)
    keep = np.isfinite(z) & (valid_frac >= 0.5) & (spread <= max_spread)
    uv, angle, z, sd_z = uv[keep], angle[keep], z[keep], sd_z[keep]
    P = back_project(K, uv, z)
    ray = P / z[:, None]  # dP/dz
    # Σ_P: depth noise along dP/dz plus pixel noise across (dP/du = z K⁻¹ e_u).
    du = np.array([z / K[0, 0], np.zeros_like(z), np.zeros_like(z)]).T
    dv = np.array([np.zeros_like(z), z / K[1, 1], np.zeros_like(z)]).T
    ps2 = cfg.pixel_sd_px**2
    cov_P = sd_z[:, None, None] ** 2 * ray[:, :, None] * ray[:, None, :] + ps2 * (
        du[:, :, None] * du[:, None, :] + dv[:, :, None] * dv[:, None, :]
    )
    # Normal: plane fit of the local inverse depth (:func:`plane_normals`); fall back on the
    # visibility-cone prior where no plane fits.
    gate = 3 * np.maximum(cfg.max_depth_spread_m, 4 * sd_z)
    normal, fit_sd, frac = plane_normals(
        frame.depth, frame.depth_sd, K, uv, z, gate, cfg.normal_window_px,
        cfg.normal_fit_iterations,
    )  # fmt: skip
    normal = np.where((np.sum(normal * P, axis=1) > 0)[:, None], -normal, normal)  # face camera
    fit_sd = cfg.normal_sd_margin * fit_sd
    view = -P / np.linalg.norm(P, axis=1, keepdims=True)
    tilt = np.arccos(np.clip(np.sum(normal * view, axis=1), -1, 1))
    fitted = (frac >= 0.5) & np.isfinite(fit_sd) & (tilt < np.deg2rad(cfg.normal_max_tilt_deg))
    normal = np.where(fitted[:, None], normal, view)
    normal_sd = np.where(
        fitted,
        np.maximum(fit_sd, np.deg2rad(cfg.normal_sd_min_deg)),
        np.deg2rad(cfg.cone_prior_deg),
    )
    # Direction of the keypoint angle on the tangent plane: a pixel along the angle, cast onto
    # the plane through P with that normal (the teaching used the same construction).
    uv2 = uv + 5.0 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    ray2 = back_project(K, uv2, np.ones(len(uv2)))
    s = np.sum(P * normal, axis=1) / np.sum(ray2 * normal, axis=1)
    dir_cam = ray2 * s[:, None] - P
    dir_cam -= np.sum(dir_cam * normal, axis=1, keepdims=True) * normal
    good = np.isfinite(dir_cam).all(axis=1) & (np.linalg.norm(dir_cam, axis=1) > 1e-9) & (s > 0)
    idx = np.nonzero(keep)[0][good]
    keep = np.zeros(len(keep), bool)
    keep[idx] = True
    return {
        "uv": uv[good], "P": P[good], "cov_P": cov_P[good], "normal": normal[good],
        "normal_sd": normal_sd[good], "dir": dir_cam[good], "fitted": fitted[good],
    }, keep  # fmt: skip


def inject_wrong_matches(
    taught: np.ndarray, positions: np.ndarray, fraction: float, rng: np.random.Generator,
    min_distance: float = 0.02,
) -> np.ndarray:  # fmt: skip
    """Replace ``round(fraction n)`` of the matched taught indices by wrong ones.

    Each replaced match points to a random taught feature at least ``min_distance`` (m) from
    the original one (so it is surely wrong, not a near-duplicate); the ratio-test value is
    kept, so the wrong match is as "distinctive" as the one it replaces.
    """
    taught = taught.copy()
    n = len(taught)
    m = int(round(fraction * n))
    if m == 0 or len(positions) < 2:
        return taught
    which = rng.choice(n, size=m, replace=False)
    new = rng.integers(0, len(positions), size=(m, 16))  # candidates; the first far one is used
    far = np.linalg.norm(positions[new] - positions[taught[which]][:, None], axis=2) >= min_distance
    ok = far.any(axis=1)
    taught[which[ok]] = new[ok, np.argmax(far[ok], axis=1)]
    return taught


def taught_search(model, cfg: EstimateConfig):
    """What :func:`match_sift` searches: the taught descriptors (``match_method: exact``) or
    a FLANN index over them (``flann``), built once per model and cached on it."""
    if cfg.match_method != "flann":
        return model.features.descriptors
    return model_cached(model, "_sift_index", (cfg.flann_trees, cfg.flann_checks),
                        lambda: sift_index(model.features.descriptors, cfg.flann_trees,
                                           cfg.flann_checks))  # fmt: skip


def matched_keypoints(
    frame: Frame, model, cfg: EstimateConfig, kps: FrameKeypoints, region: np.ndarray | None
) -> tuple[dict, np.ndarray, np.ndarray] | None:
    """The measured SIFT matches of ``model`` in ``region``, most distinctive first.

    Matching (ratio test), measurement (:func:`measure_keypoints`), the optional injection of
    wrong matches (``outlier_fraction``) and the cap ``max_features``. Returns
    ``(measurements, taught index (n,), ratio (n,))`` or None when nothing matched.
    """
    sel = in_region(kps.xy, region)
    feats = model.features
    if not len(sel) or not len(feats):
        return None
    mt = match_sift(kps.desc[sel], taught_search(model, cfg), feats.positions,
                    ratio=cfg.match_ratio, taught_groups=feats.sym_group)  # fmt: skip
    q_idx = sel[mt.query]
    meas, keep = measure_keypoints(frame, kps.xy[q_idx], kps.angle[q_idx], cfg)
    taught = mt.train[keep]
    ratio = mt.ratio[keep]
    if cfg.outlier_fraction > 0:  # robustness experiments only (configs/estimate.yaml)
        rng = np.random.default_rng([frame.scene_id, frame.im_id, 7 + cfg.outlier_seed])
        taught = inject_wrong_matches(taught, feats.positions, cfg.outlier_fraction, rng)
    order = np.argsort(ratio, kind="stable")[: cfg.max_features]  # most distinctive first
    if not len(order):
        return None
    return {k: v[order] for k, v in meas.items()}, taught[order], ratio[order]
