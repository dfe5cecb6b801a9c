"""Straight edges in an RGB-D frame: 2-D line segments (OpenCV LSD) lifted to 3-D with the depth.

1. :func:`detect_segments`: line segments of the grey image (``cv2.createLineSegmentDetector``,
   the LSD of von Gioi et al.), kept from ``min_length_px``.
2. :func:`lift_segments`: for every segment, the depth in two strips beside it (offsets
   ``offset_px`` along the segment's normal on the left and on the right, skipping the pixels
   right at the edge whose depth mixes both sides), back-projected to 3-D points, and a plane
   fitted to each strip (PCA, one pass of outlier removal). A side *supports* the edge when its
   plane fits (enough points, small residual, not seen edge-on). The 3-D segment lies where the
   viewing rays of the 2-D end points meet the supporting plane:

   * both sides support it at the same depth and their normals differ by at least
     ``min_crease_deg``: a **crease** (both faces seen); end points averaged over the two planes,
     reference direction the bisector of the two normals;
   * the sides lie at different depths (or only one side has depth): a **silhouette** of the
     nearer side; end points and reference direction (its normal) from that side;
   * both sides at the same depth with (nearly) the same normal: a line printed on a flat
     surface, not a 3-D edge: dropped. Segments without a supporting side are dropped too.

   Covariances: the depth sd at the edge along the viewing ray plus ``pixel_sd_px`` across it
   for the midpoint; the direction's tilt sd from the end points' noise over the length; the
   sd of the rotation about the edge axis from the plane fit (with a floor).

Normals point towards the camera. Pixel coordinates: x right, y down, pixel centres at integers;
camera frame OpenCV (z forward).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import back_project_jacobian, pixel_rays

__all__ = ["Segments2D", "Segments3D", "detect_segments", "lift_segments"]


@dataclass
class Segments2D:
    """Image line segments: end points ``uv0``, ``uv1`` ``(n,2)`` px, LSD ``width`` ``(n,)``."""

    uv0: np.ndarray
    uv1: np.ndarray
    width: np.ndarray

    def __len__(self) -> int:
        return len(self.uv0)

    @property
    def length_px(self) -> np.ndarray:
        return np.linalg.norm(self.uv1 - self.uv0, axis=1)


@dataclass
class Segments3D:
    """3-D segments lifted from image segments (camera frame, metres).

    Attributes
    ----------
    index : (n,) int
        Row of the :class:`Segments2D` each came from.
    uv0, uv1 : (n,2)
        Image end points (px).
    P0, P1 : (n,3)
        3-D end points.
    cov_mid : (n,3,3)
        Covariance of the midpoint ``(P0 + P1)/2`` (m²).
    dir_sd : (n,)
        Tilt sd of the direction ``P1 − P0`` (rad).
    ref : (n,3)
        Reference direction ⟂ the segment: normal bisector (crease) or the visible face's normal
        (silhouette), towards the camera.
    axis_sd : (n,)
        Sd of the rotation about the segment axis (rad).
    n_faces : (n,) int
        2 crease, 1 silhouette.
    side : (n,3)
        Unit vector ⟂ the segment, in the visible face, pointing from the edge into it
        (silhouettes; zeros for creases).
    """

    index: np.ndarray
    uv0: np.ndarray
    uv1: np.ndarray
    P0: np.ndarray
    P1: np.ndarray
    cov_mid: np.ndarray
    dir_sd: np.ndarray
    ref: np.ndarray
    axis_sd: np.ndarray
    n_faces: np.ndarray
    side: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    @property
    def mid(self) -> np.ndarray:
        return 0.5 * (self.P0 + self.P1)

    @property
    def length(self) -> np.ndarray:
        return np.linalg.norm(self.P1 - self.P0, axis=1)

    @property
    def direction(self) -> np.ndarray:
        d = self.P1 - self.P0
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)

    def subset(self, idx: np.ndarray) -> Segments3D:
        return Segments3D(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def detect_segments(rgb: np.ndarray, min_length_px: float = 20.0) -> Segments2D:
    """LSD line segments of an RGB (or grey) ``uint8`` image, at least ``min_length_px`` long."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    lines, width, _, _ = lsd.detect(gray)
    if lines is None or not len(lines):
        z = np.zeros((0, 2))
        return Segments2D(z, z, np.zeros(0))
    lines = lines.reshape(-1, 4).astype(float)
    width = np.asarray(width, float).reshape(-1)
    s = Segments2D(lines[:, :2], lines[:, 2:], width)
    keep = s.length_px >= min_length_px
    return Segments2D(s.uv0[keep], s.uv1[keep], s.width[keep])


def _plane_fit(pts: np.ndarray, ok: np.ndarray) -> tuple:
    """Weighted PCA planes of ``pts (n,m,3)`` over ``ok (n,m)``: centroid, normal, rms, count."""
    w = ok[..., None].astype(float)
    cnt = ok.sum(axis=1)
    p0 = np.where(ok[..., None], pts, 0.0)
    c = (p0 * w).sum(axis=1) / np.maximum(cnt, 1)[:, None]
    d = (p0 - c[:, None]) * w
    C = np.einsum("nmi,nmj->nij", d, d) / np.maximum(cnt, 1)[:, None, None]
    lam, U = np.linalg.eigh(C + 1e-18 * np.eye(3))
    n = U[:, :, 0]
    n = np.where((np.sum(n * c, axis=1) > 0)[:, None], -n, n)  # towards the camera
    extent = np.sqrt(np.maximum(lam[:, 1], 1e-18))
    return c, n, np.sqrt(np.maximum(lam[:, 0], 0.0)), cnt, extent


def _sample(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest-pixel values of ``img`` at ``uv (..., 2)`` (NaN outside)."""
    H, W = img.shape
    u = np.rint(uv[..., 0]).astype(int)
    v = np.rint(uv[..., 1]).astype(int)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    out = np.full(u.shape, np.nan)
    out[inside] = img[v[inside], u[inside]]
    return out


def lift_segments(
    seg: Segments2D,
    depth: np.ndarray,
    depth_sd: np.ndarray,
    K: np.ndarray,
    *,
    offset_px: tuple[int, int] = (3, 8),
    n_along: int = 16,
    min_support: float = 0.5,
    max_plane_rms_m: float = 0.003,
    max_tilt_deg: float = 80.0,
    min_crease_deg: float = 20.0,
    depth_jump_m: float = 0.01,
    pixel_sd_px: float = 1.0,
    axis_sd_min_deg: float = 8.0,
    dir_sd_min_deg: float = 1.5,
) -> Segments3D:
    """Lift image segments to 3-D segments (module docstring).

    Parameters
    ----------
    seg
        Image segments.
    depth, depth_sd : (H,W)
        Depth (m, NaN missing) and its sd (m).
    K : (3,3)
        Intrinsics.
    offset_px
        First and last strip offset from the segment (px), on each side.
    n_along
        Samples along the segment (between 5 % and 95 % of its length).
    min_support
        Fraction of a strip's samples that must be valid plane inliers.
    max_plane_rms_m
        Largest plane-fit residual (m), beyond ``2 σ_z``.
    max_tilt_deg
        Planes seen more edge-on than this (normal vs viewing ray) do not support an edge.
    min_crease_deg
        Smallest angle between the two sides' normals for a crease.
    depth_jump_m
        Depth difference at the edge (beyond ``4 σ_z``) above which the sides are two surfaces.
    pixel_sd_px
        Localization sd of the segment across it (px).
    axis_sd_min_deg, dir_sd_min_deg
        Floors of the rotation-about-axis sd and of the direction tilt sd.
    """
    n = len(seg)
    if n == 0:
        z3, z = np.zeros((0, 3)), np.zeros(0)
        return Segments3D(np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2)), z3, z3,
                          np.zeros((0, 3, 3)), z, z3, z, np.zeros(0, int), z3)  # fmt: skip
    d2 = seg.uv1 - seg.uv0
    t2 = d2 / np.maximum(np.linalg.norm(d2, axis=1), 1e-9)[:, None]
    n2 = np.stack([-t2[:, 1], t2[:, 0]], axis=1)  # image normal, "left" side = +n2
    along = seg.uv0[:, None, :] + np.linspace(0.05, 0.95, n_along)[None, :, None] * d2[:, None, :]
    offs = np.arange(offset_px[0], offset_px[1] + 1, dtype=float)
    A, B = (_fit_side(seg, along, sign * offs[None, None, :, None] * n2[:, None, None, :],
                      depth, depth_sd, K, min_support, max_plane_rms_m, max_tilt_deg)
            for sign in (1.0, -1.0))  # fmt: skip
    crease, sil_A, sil_B, sdz = _classify(A, B, min_crease_deg, depth_jump_m)
    idx = np.nonzero(crease | sil_A | sil_B)[0]
    cr, sa = crease[idx], sil_A[idx]
    P0, P1, ref, fit, side = _edge_geometry(seg, idx, cr, sa, A, B, n2, K, offset_px[1])
    axis_sd = np.maximum(2.0 * fit, np.deg2rad(axis_sd_min_deg))
    cov_mid, dir_sd = _midpoint_covariances(P0, P1, sdz[idx], K, pixel_sd_px, dir_sd_min_deg)
    return Segments3D(idx, seg.uv0[idx], seg.uv1[idx], P0, P1, cov_mid, dir_sd, ref, axis_sd,
                      np.where(cr, 2, 1), side)  # fmt: skip


@dataclass
class _Side:
    """The plane fit of the strip on one side of every segment (:func:`_fit_side`).

    ``E (n,2,3)`` the end points' viewing rays meeting the plane, ``normal (n,3)`` (towards the
    camera), ``support (n,)`` bool, ``sdz (n,)`` the strip's median depth sd (m), ``fit_sd (n,)``
    the normal's tilt sd from the fit (rad), ``zmed (n,)`` the strip's median depth (m, NaN
    without depth).
    """

    E: np.ndarray
    normal: np.ndarray
    support: np.ndarray
    sdz: np.ndarray
    fit_sd: np.ndarray
    zmed: np.ndarray


def _fit_side(
    seg: Segments2D, along: np.ndarray, offset: np.ndarray, depth: np.ndarray,
    depth_sd: np.ndarray, K: np.ndarray, min_support: float, max_plane_rms_m: float,
    max_tilt_deg: float,
) -> _Side:  # fmt: skip
    """Plane of the strip at ``along (n,S,2) + offset (n,1,O,2)`` pixels beside each segment.

    PCA plane of the back-projected strip, one pass of outlier removal (3 robust sd, at least
    3 depth sd), then the support test and the end points on the plane (module docstring).
    """
    n = len(seg)
    uv = (along[:, :, None, :] + offset).reshape(n, -1, 2)
    z = _sample(depth, uv)
    pts = pixel_rays(K, uv) * z[..., None]
    ok = np.isfinite(z)
    c, nrm, rms, cnt, ext = _plane_fit(pts, ok)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # strips without depth: NaN
        r = np.abs(np.einsum("nmi,ni->nm", pts - c[:, None], nrm))
        sdz = np.nanmedian(np.where(ok, _sample(depth_sd, uv), np.nan), axis=1)
        med = np.nanmedian(np.where(ok, r, np.nan), axis=1)
    sdz = np.where(np.isfinite(sdz), sdz, 0.002)
    thr = np.maximum(3 * 1.4826 * np.nan_to_num(med, nan=0.0), 3 * sdz)
    ok2 = ok & (np.nan_to_num(r, nan=np.inf) < thr[:, None])
    c, nrm, rms, cnt, ext = _plane_fit(pts, ok2)
    ray_mid = pixel_rays(K, 0.5 * (seg.uv0 + seg.uv1))
    ray_mid /= np.linalg.norm(ray_mid, axis=1, keepdims=True)
    tilt = np.degrees(np.arccos(np.clip(-np.sum(nrm * ray_mid, axis=1), -1, 1)))
    support = (cnt >= min_support * pts.shape[1]) & (rms <= np.maximum(max_plane_rms_m, 2 * sdz))
    support &= tilt < max_tilt_deg
    # end points: viewing rays meet the plane
    rays = pixel_rays(K, np.stack([seg.uv0, seg.uv1], axis=1))  # (n,2,3)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.sum(nrm * c, axis=1)[:, None] / np.einsum("nki,ni->nk", rays, nrm)
    E = rays * lam[..., None]
    support &= np.all(np.isfinite(E), axis=(1, 2)) & np.all(lam > 0, axis=1)
    fit_sd = np.arctan2(np.maximum(rms, sdz), ext * np.sqrt(np.maximum(cnt, 1)))
    # median depth of the strip (a side without a plane can still be far behind)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        zmed = np.nanmedian(np.where(ok, z, np.nan), axis=1)
    return _Side(E, nrm, support, sdz, fit_sd, zmed)


def _classify(
    A: _Side, B: _Side, min_crease_deg: float, depth_jump_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``crease, sil_A, sil_B (n,)`` bool (module docstring; at most one true per segment,
    none for a printed line or a segment without support) and the edge's depth sd ``(n,)``."""
    zA = np.where(A.support, 0.5 * (A.E[:, 0, 2] + A.E[:, 1, 2]), A.zmed)
    zB = np.where(B.support, 0.5 * (B.E[:, 0, 2] + B.E[:, 1, 2]), B.zmed)
    sdz = np.maximum(A.sdz, B.sdz)
    jump_tol = np.maximum(depth_jump_m, 4 * sdz)
    same_depth = A.support & B.support & (np.abs(zA - zB) < jump_tol)
    ang = np.degrees(np.arccos(np.clip(np.sum(A.normal * B.normal, axis=1), -1, 1)))
    crease = same_depth & (ang >= min_crease_deg)
    # silhouette of side X: X supports it and the other side is farther (or has no depth)
    far_B = ~np.isfinite(zB) | (zB > zA + jump_tol)
    far_A = ~np.isfinite(zA) | (zA > zB + jump_tol)
    sil_A = A.support & far_B & ~same_depth
    sil_B = B.support & far_A & ~same_depth & ~sil_A
    return crease, sil_A, sil_B, sdz


def _edge_geometry(
    seg: Segments2D, idx: np.ndarray, cr: np.ndarray, sa: np.ndarray, A: _Side, B: _Side,
    n2: np.ndarray, K: np.ndarray, strip_px: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """End points, reference direction, fit sd and side vector of the kept segments ``idx``.

    ``cr``, ``sa`` ``(k,)``: crease, silhouette of side A (else of side B). Creases average the
    two sides' end points and use the normals' bisector; silhouettes take the visible side's.
    Returns ``P0, P1 (k,3)``, ``ref (k,3)`` (unit, ⟂ the segment), ``fit (k,)`` the normal fit
    sd (rad) and ``side (k,3)`` (module docstring of :class:`Segments3D`).
    """
    E = np.where(cr[:, None, None], 0.5 * (A.E[idx] + B.E[idx]),
                 np.where(sa[:, None, None], A.E[idx], B.E[idx]))  # fmt: skip
    P0, P1 = E[:, 0], E[:, 1]
    D = P1 - P0
    D = D / np.maximum(np.linalg.norm(D, axis=1), 1e-9)[:, None]
    bis = A.normal[idx] + B.normal[idx]
    ref = np.where(cr[:, None], bis, np.where(sa[:, None], A.normal[idx], B.normal[idx]))
    ref = ref - np.sum(ref * D, axis=1, keepdims=True) * D
    ref /= np.maximum(np.linalg.norm(ref, axis=1, keepdims=True), 1e-12)
    fit = np.where(cr, np.maximum(A.fit_sd[idx], B.fit_sd[idx]),
                   np.where(sa, A.fit_sd[idx], B.fit_sd[idx]))  # fmt: skip
    # side: in the visible face, ⟂ D, pointing from the edge into the face (towards that strip)
    side = np.cross(ref, D)
    strip = np.where(sa[:, None], A.E[idx].mean(axis=1), B.E[idx].mean(axis=1))
    sgn_img = np.where(sa, 1.0, -1.0)
    # the visible strip lies at +n2 (A) or −n2 (B) in the image: a 3-D point a little into it
    uvm = 0.5 * (seg.uv0[idx] + seg.uv1[idx]) + (sgn_img * strip_px)[:, None] * n2[idx]
    ray_m = pixel_rays(K, uvm)
    lam = np.sum(ref * strip, axis=1) / np.sum(ray_m * ref, axis=1)
    into = ray_m * lam[:, None] - 0.5 * (P0 + P1)
    side = np.where((np.sum(side * into, axis=1) < 0)[:, None], -side, side)
    side = np.where(cr[:, None], 0.0, side)
    return P0, P1, ref, fit, side


def _midpoint_covariances(
    P0: np.ndarray, P1: np.ndarray, sd: np.ndarray, K: np.ndarray, pixel_sd_px: float,
    dir_sd_min_deg: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Covariance ``(k,3,3)`` of the midpoints and tilt sd ``(k,)`` (rad) of the directions.

    Midpoint: depth sd ``sd (k,)`` along the viewing ray (``∂p/∂z``) plus ``pixel_sd_px``
    across it (the pixel Jacobian of :func:`~mpgpose.geometry.camera.back_project`). Direction:
    the end points' depth noise over the length, floored at ``dir_sd_min_deg``.
    """
    mid = 0.5 * (P0 + P1)
    zm = mid[:, 2]
    ray = mid / zm[:, None]
    J = back_project_jacobian(K, zm)  # (k,3,2)
    cov_mid = sd[:, None, None] ** 2 * ray[:, :, None] * ray[:, None, :] + pixel_sd_px**2 * (
        np.einsum("nik,njk->nij", J, J)
    )
    Lm = np.maximum(np.linalg.norm(P1 - P0, axis=1), 1e-9)
    dir_sd = np.maximum(np.arctan2(np.sqrt(2.0) * sd * np.linalg.norm(ray, axis=1), Lm),
                        np.deg2rad(dir_sd_min_deg))  # fmt: skip
    return cov_mid, dir_sd
