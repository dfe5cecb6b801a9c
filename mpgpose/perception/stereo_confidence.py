"""Confidence and hole filling for a left disparity map (used by :mod:`mpgpose.perception.stereo`).

Three pieces, each vectorized over the image (loops only over disparity slices):

* :func:`cost_peak_ratio`: the matching-cost curve of every pixel, reduced to the ratio of the
  best cost away from the chosen disparity to the cost at it (a flat or double-minimum curve
  gives a ratio near 1: the match is ambiguous);
* :func:`local_range`: the spread of the disparity map in a small window (large at depth edges,
  where SGM's "foreground fattening" puts most of the gross errors);
* :func:`fill_holes`: classic occlusion filling along rows with the background (smaller)
  disparity of the two nearest valid neighbours, extrapolated along that neighbour's slope, and
  the distance to that neighbour (which sets the filled pixel's standard deviation).

Conventions as in :mod:`mpgpose.perception.stereo`: (H, W) float32 disparity of the rectified
left image in px, a left pixel at column ``x`` matches the right column ``x - d``, NaN invalid.
"""

from __future__ import annotations

import cv2
import numpy as np


def _grey_u8(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(a, dtype=np.uint8)


def cost_peak_ratio(
    left: np.ndarray, right: np.ndarray, d: np.ndarray, min_disparity: int,
    num_disparities: int, radius: int = 2, truncate: int = 30,
) -> np.ndarray:  # fmt: skip
    """Ratio ``(C_2 + 1) / (C_1 + 1)`` of a truncated-SAD cost curve at every pixel.

    ``C(x, δ)`` is the mean over a ``(2 radius + 1)²`` box of ``min(|L(x) - R(x - δ)|,
    truncate)`` (grey levels), for every integer ``δ`` of the searched range; ``C_1 = C(x,
    round(d(x)))`` and ``C_2 = min C(x, δ)`` over ``|δ - round(d(x))| >= 2`` (the best competing
    minimum outside the chosen peak). The slices are accumulated one at a time (memory
    ``O(H W)``). This is the classic "peak ratio" (PKRN) confidence: near or below 1 the cost
    curve has a second minimum as good as the chosen one.

    Parameters
    ----------
    left, right
        (H, W[, 3]) uint8 rectified images (BGR when colour).
    d
        (H, W) disparity (px), NaN where invalid.
    min_disparity, num_disparities
        Searched range ``[min_disparity, min_disparity + num_disparities)`` (px).
    radius, truncate
        Box half side (px) and the per-pixel cost clip (integer grey levels).

    Returns
    -------
    numpy.ndarray
        (H, W) float32 ratio (>= 0), NaN where ``d`` is NaN.
    """
    L, R = _grey_u8(left), _grey_u8(right)
    H, W = L.shape
    lo, n = int(min_disparity), int(num_disparities)
    pad = max(lo + n, 0)
    Rp = cv2.copyMakeBorder(R, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    valid = np.isfinite(d)
    di = np.where(valid, np.rint(np.where(valid, d, lo)), lo).astype(np.int16)
    c1 = np.full((H, W), np.inf, np.float32)
    c2 = np.full((H, W), np.inf, np.float32)
    k = (2 * radius + 1, 2 * radius + 1)
    cap = np.uint8(min(int(truncate), 255))
    for delta in range(lo, lo + n):
        s = pad - delta  # Rp[:, s + x] = R(x - delta), replicated at the left border
        # uint8 differences (exact: integer grey levels), box mean in float32
        c = cv2.boxFilter(np.minimum(cv2.absdiff(L, Rp[:, s : s + W]), cap), cv2.CV_32F, k)
        off = di - np.int16(delta)
        np.copyto(c1, c, where=off == 0)
        np.minimum(c2, c, out=c2, where=(off > 1) | (off < -1))
    ratio = (c2 + 1.0) / (c1 + 1.0)
    return np.where(valid & np.isfinite(ratio), ratio, np.nan).astype(np.float32)


def local_range(d: np.ndarray, radius: int = 2) -> np.ndarray:
    """``max - min`` of the valid disparities in the ``(2 radius + 1)²`` window (px), (H, W).

    Invalid pixels are ignored (a window without valid pixels gives 0); the output is NaN where
    ``d`` is NaN.
    """
    valid = np.isfinite(d)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    hi = cv2.dilate(np.where(valid, d, -np.inf).astype(np.float32), k)
    lo = cv2.erode(np.where(valid, d, np.inf).astype(np.float32), k)
    with np.errstate(invalid="ignore", over="ignore"):
        spread = hi - lo  # inf - inf where a window holds no valid pixel: masked below
    return np.where(valid, spread, np.nan).astype(np.float32)


def _nearest_valid(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column of the nearest valid pixel at or left of each pixel (-1: none) and at or right
    of it (W: none), per row."""
    H, W = valid.shape
    cols = np.broadcast_to(np.arange(W), (H, W))
    il = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    ir = np.minimum.accumulate(np.where(valid, cols, W)[:, ::-1], axis=1)[:, ::-1]
    return il, ir


def fill_holes(
    d: np.ndarray, slope_step: int = 8, max_slope: float = 0.3
) -> tuple[np.ndarray, np.ndarray]:
    """Fill invalid pixels along rows from the background side (classic occlusion filling).

    A pixel that the left-right check removed is, in the left image, usually background that
    the right camera does not see (an occlusion to the left of a foreground edge), or it lies
    left of the leftmost matchable column. Its value is taken from the nearer-in-depth of the
    two nearest valid pixels of its row, i.e. the one with the *smaller* disparity (only one
    side where the other has none), and extrapolated linearly from that anchor along the slope
    of the valid values ``slope_step`` px further out on the same side (kept only when
    ``|slope| <= max_slope`` px/px, so that a depth edge behind the anchor does not tilt the
    fill). Rows without any valid pixel are then filled the same way along columns (without
    slope) from the nearest filled rows; only an image without any valid pixel stays NaN.

    Parameters
    ----------
    d
        (H, W) disparity (px), NaN where invalid.
    slope_step, max_slope
        Distance (px) to the second anchor of the slope estimate and the largest slope used.

    Returns
    -------
    filled
        (H, W) float32: ``d`` where valid, the fill elsewhere (NaN only if ``d`` is all NaN).
    distance
        (H, W) float32 distance (px) from each filled pixel to its anchor; 0 where ``d`` is
        valid, NaN where nothing was filled.
    """
    out, dist = _fill_rows(d, slope_step, max_slope)
    if np.isnan(out).any() and np.isfinite(out).any():
        # rows without any valid pixel (e.g. top or bottom rows lost to the block size): from
        # the nearest filled rows, by the same rule along columns (no slope)
        col, cdist = _fill_rows(np.ascontiguousarray(out.T), slope_step, 0.0)
        todo = np.isnan(out)
        out = np.where(todo, col.T, out)
        dist = np.where(todo, cdist.T, dist)
    return out.astype(np.float32), dist.astype(np.float32)


def _fill_rows(d: np.ndarray, slope_step: int, max_slope: float):
    """Row pass of :func:`fill_holes`: (filled, distance), NaN in rows without data."""
    H, W = d.shape
    valid = np.isfinite(d)
    rows = np.arange(H)[:, None]
    cols = np.broadcast_to(np.arange(W), (H, W))
    il, ir = _nearest_valid(valid)
    ilc, irc = np.clip(il, 0, W - 1), np.clip(ir, 0, W - 1)
    dl = np.where(il >= 0, d[rows, ilc], np.nan)
    dr = np.where(ir < W, d[rows, irc], np.nan)

    def slope(anchor, value, step):
        # second anchor: nearest valid pixel `step` px further out on the same side
        far = np.clip(anchor + step, 0, W - 1)
        a2 = (il if step < 0 else ir)[rows, far]
        ok = np.isfinite(value) & (a2 >= 0) & (a2 < W) & (anchor + step >= 0) & (anchor + step < W)
        v2 = d[rows, np.clip(a2, 0, W - 1)]
        with np.errstate(invalid="ignore", divide="ignore"):
            s = (value - v2) / (anchor - a2)
        return np.where(ok & (np.abs(s) <= max_slope), s, 0.0)

    el = dl + np.nan_to_num(slope(ilc, dl, -slope_step)) * (cols - ilc)
    er = dr + np.nan_to_num(slope(irc, dr, slope_step)) * (cols - irc)
    with np.errstate(invalid="ignore"):
        use_left = np.isfinite(dl) & ~(dr < dl)
    fill = np.where(use_left, el, er)
    dist = np.where(use_left, cols - ilc, irc - cols).astype(np.float32)
    out = np.where(valid, d, fill).astype(np.float32)
    dist = np.where(valid, 0.0, np.where(np.isfinite(out), dist, np.nan)).astype(np.float32)
    return out, dist
