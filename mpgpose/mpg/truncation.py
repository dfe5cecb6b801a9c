"""Projected Gaussians truncated to a translation box, written as mixtures of PGs.

The product of a PG with the uniform component ``u = 1[t ∈ box] / (π² V)`` is the PG restricted
to the box: ``pg(q, t) 1[t ∈ box] / (π² V)``. Its mass is ``P(t ∈ box) / (π² V)`` under the PG,
and its shape is cut at the box faces. Neither is a PG, so the truncated density is written as a
mixture of PGs, one box axis at a time:

Along box axis ``a`` (translation coordinate ``t_a``, sd ``s = sqrt(Σ_aa)``) the joint Gaussian is
``y = μ + v z + r`` with ``z = (t_a − μ_a)/s ~ N(0, 1)``, ``v = Σ[:, a]/s`` and ``r`` independent
of ``z`` (covariance ``Σ − v vᵀ``). Truncating ``t_a`` to ``[lo, hi]`` truncates ``z`` to
``[l, h]``, and ``φ(z) 1[l ≤ z ≤ h] ≈ Σ_k α_k N(z; m_k, s_k²)`` (a fixed 1-D template, below)
gives pieces with means ``μ + v m_k`` and covariances ``Σ − (1 − s_k²) v vᵀ``. The Haar factor
``(1+|x|²)⁻²`` is shared, so piece ``k`` has mass ``w α_k Z_k / Z`` (as in
:mod:`mpgpose.mpg.splitting`). Axes are processed one after another (each piece is truncated
along the next axis with its own covariance); the representation is exact up to the 1-D template.

1-D template on the effective support ``[A, B]`` (the interval ``[l, h]`` shrunk to the
truncated normal's ``1e-6`` / ``1 − 1e-6`` quantiles, so far-out cases, whose mass sits in a thin
layer at the face, are resolved on their own scale): pieces at distances ``d_k = δ ρ^k (B − A)``
from both ends with sd ``d_k / κ`` (each leaks ``Φ(−κ) = 0.13 %`` of its mass past the face), and
evenly spaced pieces in between with sd equal to their spacing. Weights are ``φ(m_k)`` times the
piece's cell width, rescaled so that ``Σ_k α_k = P(l ≤ z ≤ h)`` exactly (``log_ndtr``, accurate
far in the tails). Components that the box cuts by less than ``1e-7`` of their mass are not
split; they only get ``log P`` added to their log weight.
"""

from __future__ import annotations

import numpy as np

from ..linalg import logsumexp
from .normalization import log_normalizer


# scipy.special costs ~0.25 s to import; `import mpgpose` (and so `mpgpose --help`) should not
# pay it, only the first truncation does.
def log_ndtr(x):
    """``log Φ(x)``, :func:`scipy.special.log_ndtr`."""
    from scipy.special import log_ndtr as f

    return f(x)


def ndtri_exp(y):
    """``Φ⁻¹(exp(y))``, :func:`scipy.special.ndtri_exp`."""
    from scipy.special import ndtri_exp as f

    return f(y)


_KAPPA = 3.0  # graded pieces sit κ sd from the face
_RHO = 1.5  # geometric growth of the graded distances (≤ 1/(1 − 1/κ) keeps the sum smooth)
# (evenly spaced pieces, first graded distance as a fraction of the support) by the number of
# axes the box cuts: pieces multiply over the cut axes, so an edge or a corner of the box gets a
# coarser template (39, 23 and 14 pieces per axis for one cut face; 55, 35, 21 for two).
_LEVELS = ((24, 1e-4), (12, 1e-3), (8, 1e-2))
_QUANTILE = 1e-6  # the support [A, B] holds all but this fraction of the truncated mass
_CUT_MASS = 1e-7  # components losing less than this fraction to the box are not split
_DROP_NATS = 18.4  # pieces below 1e-8 of their component's heaviest piece are dropped


def _template(n_even: int, delta: float, lo_cut: bool, hi_cut: bool):
    """Piece centres ``u (M,)``, sds ``r (M,)`` and cell widths ``c (M,)`` on ``[0, 1]``.

    Graded pieces only at the ends the box cuts; the even spacing runs up to an uncut end.
    """
    step = 1.0 / n_even
    d_max = _KAPPA * step
    n_graded = int(np.ceil(np.log(d_max / delta) / np.log(_RHO)))
    d = delta * _RHO ** np.arange(n_graded)
    start, stop = (d_max if lo_cut else 0.5 * step), (1.0 - d_max if hi_cut else 1.0 - 0.5 * step)
    even = np.arange(start, stop + 1e-12, step)
    no = np.zeros(0)
    u = np.concatenate([d if lo_cut else no, even, 1.0 - d[::-1] if hi_cut else no])
    r = np.concatenate([d / _KAPPA if lo_cut else no, np.full(even.size, step),
                        d[::-1] / _KAPPA if hi_cut else no])  # fmt: skip
    edges = np.concatenate([[0.0], 0.5 * (u[1:] + u[:-1]), [1.0]])
    return u, r, np.diff(edges)


# _TEMPLATES[level][lo_cut + 2 hi_cut - 1]
_TEMPLATES = [
    [_template(n, d, lo, hi) for lo, hi in ((True, False), (False, True), (True, True))]
    for n, d in _LEVELS
]


def _log_outside(mean, cov, box) -> np.ndarray:
    """``(K,3)``: log of the mass each component has outside the box's slab along each axis."""
    s = np.sqrt(np.diagonal(cov[:, 3:, 3:], axis1=1, axis2=2))
    l, h = (box.lo - mean[:, 3:]) / s, (box.hi - mean[:, 3:]) / s
    with np.errstate(divide="ignore"):
        return np.logaddexp(log_ndtr(l), log_ndtr(-h))


def _log_mass(l: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``log(Φ(h) − Φ(l))`` for ``l ≤ h``, accurate in both tails (mirrored into the lower one)."""
    flip = l > 0
    lo, hi = np.where(flip, -h, l), np.where(flip, -l, h)
    lph, lpl = log_ndtr(hi), log_ndtr(lo)
    with np.errstate(divide="ignore", invalid="ignore"):
        return lph + np.log1p(-np.exp(lpl - lph))


def _support(l: np.ndarray, h: np.ndarray, log_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Quantiles ``[A, B]`` of ``N(0,1)`` truncated to ``[l, h]`` holding all but ``2·1e-6``."""
    flip = l > 0
    lo, hi = np.where(flip, -h, l), np.where(flip, -l, h)
    lpl, lph = log_ndtr(lo), log_ndtr(hi)
    le = np.log(_QUANTILE) + log_p
    a = ndtri_exp(np.logaddexp(lpl, le))
    with np.errstate(divide="ignore", invalid="ignore"):
        b = ndtri_exp(lph + np.log1p(-np.exp(le - lph)))
    a, b = np.maximum(a, lo), np.minimum(b, hi)
    return np.where(flip, -b, a), np.where(flip, -a, b)


def _split_axis(mean, cov, lw, lz, level, axis, lo, hi):
    """Truncate every component to ``lo ≤ t_axis ≤ hi``; returns the pieces and their parents.

    ``level (K,)`` picks the 1-D template (0, 1, 2: the box cuts 1, 2 or 3 axes).
    """
    i = 3 + axis
    s = np.sqrt(cov[:, i, i])
    l, h = (lo - mean[:, i]) / s, (hi - mean[:, i]) / s
    log_p = _log_mass(l, h)
    with np.errstate(divide="ignore"):
        log_out = np.logaddexp(log_ndtr(l), log_ndtr(-h))  # mass the box cuts away
    cut = (log_out > np.log(_CUT_MASS)) & np.isfinite(log_p)
    # A face whose far side holds less than _CUT_MASS is no face (log_out sums both: at most 2x).
    keep = ~cut
    parts = [(mean[keep], cov[keep], lw[keep] + log_p[keep], lz[keep], np.nonzero(keep)[0])]
    # Which ends of the support are faces of the box (the others are tail quantiles).
    lo_face, hi_face = log_ndtr(l) > np.log(_CUT_MASS), log_ndtr(-h) > np.log(_CUT_MASS)
    a_all, b_all = _support(l, h, log_p)
    a_all, b_all = np.where(lo_face, l, a_all), np.where(hi_face, h, b_all)
    ends = lo_face * 1 + hi_face * 2 - 1
    for lev, kind in np.ndindex(len(_TEMPLATES), 3):
        idx = np.nonzero(cut & (level == lev) & (ends == kind))[0]
        if idx.size == 0:
            continue
        u, r, cell = _TEMPLATES[lev][kind]
        a, b = a_all[idx], b_all[idx]
        width = (b - a)[:, None]
        zm = a[:, None] + width * u[None]  # (G,M) piece centres in z
        zs = width * r[None]  # (G,M) piece sds in z
        log_alpha = -0.5 * zm**2 + np.log(cell)[None] + np.log(width)
        log_alpha += (log_p[idx] - logsumexp(log_alpha, axis=1))[:, None]
        ok = (log_alpha > np.max(log_alpha, axis=1, keepdims=True) - _DROP_NATS).reshape(-1)
        v = cov[idx][:, :, i] / s[idx][:, None]  # (G,6)
        G, M = zm.shape
        m_new = (mean[idx][:, None, :] + zm[..., None] * v[:, None, :]).reshape(G * M, 6)[ok]
        vv = np.repeat(v[:, :, None] * v[:, None, :], M, axis=0)[ok]
        c_new = np.repeat(cov[idx], M, axis=0)[ok] - (1.0 - zs**2).reshape(-1)[ok, None, None] * vv
        c_new = 0.5 * (c_new + np.swapaxes(c_new, 1, 2))
        lz_new = log_normalizer(m_new[:, :3], c_new[:, :3, :3])
        parent = np.repeat(idx, M)[ok]
        lw_new = (lw[idx][:, None] + log_alpha).reshape(-1)[ok] + lz_new - lz[parent]
        parts.append((m_new, c_new, lw_new, lz_new, parent))
    return tuple(np.concatenate(col) for col in zip(*parts, strict=True))


def truncate_to_box(tangent, mean, cov, log_weight, box, log_z=None):
    """Restrict PGs to ``box_lo ≤ t ≤ box_hi`` (the product with a uniform, up to ``1/(π² V)``).

    Parameters
    ----------
    tangent, mean, cov, log_weight
        ``(K,4)``, ``(K,6)``, ``(K,6,6)``, ``(K,)``: the components (each in its own chart).
    box
        :class:`~mpgpose.mpg.mixture.Box` (reference frame, metres).
    log_z
        ``(K,)`` log normalizers of the components, if known.

    Returns
    -------
    tangent, mean, cov, log_weight
        The pieces (in their parent's chart, not re-centred); their total weight is each
        parent's weight times its mass inside the box, ``∫_box pg``.
    """
    if len(tangent) == 0:
        return tangent, mean, cov, log_weight
    log_out = _log_outside(mean, cov, box)
    cut = log_out > np.log(_CUT_MASS)
    if not cut.any():
        # Well inside the box (the pipeline's common case): no piece is split, and the mass
        # inside is Π_axis (1 − out_axis), exactly what the axis loop below would add.
        return tangent, mean, cov, log_weight + np.sum(np.log1p(-np.exp(log_out)), axis=1)
    lz = log_normalizer(mean[:, :3], cov[:, :3, :3]) if log_z is None else log_z
    parent = np.arange(len(tangent))
    level = np.maximum(np.sum(cut, axis=1) - 1, 0)
    m, c, lw = mean, cov, log_weight
    for axis in range(3):
        m, c, lw, lz, p = _split_axis(m, c, lw, lz, level[parent], axis, box.lo[axis], box.hi[axis])
        parent = parent[p]
    return tangent[parent], m, c, lw
