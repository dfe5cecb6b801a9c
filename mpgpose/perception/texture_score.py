"""Texture agreement of rendered views with an image: masked zero-mean normalized correlation.

A pose hypothesis predicts what the object's printed surface looks like in the image; the
rendered view (:mod:`mpgpose.objects.render`) and the frame's image are compared over the
pixels where the hypothesis says the object is seen. Lighting differs between the rendering
and the scene (ambient and directional weights, exposure), so the comparison is the
zero-mean normalized cross-correlation (ZNCC): invariant to a gain and an offset of either
side over the compared pixels.

As evidence: with the image ``b = g a + o + e`` (rendered intensities ``a``, gain ``g >= 0``,
offset ``o``, pixel noise ``e ~ N(0, s²)`` i.i.d. over ``n`` pixels), the profile likelihood,
maximized over ``g, o, s``, is ``(1 − ρ₊²)^(−n/2)`` up to factors common to all hypotheses
compared on the same pixels (ρ₊ = max(ρ, 0): a negative correlation is no better than no
object, gain 0). Neighbouring pixels are not independent (blur, texture scale, the
rendering's own errors), so ``n`` is replaced by ``n / pixels_per_sample``, a tempering
measured on generated frames (docs/estimate.md, "Texture check").

All functions take plain arrays; batch first (``C`` candidates).
"""

from __future__ import annotations

import numpy as np

__all__ = ["grey", "gradients", "masked_zncc", "texture_log_lr"]

# upper bound on |ρ|: a perfect correlation (a flat region on both sides, one pixel) must not
# give an infinite ratio
_RHO_MAX = 0.999


def grey(rgb: np.ndarray) -> np.ndarray:
    """``(..., 3)`` RGB (any range) -> ``(...)`` float32 luma (ITU-R 601 weights)."""
    rgb = np.asarray(rgb, np.float32)
    return rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114


def gradients(img: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference gradients of ``img (..., H, W)`` and where they are defined.

    Returns ``g (..., H, W, 2)`` (d/dx, d/dy in grey levels per pixel) and ``ok (..., H, W)``:
    the pixel and its four neighbours all ``valid`` (a gradient across the silhouette or an
    occluder's edge compares the background, not the print). Border pixels are never ``ok``.
    """
    img = np.asarray(img, np.float32)
    g = np.zeros(img.shape + (2,), np.float32)
    g[..., :, 1:-1, 0] = 0.5 * (img[..., :, 2:] - img[..., :, :-2])
    g[..., 1:-1, :, 1] = 0.5 * (img[..., 2:, :] - img[..., :-2, :])
    ok = np.zeros(valid.shape, bool)
    v = np.asarray(valid, bool)
    ok[..., 1:-1, 1:-1] = (v[..., 1:-1, 1:-1] & v[..., 1:-1, 2:] & v[..., 1:-1, :-2]
                           & v[..., 2:, 1:-1] & v[..., :-2, 1:-1])  # fmt: skip
    return g, ok


def masked_zncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ZNCC of ``a`` with ``b`` over ``mask``, per candidate.

    Parameters
    ----------
    a : (C, N) float
        Rendered values of each candidate (intensities, or stacked gradient components).
    b : (N,) or (C, N) float
        Image values at the same pixels.
    mask : (C, N) bool
        Pixels compared for each candidate.

    Returns
    -------
    rho : (C,)
        Correlation in ``[-1, 1]``; 0 where fewer than 3 pixels or either side is flat.
    n : (C,)
        Number of compared pixels (values).
    """
    w = np.asarray(mask, np.float64)
    a = np.asarray(a, np.float64)
    b = np.broadcast_to(np.asarray(b, np.float64), a.shape)
    n = w.sum(axis=1)
    safe = np.maximum(n, 1.0)
    ma = (w * a).sum(axis=1) / safe
    mb = (w * b).sum(axis=1) / safe
    da = (a - ma[:, None]) * w
    db = (b - mb[:, None]) * w
    saa, sbb, sab = (da * da).sum(1), (db * db).sum(1), (da * db).sum(1)
    den = np.sqrt(saa * sbb)
    ok = (n >= 3) & (den > 1e-9 * np.maximum(saa + sbb, 1e-30))
    rho = np.where(ok, sab / np.where(ok, den, 1.0), 0.0)
    return np.clip(rho, -1.0, 1.0), n


def texture_log_lr(rho: np.ndarray, n: np.ndarray, pixels_per_sample: float) -> np.ndarray:
    """Tempered log likelihood ``−½ (n / pixels_per_sample) log(1 − ρ₊²)`` (module docstring),
    relative to "no agreement" (ρ ≤ 0); ``(C,)`` from ``rho (C,)``, ``n (C,)``."""
    r = np.clip(np.asarray(rho, float), 0.0, _RHO_MAX)
    return -0.5 * (np.asarray(n, float) / float(pixels_per_sample)) * np.log1p(-(r * r))
