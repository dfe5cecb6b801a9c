"""Scoring a pose mixture against the GT: NLL, highest-density-region coverage, calibration.

Used by ``mpgpose evaluate`` (:mod:`mpgpose.evaluation.report`) and ``mpgpose calibrate``
(:mod:`mpgpose.pipeline.calibrate`); it lives in the engine so both share one implementation.

Densities are those of :meth:`mpgpose.mpg.mixture.MPG.log_pdf`: with respect to ``dS dt``
(``dS`` the invariant measure on SO(3) with total volume π², ``dt`` Lebesgue in metres³), so an
NLL is ``−log p(q_gt, t_gt)`` in those units (natural log). It is comparable between methods and
runs only when they use the same units, which every mpgpose mixture does.

Highest-density region (HDR)
----------------------------
The α-HDR of a density ``p`` is ``{T : p(T) > c_α}`` with ``c_α`` chosen so that it holds
probability α. With ``N`` exact samples ``T_i ~ p``, ``c_α`` is estimated by the ``(1 − α)``
quantile of ``p(T_i)``, so a GT pose is inside iff ``p(T_gt) >`` that quantile. If the GT poses
really were draws from their mixtures, the fraction inside would be α (up to binomial error
``sqrt(α(1−α)/n)`` plus the quantile's own error, ``O(1/sqrt(N))``): the calibration curve compares
the empirical fraction with α for α = 0.05, 0.10, …, 0.95.

Symmetric objects
-----------------
For an object with symmetry transformations ``{S_s}`` (identity included) the GT is only defined
up to symmetry, so the scores use the *symmetrized* mixture ``p̄(T) = (1/S) Σ_s p(T ∘ S_s)``: a
proper density on the same space (w.r.t. ``dS dt``), invariant under the symmetries, equal to ``p``
for an asymmetric object. ``p̄(T_i)`` for ``T_i ~ p`` has the same law as for ``T_i ~ p̄``, so the
HDR test stays exact.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from ..geometry import matrix_to_quat, qmul, rotate
from .mixture import MPG

#: Nominal levels of the calibration curve.
NOMINAL_LEVELS = np.round(np.arange(0.05, 0.951, 0.05), 2)
#: Levels reported as coverage numbers.
COVERAGE_LEVELS = (0.5, 0.9, 0.95)


def symmetrized_log_pdf(
    mixture: MPG, q: np.ndarray, t: np.ndarray, R_sym: np.ndarray | None = None, t_sym=None
) -> np.ndarray:
    """``log p̄(q, t) = log (1/S) Σ_s p((q, t) ∘ S_s)`` w.r.t. ``dS dt``.

    Parameters
    ----------
    mixture : MPG
        Object-pose mixture ``T_cam_obj`` (camera frame, metres).
    q : (n, 4)
        Query rotations (wxyz), object → camera.
    t : (n, 3)
        Query translations (metres).
    R_sym, t_sym : (S, 3, 3), (S, 3), optional
        Symmetry transformations ``T_obj_obj`` (see
        ``mpgpose.evaluation.metrics.symmetry_transformations``); ``None``: plain log pdf.

    Returns
    -------
    (n,) log densities.
    """
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    t = np.asarray(t, dtype=float).reshape(-1, 3)
    if R_sym is None or len(R_sym) <= 1:
        return mixture.log_pdf(q, t)
    q_sym = matrix_to_quat(R_sym)  # (S,4)
    S, n = len(q_sym), len(q)
    out = np.empty((n, S))
    chunk = max(1, 200_000 // max(n, 1))
    for s in range(0, S, chunk):  # (q,t)∘(q_s,t_s) = (q q_s, R(q) t_s + t)
        qs = qmul(q[:, None, :], q_sym[None, s : s + chunk])
        ts = rotate(q[:, None, :], np.asarray(t_sym)[None, s : s + chunk]) + t[:, None, :]
        out[:, s : s + chunk] = mixture.log_pdf(qs.reshape(-1, 4), ts.reshape(-1, 3)).reshape(n, -1)
    return logsumexp(out, axis=1) - np.log(S)


def nll(mixture: MPG, q_gt, t_gt, R_sym=None, t_sym=None) -> np.ndarray:
    """Negative log-likelihood ``−log p̄(q_gt, t_gt)`` (nats, density w.r.t. ``dS dt``).

    ``q_gt (n,4)`` or ``(4,)`` wxyz, ``t_gt (n,3)`` or ``(3,)`` metres; returns ``(n,)``.
    Without symmetries this is ``−MPG.log_pdf``; ``+inf`` where the density is exactly 0.
    """
    return -symmetrized_log_pdf(mixture, q_gt, t_gt, R_sym, t_sym)


def hdr_coverage(
    mixture: MPG,
    q_gt,
    t_gt,
    levels=COVERAGE_LEVELS,
    n_samples: int = 1000,
    rng: np.random.Generator | None = None,
    R_sym=None,
    t_sym=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Whether GT poses lie inside the α-highest-density regions of a mixture.

    ``T_gt`` is inside the α-HDR iff ``p̄(T_gt) > quantile_{1−α}({p̄(T_i)})`` over ``n_samples``
    exact samples ``T_i ~ p`` (``numpy.quantile``, linear interpolation).

    Parameters
    ----------
    mixture : MPG
        Object-pose mixture ``T_cam_obj``.
    q_gt, t_gt : (m, 4), (m, 3)
        GT poses (wxyz, metres); a single pose may be given as ``(4,)``, ``(3,)``.
    levels : sequence of float
        Nominal probabilities α in (0, 1).
    n_samples : int
        Number of samples drawn to estimate the HDR thresholds.
    rng : numpy.random.Generator
        Source of the samples (required: results must be reproducible).
    R_sym, t_sym : optional
        Symmetries (the symmetrized density is used, see the module docstring).

    Returns
    -------
    inside : (m, L) bool
    log_density_gt : (m,)
        ``log p̄`` at the GT poses.
    log_thresholds : (L,)
        Estimated ``log c_α``.
    mass_gt : (m,)
        Fraction of samples denser than the GT (ties with the GT's density counted with a
        uniform random weight): the probability mass of the smallest HDR that contains it,
        uniform on [0, 1] for a calibrated mixture; inside the α-HDR ≈ ``mass_gt < α``.
    """
    if rng is None:
        raise ValueError("hdr_coverage needs an explicit numpy.random.Generator")
    levels = np.asarray(levels, dtype=float).reshape(-1)
    if np.any((levels <= 0) | (levels >= 1)):
        raise ValueError("levels must lie in (0, 1)")
    qs, ts, _ = mixture.sample(int(n_samples), rng)
    ld_s = symmetrized_log_pdf(mixture, qs, ts, R_sym, t_sym)
    ld_gt = symmetrized_log_pdf(mixture, q_gt, t_gt, R_sym, t_sym)
    # Zero-density samples (exactly 180° from a tangent point) sit at the bottom of the order;
    # a huge negative stand-in keeps the quantile's interpolation finite.
    thr = np.quantile(np.where(np.isfinite(ld_s), ld_s, -1e300), 1.0 - levels)
    inside = ld_gt[:, None] > thr[None, :]
    # Ties (flat regions such as the uniform component far from every Gaussian) are broken at
    # random, the randomized probability integral transform: uniform on [0, 1] when calibrated.
    greater = np.sum(ld_s[None, :] > ld_gt[:, None], axis=1)
    equal = np.sum(ld_s[None, :] == ld_gt[:, None], axis=1)
    mass = (greater + rng.random(len(ld_gt)) * equal) / len(ld_s)
    return inside, ld_gt, thr, mass


def calibration_curve(inside: np.ndarray, levels=NOMINAL_LEVELS) -> dict:
    """Empirical coverage per nominal level, with binomial standard errors.

    Parameters
    ----------
    inside : (n, L) bool
        HDR membership of ``n`` GT poses at the ``L`` levels (from :func:`hdr_coverage`).
    levels : (L,)
        The nominal levels α of the columns.

    Returns
    -------
    dict with ``nominal (L,)``, ``empirical (L,)`` (fraction inside; NaN when ``n == 0``; also
    under the key ``observed``, as :mod:`mpgpose.plots.evaluation` reads it),
    ``stderr (L,)`` (``sqrt(α(1−α)/n)``, the spread expected if calibrated) and ``n``.
    """
    inside = np.asarray(inside, dtype=bool)
    levels = np.asarray(levels, dtype=float)
    n = inside.shape[0]
    emp = inside.mean(axis=0) if n else np.full(levels.shape, np.nan)
    se = np.sqrt(levels * (1 - levels) / n) if n else np.full(levels.shape, np.nan)
    return {"nominal": levels, "empirical": emp, "observed": emp, "stderr": se, "n": int(n)}


__all__ = [
    "COVERAGE_LEVELS",
    "NOMINAL_LEVELS",
    "calibration_curve",
    "hdr_coverage",
    "nll",
    "symmetrized_log_pdf",
]
