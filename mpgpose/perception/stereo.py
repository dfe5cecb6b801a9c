"""Stereo depth with per-pixel uncertainty: rectification, semi-global matching, error model.

Pipeline (all lengths in metres, disparities in pixels of the rectified left image):

1. optional rectification of a raw pair with full calibration (:func:`rectify_pair`);
2. disparity ``d`` of the left image by OpenCV semi-global matching (``cv2.StereoSGBM``), with
   uniqueness and speckle filtering and sub-pixel (1/16 px) parabola interpolation;
3. an explicit left-right consistency check: SGBM is run a second time on the mirrored pair,
   which gives the disparity ``d_R`` of the right image; a left pixel ``x`` is kept when
   ``|d(x) - d_R(x - d(x))| <= lr_max_diff`` (``d_R`` interpolated linearly); then a
   Gauss-Newton sub-pixel refinement on the images (:func:`refine_disparity`), which removes
   SGBM's pull towards integer disparities ("pixel locking");
4. per-pixel disparity standard deviation ::

       sigma_d(x)^2 = sigma_d0^2 + (lr_gain * |d(x) - d_R(x - d(x))|)^2

   a floor ``sigma_d0`` (sub-pixel noise of the matcher) plus the left-right disagreement, which
   is large near occlusion edges, on slanted or weakly textured surfaces;
5. depth ``z = f B / (d + doffs)`` and first-order propagation ``sigma_z = z^2 sigma_d / (f B)``
   (``doffs`` = difference of the principal points ``cx_right - cx_left``; 0 after
   :func:`rectify_pair`).

Invalid pixels are NaN in every output. Rectified geometry: the right camera is the left one
translated by ``+B`` along the left camera's x axis with the same ``K`` (the BOP/mpgpose stereo
convention, see :mod:`mpgpose.io.bop`), so a point at left column ``x`` appears at right column
``x - d``.

Only the main OpenCV modules are used (no ``cv2.ximgproc``: the WLS filter is in contrib).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple

import cv2
import numpy as np

from ..errors import InputError
from .stereo_confidence import cost_peak_ratio, fill_holes, local_range

_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "sgbm3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


@dataclass
class StereoConfig:
    """Parameters of the stereo matcher and its error model (``configs/stereo.yaml``).

    Attributes
    ----------
    min_disparity
        Smallest disparity searched (px). Default 0.
    num_disparities
        Number of disparities searched, a positive multiple of 16 (px); the searched range is
        ``[min_disparity, min_disparity + num_disparities)``. The leftmost
        ``min_disparity + num_disparities`` columns get no disparity. Default 128.
    block_size
        Odd matching block side (px). Default 5.
    p1, p2
        SGM smoothness penalties for disparity changes of 1 px and of more than 1 px, per
        unit of ``channels * block_size**2`` (OpenCV's ``P1 = p1 * cn * block_size**2``).
        Defaults 8 and 32 (OpenCV's recommended values).
    disp12_max_diff
        OpenCV's internal (integer) left-right check in px; negative disables it. Default 1.
    uniqueness_ratio
        Percent by which the best cost must beat the second best. Default 10.
    speckle_window_size
        Connected regions of at most this many pixels with disparity varying by at most
        ``speckle_range`` px are removed as speckles (0 disables). Default 100.
    speckle_range
        Disparity variation (px) inside one connected component. Default 2.
    pre_filter_cap
        Clip of the x-derivative prefilter. Default 63.
    mode
        ``sgbm`` (5 directions), ``hh`` (8 directions, full), ``sgbm3way`` or ``hh4``.
        Default ``sgbm``.
    color
        Match on colour (3 channels) instead of grey. Default False.
    lr_check
        Run the explicit sub-pixel left-right check (SGBM a second time, mirrored). Default True.
    lr_max_diff
        Largest left-right disagreement (px) kept. Default 1.0.
    sigma_d
        Disparity standard-deviation floor ``sigma_d0`` (px). Default 0.25.
    lr_gain
        Weight of the left-right disagreement in ``sigma_d`` (dimensionless). Default 1.0.
    pad_border
        Pad the images by the search range before matching, so that the leftmost
        ``min_disparity + num_disparities`` columns (and, in the mirrored right-image pass, the
        rightmost ones) get disparities too; matches that leave the image are then removed by
        the left-right check (or remain when ``lr_check`` is off). Default True.
    refine_iterations
        Gauss-Newton steps of the sub-pixel refinement (:func:`refine_disparity`) after SGBM;
        0 keeps SGBM's parabola sub-pixel values. Default 2.
    refine_radius
        Half side of the refinement window (px): ``(2r+1)²``. Default 3.
    edge_gain
        Weight of the local disparity spread (``max - min`` over 5 x 5 valid pixels, px) in
        ``sigma_d``: gross errors cluster at depth edges. Default 0.1.
    ambiguity_gain, ambiguity_ratio
        Cost-curve confidence: with ``rho`` the peak ratio of a truncated-SAD cost curve
        (:func:`~mpgpose.perception.stereo_confidence.cost_peak_ratio`: best competing cost /
        cost at the chosen disparity), ``sigma_d`` gets ``ambiguity_gain * max(0,
        ambiguity_ratio - rho)`` px. ``ambiguity_gain = 0`` skips the cost curve (saves a pass
        over the search range). Defaults 1.0 and 1.5.
    fill_holes
        Fill the pixels left invalid (occlusions, failed left-right check, left border) along
        rows from the background side (:func:`~mpgpose.perception.stereo_confidence.fill_holes`)
        and give them a large ``sigma_d``. Default True.
    fill_sd, fill_sd_gain
        ``sigma_d`` of a filled pixel: ``sqrt(fill_sd² + (fill_sd_gain * distance)²)`` px, with
        the distance (px) to the valid pixel it was filled from. Defaults 4.0 and 0.3.
    """

    min_disparity: int = 0
    num_disparities: int = 128
    block_size: int = 5
    p1: float = 8.0
    p2: float = 32.0
    disp12_max_diff: int = 1
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    pre_filter_cap: int = 63
    mode: str = "sgbm"
    color: bool = False
    lr_check: bool = True
    lr_max_diff: float = 1.0
    sigma_d: float = 0.25
    lr_gain: float = 1.0
    pad_border: bool = True
    refine_iterations: int = 2
    refine_radius: int = 3
    edge_gain: float = 0.1
    ambiguity_gain: float = 1.0
    ambiguity_ratio: float = 1.5
    fill_holes: bool = True
    fill_sd: float = 4.0
    fill_sd_gain: float = 0.3

    def __post_init__(self) -> None:
        def bad(name: str, msg: str) -> None:
            raise InputError(msg, field=name)

        if self.num_disparities <= 0 or self.num_disparities % 16:
            bad("num_disparities", f"must be a positive multiple of 16, got {self.num_disparities}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            bad("block_size", f"must be a positive odd integer, got {self.block_size}")
        if not (0 <= self.p1 < self.p2):
            bad("p1", f"need 0 <= p1 < p2, got p1={self.p1}, p2={self.p2}")
        if self.mode not in _MODES:
            bad("mode", f"must be one of {sorted(_MODES)}, got {self.mode!r}")
        for name in ("uniqueness_ratio", "speckle_window_size", "speckle_range"):
            if getattr(self, name) < 0:
                bad(name, f"must be >= 0, got {getattr(self, name)}")
        if self.pre_filter_cap < 1:
            bad("pre_filter_cap", f"must be >= 1, got {self.pre_filter_cap}")
        if not (self.lr_max_diff > 0):
            bad("lr_max_diff", f"must be > 0, got {self.lr_max_diff}")
        if not (self.sigma_d > 0):
            bad("sigma_d", f"must be > 0 px, got {self.sigma_d}")
        if not (self.lr_gain >= 0):
            bad("lr_gain", f"must be >= 0, got {self.lr_gain}")
        if self.refine_iterations < 0:
            bad("refine_iterations", f"must be >= 0, got {self.refine_iterations}")
        if self.refine_radius < 1:
            bad("refine_radius", f"must be >= 1, got {self.refine_radius}")
        for name in ("edge_gain", "ambiguity_gain", "fill_sd_gain"):
            if not (getattr(self, name) >= 0):
                bad(name, f"must be >= 0, got {getattr(self, name)}")
        if not (self.ambiguity_ratio >= 1):
            bad("ambiguity_ratio", f"must be >= 1, got {self.ambiguity_ratio}")
        if not (self.fill_sd > 0):
            bad("fill_sd", f"must be > 0 px, got {self.fill_sd}")

    @classmethod
    def field_names(cls) -> set[str]:
        """Names of all parameters (the keys ``configs/stereo.yaml`` may set)."""
        return {f.name for f in fields(cls)}


@dataclass
class StereoCalibration:
    """Full calibration of a raw (unrectified) stereo pair, OpenCV conventions, metres.

    Attributes
    ----------
    K1, K2
        (3, 3) intrinsics of the left and right camera (px).
    D1, D2
        Distortion coefficients (OpenCV order k1, k2, p1, p2[, k3, ...]); empty or zeros for none.
    R, T
        (3, 3), (3,) pose of the left camera in the right camera frame:
        ``p_right = R p_left + T`` (T in metres; ``T = (-B, 0, 0)`` for a right camera at
        ``+B`` along the left x axis).
    """

    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray


class RectifiedPair(NamedTuple):
    """Result of :func:`rectify_pair`.

    Attributes
    ----------
    left, right
        Rectified images, same shape and dtype as the inputs.
    K_rect
        (3, 3) intrinsics of the rectified left (and right) camera (px).
    baseline
        Baseline (m): the rectified right camera sits at ``+baseline`` along the rectified left
        x axis.
    R_rect_left
        (3, 3) rotation from the raw left camera frame to the rectified left frame,
        ``p_rect = R_rect_left p_left`` (depth from the rectified pair is in the rectified frame).
    """

    left: np.ndarray
    right: np.ndarray
    K_rect: np.ndarray
    baseline: float
    R_rect_left: np.ndarray


@dataclass
class StereoDepth:
    """Result of :func:`stereo_depth` (all (H, W) float32 in the rectified left image).

    Attributes
    ----------
    depth
        z along the left camera's optical axis (m), NaN where invalid.
    depth_sd
        Standard deviation of ``depth`` (m), NaN where invalid.
    disparity
        Disparity (px), NaN where invalid.
    disparity_sd
        Standard deviation of ``disparity`` (px), NaN where invalid.
    filled
        (H, W) bool, True where the value is a hole fill (large sd), not a match.
    """

    depth: np.ndarray
    depth_sd: np.ndarray
    disparity: np.ndarray
    disparity_sd: np.ndarray
    filled: np.ndarray | None = None


# ---------------------------------------------------------------------- helpers
def _to_matcher_input(img: np.ndarray, color: bool, name: str) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype != np.uint8:
        raise InputError(f"expected a uint8 image, got {a.dtype}", field=name)
    if a.ndim == 3 and a.shape[2] == 4:
        a = cv2.cvtColor(a, cv2.COLOR_BGRA2BGR)
    if a.ndim == 3 and a.shape[2] == 3:
        return a if color else cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    if a.ndim == 2:
        return cv2.cvtColor(a, cv2.COLOR_GRAY2BGR) if color else a
    raise InputError(f"expected an (H, W) or (H, W, 3) image, got shape {a.shape}", field=name)


def _matcher(cfg: StereoConfig, channels: int) -> cv2.StereoSGBM:
    area = channels * cfg.block_size**2
    return cv2.StereoSGBM_create(
        minDisparity=int(cfg.min_disparity),
        numDisparities=int(cfg.num_disparities),
        blockSize=int(cfg.block_size),
        P1=int(round(cfg.p1 * area)),
        P2=int(round(cfg.p2 * area)),
        disp12MaxDiff=int(cfg.disp12_max_diff),
        preFilterCap=int(cfg.pre_filter_cap),
        uniquenessRatio=int(cfg.uniqueness_ratio),
        speckleWindowSize=int(cfg.speckle_window_size),
        speckleRange=int(cfg.speckle_range),
        mode=_MODES[cfg.mode],
    )


def _sgbm(left: np.ndarray, right: np.ndarray, cfg: StereoConfig) -> np.ndarray:
    """(H, W) float32 disparity (px) of ``left``, NaN where SGBM gives none.

    With ``cfg.pad_border`` both images are first padded on the left by the largest searched
    disparity (``BORDER_REPLICATE``), so that SGBM also answers in the leftmost columns (where a
    match may exist for disparities below the column index); the padding is cropped off again.
    """
    ch = 1 if left.ndim == 2 else left.shape[2]
    pad = max(int(cfg.min_disparity + cfg.num_disparities), 0) if cfg.pad_border else 0
    if pad:
        left = cv2.copyMakeBorder(left, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        right = cv2.copyMakeBorder(right, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    raw = _matcher(cfg, ch).compute(left, right)[:, pad:]  # int16, 16 * disparity
    d = raw.astype(np.float32) / 16.0
    d[raw < 16 * cfg.min_disparity] = np.nan  # OpenCV marks invalid by (minDisparity - 1) * 16
    return d


def _lookup_right(d_left: np.ndarray, d_right: np.ndarray) -> np.ndarray:
    """Right disparity at the matching right column ``x - d_left(x)``, linearly interpolated."""
    H, W = d_left.shape
    xr = np.arange(W, dtype=np.float32)[None, :] - d_left
    ok = np.isfinite(xr) & (xr >= 0) & (xr <= W - 1)
    xr = np.where(ok, xr, 0.0)
    x0 = np.floor(xr).astype(np.intp)
    x1 = np.minimum(x0 + 1, W - 1)
    a = (xr - x0).astype(np.float32)
    v0 = np.take_along_axis(d_right, x0, axis=1)
    v1 = np.take_along_axis(d_right, x1, axis=1)
    # interpolate only between valid, close neighbours; otherwise take the nearer one
    near = np.where(a < 0.5, v0, v1)
    lin = (1 - a) * v0 + a * v1
    use_lin = np.isfinite(v0) & np.isfinite(v1) & (np.abs(v0 - v1) <= 1.0)
    out = np.where(use_lin, lin, near)
    return np.where(ok, out, np.nan).astype(np.float32)


def refine_disparity(
    left: np.ndarray, right: np.ndarray, d: np.ndarray, iterations: int, radius: int,
    max_change: float = 0.5, min_sd: float = 0.1,
) -> np.ndarray:  # fmt: skip
    """Sub-pixel refinement of a left disparity by 1-D Gauss-Newton (Lucas-Kanade along rows).

    SGBM's parabola interpolation of integer costs "locks" disparities towards integers, which
    turns a gently slanted plane into a staircase and biases local plane fits towards
    fronto-parallel. Each step minimizes ``Σ_window (R(x - d - δ) - L(x))²`` linearized in
    ``δ``: ``δ = Σ g e / Σ g²`` with ``e = R(x - d) - L(x)``, ``g = ∂R/∂x (x - d)`` (bilinear
    warp, box sums over ``(2r+1)²`` valid pixels), each step clipped to ±0.5 px. The refined
    value is kept only where (a) it moved by at most ``max_change`` px (pixel locking is a
    sub-pixel error; larger moves come from windows across depth edges or weak texture), (b)
    the window's squared photometric residual did not grow and (c) the window's gradient
    energy pins the step down: ``2 / sqrt(Σ g²) <= min_sd`` px (the step's sd for 2 grey
    levels of image noise). Elsewhere SGBM's value stays. ``left``/``right``: the matcher's
    grey or colour uint8 images; NaN stays NaN.

    Measured on 20 generated stereo frames (`mpgpose synth --stereo`, objects at 0.55-1.16 m):
    plane-fit normal error of the correct SIFT matches 7.4° -> 3.3° (median), 3-D point error
    1.27 -> 0.83 mm; the fraction of all pixels off by more than 1 px is unchanged (6.5 %).
    """
    L = left.astype(np.float32)
    R = right.astype(np.float32)
    if L.ndim == 3:
        L, R = cv2.cvtColor(L, cv2.COLOR_BGR2GRAY), cv2.cvtColor(R, cv2.COLOR_BGR2GRAY)
    H, W = L.shape
    Rx = cv2.Sobel(R, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    xs = np.broadcast_to(np.arange(W, dtype=np.float32)[None, :], (H, W))
    ys = np.ascontiguousarray(np.broadcast_to(np.arange(H, dtype=np.float32)[:, None], (H, W)))
    valid = np.isfinite(d)
    vm = valid.astype(np.float32)
    d0 = np.where(valid, d, 0).astype(np.float32)
    k = (2 * radius + 1, 2 * radius + 1)

    def residuals(disp):
        mx = np.ascontiguousarray(xs - disp)
        e = cv2.remap(R, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) - L
        g = cv2.remap(Rx, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) * vm
        return e, g

    e, g = residuals(d0)
    ssd0 = cv2.boxFilter(e * e * vm, -1, k, normalize=False)
    cur = d0.copy()
    for _ in range(iterations):
        sge = cv2.boxFilter(g * e, -1, k, normalize=False)
        sgg = cv2.boxFilter(g * g, -1, k, normalize=False)
        step = np.where(sgg > 1e-6, sge / np.maximum(sgg, 1e-6), 0.0)
        cur = cur + np.clip(step, -0.5, 0.5).astype(np.float32)
        e, g = residuals(cur)
    ssd = cv2.boxFilter(e * e * vm, -1, k, normalize=False)
    sgg = cv2.boxFilter(g * g, -1, k, normalize=False)
    # keep a refined value only where it stays within SGBM's sub-pixel cell, fits the images
    # better, and the window's gradient pins it down (sd of the step <= 0.1 px at 2 grey levels)
    accept = (np.abs(cur - d0) <= max_change) & (ssd <= ssd0) & (sgg >= (2.0 / min_sd) ** 2)
    out = np.where(accept, cur, d0)
    return np.where(valid, out, np.nan).astype(np.float32)


# ---------------------------------------------------------------------- public API
class DisparityResult(NamedTuple):
    """Result of :func:`disparity_with_confidence` (all (H, W), rectified left image).

    Attributes
    ----------
    disparity
        float32 disparity (px), NaN where invalid.
    disparity_sd
        float32 standard deviation (px), NaN where invalid.
    filled
        bool: True where the value is a hole fill (occlusion, left border, failed match)
        rather than a match; its sd is then ``fill_sd`` growing with the distance to the
        valid pixel it came from.
    """

    disparity: np.ndarray
    disparity_sd: np.ndarray
    filled: np.ndarray


def disparity_with_confidence(
    left: np.ndarray, right: np.ndarray, cfg: StereoConfig | None = None
) -> DisparityResult:
    """Disparity of a rectified pair (SGBM, left-right check, refinement, hole filling) with its
    per-pixel standard deviation and the mask of filled pixels.

    Parameters
    ----------
    left, right
        (H, W) or (H, W, 3) uint8 rectified images (BGR when colour), same shape; a scene point
        at left column ``x`` is at right column ``x - d``.
    cfg
        Matcher and error-model parameters (default :class:`StereoConfig`).

    Returns
    -------
    DisparityResult
        For a matched pixel ::

            sigma_d² = sigma_d0² + (lr_gain |d - d_R|)² + (edge_gain * spread)²
                       + (ambiguity_gain * max(0, ambiguity_ratio - rho))²

        (left-right disagreement, 5 x 5 disparity spread, cost-curve peak ratio ``rho``); for
        a filled one ``sigma_d² = fill_sd² + (fill_sd_gain * distance)²``.
    """
    cfg = cfg or StereoConfig()
    L = _to_matcher_input(left, cfg.color, "left")
    R = _to_matcher_input(right, cfg.color, "right")
    if L.shape != R.shape:
        raise InputError(f"left and right differ in shape: {L.shape} vs {R.shape}", field="right")
    d = _sgbm(L, R, cfg)
    diff = np.zeros_like(d)
    if cfg.lr_check:
        d_r = _sgbm(np.ascontiguousarray(R[:, ::-1]), np.ascontiguousarray(L[:, ::-1]), cfg)
        d_r = np.ascontiguousarray(d_r[:, ::-1])
        diff = np.abs(d - _lookup_right(d, d_r))
        with np.errstate(invalid="ignore"):
            d[~(diff <= cfg.lr_max_diff)] = np.nan
    if cfg.refine_iterations:
        d = refine_disparity(L, R, d, cfg.refine_iterations, cfg.refine_radius)
    var = np.float32(cfg.sigma_d) ** 2 + (np.float32(cfg.lr_gain) * diff) ** 2
    if cfg.edge_gain:
        var = var + (np.float32(cfg.edge_gain) * local_range(d)) ** 2
    if cfg.ambiguity_gain:
        rho = cost_peak_ratio(L, R, d, cfg.min_disparity, cfg.num_disparities)
        amb = np.maximum(np.float32(cfg.ambiguity_ratio) - rho, 0)
        var = var + (np.float32(cfg.ambiguity_gain) * amb) ** 2
    sd = np.where(np.isfinite(d), np.sqrt(var), np.nan).astype(np.float32)
    filled = np.zeros(d.shape, bool)
    if cfg.fill_holes:
        df, dist = fill_holes(d)
        filled = ~np.isfinite(d) & np.isfinite(df)
        hi = cfg.min_disparity + cfg.num_disparities - 1
        d = np.clip(df, cfg.min_disparity, hi).astype(np.float32)
        fsd = np.sqrt(np.float32(cfg.fill_sd) ** 2 + (np.float32(cfg.fill_sd_gain) * dist) ** 2)
        sd = np.where(filled, fsd, sd).astype(np.float32)
    return DisparityResult(d, sd, filled)


def compute_disparity(
    left: np.ndarray, right: np.ndarray, cfg: StereoConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Disparity and its standard deviation, ``(H, W)`` float32 px, NaN where invalid.

    :func:`disparity_with_confidence` without the ``filled`` mask (see there for the model);
    with ``cfg.fill_holes`` off, invalid pixels are those outside the search range, not unique,
    speckles or failing the left-right check.
    """
    r = disparity_with_confidence(left, right, cfg)
    return r.disparity, r.disparity_sd


def disparity_to_depth(
    disparity: np.ndarray,
    f: float,
    baseline: float,
    sigma_d: float | np.ndarray,
    doffs: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth and its standard deviation from disparity, ``z = f B / (d + doffs)``.

    Parameters
    ----------
    disparity
        (H, W) disparity (px), NaN where invalid.
    f
        Focal length of the rectified left camera (px).
    baseline
        Baseline B (m), > 0.
    sigma_d
        Disparity standard deviation (px): a scalar or (H, W).
    doffs
        Principal-point offset ``cx_right - cx_left`` (px); 0 for pairs rectified with a common
        principal point.

    Returns
    -------
    depth
        (H, W) float32 z (m) in the left camera frame; NaN where ``d + doffs <= 0`` or invalid.
    depth_sd
        (H, W) float32 ``sigma_z = z^2 sigma_d / (f B)`` (m), first-order propagation; NaN where
        ``depth`` is.
    """
    if not (f > 0) or not (baseline > 0):
        raise InputError(f"need f > 0 and baseline > 0, got f={f}, baseline={baseline}")
    dd = np.asarray(disparity, np.float64) + float(doffs)
    fb = float(f) * float(baseline)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(dd > 0, fb / dd, np.nan)
    sd = z * z * np.asarray(sigma_d, np.float64) / fb
    return z.astype(np.float32), np.where(np.isfinite(z), sd, np.nan).astype(np.float32)


def rectify_pair(
    left: np.ndarray,
    right: np.ndarray,
    calib: StereoCalibration,
    alpha: float = 0.0,
) -> RectifiedPair:
    """Rectify a raw pair so that epipolar lines are image rows with a common principal point.

    Uses ``cv2.stereoRectify`` (``CALIB_ZERO_DISPARITY``) + ``initUndistortRectifyMap`` +
    ``remap`` (bilinear). The output keeps the input size.

    Parameters
    ----------
    left, right
        (H, W[, 3]) uint8 raw images of the left and right camera.
    calib
        :class:`StereoCalibration` (T in metres).
    alpha
        Free scaling: 0 keeps only valid pixels (zoomed in), 1 keeps all source pixels.

    Returns
    -------
    RectifiedPair
        ``(left, right, K_rect, baseline, R_rect_left)``: rectified images, rectified
        intrinsics (px), baseline (m) and the rotation raw left -> rectified left.
    """
    left = np.asarray(left)
    right = np.asarray(right)
    if left.shape[:2] != right.shape[:2]:
        raise InputError(f"left and right differ in size: {left.shape} vs {right.shape}",
                         field="right")  # fmt: skip
    H, W = left.shape[:2]

    def mat(x, shape, name):
        a = np.asarray(x, np.float64)
        if a.size != int(np.prod(shape)) or not np.all(np.isfinite(a)):
            raise InputError(f"expected {shape} finite numbers", field=name)
        return a.reshape(shape)

    K1, K2 = mat(calib.K1, (3, 3), "K1"), mat(calib.K2, (3, 3), "K2")
    R, T = mat(calib.R, (3, 3), "R"), mat(calib.T, (3, 1), "T")
    D1 = np.asarray(calib.D1, np.float64).reshape(-1) if np.size(calib.D1) else np.zeros(5)
    D2 = np.asarray(calib.D2, np.float64).reshape(-1) if np.size(calib.D2) else np.zeros(5)
    R1, R2, P1, P2, _Q, _roi1, _roi2 = cv2.stereoRectify(
        K1, D1, K2, D2, (W, H), R, T, flags=cv2.CALIB_ZERO_DISPARITY, alpha=float(alpha)
    )
    if abs(P2[1, 3]) > 1e-9 * max(1.0, abs(P2[0, 3])):
        raise InputError("vertical stereo rig (cameras side by side in y) is not supported",
                         field="T")  # fmt: skip
    m1x, m1y = cv2.initUndistortRectifyMap(K1, D1, R1, P1, (W, H), cv2.CV_32FC1)
    m2x, m2y = cv2.initUndistortRectifyMap(K2, D2, R2, P2, (W, H), cv2.CV_32FC1)
    left_r = cv2.remap(left, m1x, m1y, cv2.INTER_LINEAR)
    right_r = cv2.remap(right, m2x, m2y, cv2.INTER_LINEAR)
    K_rect = P1[:3, :3].copy()
    baseline = float(-P2[0, 3] / P2[0, 0])
    if baseline <= 0:
        raise InputError(
            "right camera is not to the right of the left one (T[0] must be negative: "
            "p_right = R p_left + T)", field="T",
        )  # fmt: skip
    return RectifiedPair(left_r, right_r, K_rect, baseline, np.asarray(R1, np.float64))


def stereo_depth(
    left: np.ndarray,
    right: np.ndarray,
    K: np.ndarray,
    baseline: float,
    cfg: StereoConfig | None = None,
    doffs: float = 0.0,
) -> StereoDepth:
    """Depth with per-pixel standard deviation from a rectified pair.

    Parameters
    ----------
    left, right
        (H, W[, 3]) uint8 rectified images.
    K
        (3, 3) intrinsics of the rectified left camera (px); ``K[0, 0]`` is the focal length used.
    baseline
        Baseline (m).
    cfg
        :class:`StereoConfig`.
    doffs
        ``cx_right - cx_left`` (px), 0 for a common principal point (see
        :func:`disparity_to_depth`).

    Returns
    -------
    StereoDepth
        depth, depth_sd (m), disparity, disparity_sd (px): (H, W) float32, NaN where invalid.
    """
    cfg = cfg or StereoConfig()
    K = np.asarray(K, np.float64).reshape(3, 3)
    disp, disp_sd, filled = disparity_with_confidence(left, right, cfg)
    z, z_sd = disparity_to_depth(disp, float(K[0, 0]), float(baseline), disp_sd, doffs)
    bad = ~np.isfinite(z)
    disp[bad] = np.nan
    disp_sd[bad] = np.nan
    return StereoDepth(depth=z, depth_sd=z_sd, disparity=disp, disparity_sd=disp_sd,
                       filled=filled & ~bad)  # fmt: skip


def evaluate_disparity(
    disparity: np.ndarray, gt_disparity: np.ndarray, mask: np.ndarray | None = None
) -> dict[str, float]:
    """Error statistics of a disparity map against ground truth (Middlebury-style).

    Parameters
    ----------
    disparity
        (H, W) estimate (px), NaN where invalid.
    gt_disparity
        (H, W) ground truth (px), NaN or <= 0 where unknown.
    mask
        Optional (H, W) bool: evaluate only here (e.g. non-occluded pixels).

    Returns
    -------
    dict
        ``n_gt``: pixels with valid GT (inside ``mask``); ``coverage``: fraction of them with a
        valid estimate; ``bad1``, ``bad2``: fraction of GT pixels whose estimate is off by more
        than 1 / 2 px, invalid estimates counted as bad (dense score); ``bad1_valid``,
        ``bad2_valid``: the same over pixels where the estimate is valid (sparse score);
        ``mae``, ``rmse``: mean absolute / root-mean-square error (px) on valid pixels.
    """
    d = np.asarray(disparity, np.float64)
    g = np.asarray(gt_disparity, np.float64)
    if d.shape != g.shape:
        raise InputError(f"disparity {d.shape} and ground truth {g.shape} differ in shape")
    with np.errstate(invalid="ignore"):
        m = np.isfinite(g) & (g > 0)
    if mask is not None:
        m &= np.asarray(mask, bool)
    v = m & np.isfinite(d)
    n, nv = int(m.sum()), int(v.sum())
    e = np.abs(d[v] - g[v])
    nan = float("nan")
    return {
        "n_gt": n,
        "coverage": nv / n if n else nan,
        "bad1": (int((e > 1).sum()) + n - nv) / n if n else nan,
        "bad2": (int((e > 2).sum()) + n - nv) / n if n else nan,
        "bad1_valid": float(np.mean(e > 1)) if nv else nan,
        "bad2_valid": float(np.mean(e > 2)) if nv else nan,
        "mae": float(np.mean(e)) if nv else nan,
        "rmse": float(np.sqrt(np.mean(e**2))) if nv else nan,
    }
