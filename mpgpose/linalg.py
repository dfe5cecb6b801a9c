"""Batched small dense linear algebra (n ≤ 6) vectorized over the batch axis.

Inputs are ``(P, n, n)`` symmetric positive-definite where stated. :func:`cholesky` uses
LAPACK (the gufunc behind ``numpy.linalg``) and gives NaN rows for matrices that are not
positive definite instead of failing the batch. The triangular
solves use ``numpy.linalg.solve`` for small batches (its per-call overhead is lowest there)
and a column loop over the batch for large ones (one LAPACK call per matrix dominates there).
"""

from __future__ import annotations

import numpy as np

_SMALL_BATCH = 256  # below this, numpy.linalg.solve beats the column loop (benchmarked)

# The gufuncs behind numpy.linalg: one LAPACK call per batch and a NaN result for each matrix
# that fails (not PD, singular), without numpy.linalg's checks and its raise-on-failure error
# state (~40 µs per call, as much as the work on the 1- and 2-pair batches of the pipeline).
try:
    from numpy.linalg import _umath_linalg as _gufuncs
except ImportError:  # pragma: no cover - numpy without it: the public functions below
    _gufuncs = None


def cholesky(A: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of SPD matrices ``(P,n,n)``; NaN rows where not positive definite."""
    A = np.asarray(A, dtype=float)
    if _gufuncs is not None and A.ndim >= 2:
        with np.errstate(invalid="ignore"):
            return cholesky_nan(A)
    try:
        return np.linalg.cholesky(A)
    except np.linalg.LinAlgError:  # some matrix is not PD: factor column by column, NaN there
        return _cholesky_columns(A)


def cholesky_nan(A: np.ndarray) -> np.ndarray:
    """:func:`cholesky` for float arrays ``(P,n,n)``, a NaN factor where not positive definite.

    The bare LAPACK gufunc: call it under ``np.errstate(invalid="ignore")`` (a failed matrix
    otherwise gives a RuntimeWarning).
    """
    if _gufuncs is None:  # pragma: no cover
        try:
            return np.linalg.cholesky(A)
        except np.linalg.LinAlgError:
            return _cholesky_columns(A)
    return _gufuncs.cholesky_lo(A, signature="d->d")


def inv_nan(A: np.ndarray) -> np.ndarray:
    """Inverses of float matrices ``(P,n,n)``, NaN where singular; see :func:`cholesky_nan`."""
    if _gufuncs is None:  # pragma: no cover
        out = np.full(A.shape, np.nan)
        for i, a in enumerate(A):
            try:
                out[i] = np.linalg.inv(a)
            except np.linalg.LinAlgError:
                pass
        return out
    return _gufuncs.inv(A, signature="d->d")


def det_nan(A: np.ndarray) -> np.ndarray:
    """Determinants of float matrices ``(P,n,n)`` (LU, one LAPACK call per batch); see
    :func:`cholesky_nan`."""
    if _gufuncs is None:  # pragma: no cover
        return np.linalg.det(A)
    return _gufuncs.det(A, signature="d->d")


# From this many matrices on, the closed forms below (a few elementwise passes and matmuls over
# the batch) beat one LAPACK call per matrix (4096 6×6 inverses: 1.4 vs 2.9 ms; 65,536: 50 vs
# 230 ms); below it the single gufunc call is cheaper than their ~25 numpy calls.
CLOSED_FORM_MIN = 64


def inv_det(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses and determinants of float matrices ``(P,n,n)``: LAPACK for small batches, for
    ``n`` = 3 or 6 from :data:`CLOSED_FORM_MIN` on the adjugate (3×3) and 3×3 blocks with their
    Schur complement (6×6, no pivoting: meant for symmetric positive-definite matrices, where
    block elimination is as stable as Cholesky). inf/NaN where singular."""
    n = A.shape[-1]
    if A.shape[0] < CLOSED_FORM_MIN or n not in (3, 6) or A.ndim != 3:
        return inv_nan(A), det_nan(A)
    if n == 3:
        return _inv3_det(A)
    Ai, det_a = _inv3_det(A[:, :3, :3])
    AiB = Ai @ A[:, :3, 3:]
    CAi = A[:, 3:, :3] @ Ai
    Si, det_s = _inv3_det(A[:, 3:, 3:] - A[:, 3:, :3] @ AiB)
    out = np.empty(A.shape)
    out[:, 3:, 3:] = Si
    out[:, :3, 3:] = -(AiB @ Si)
    out[:, 3:, :3] = -(Si @ CAi)
    out[:, :3, :3] = Ai - out[:, :3, 3:] @ CAi
    return out, det_a * det_s


def inv_logdet_pd(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses and ``log det`` of symmetric 3×3 matrices ``(P,3,3)``; the log determinant is
    NaN where a matrix is not positive definite (Cholesky for small batches, Sylvester's
    leading minors from :data:`CLOSED_FORM_MIN` on)."""
    if A.shape[0] < CLOSED_FORM_MIN or A.shape[-1] != 3:
        L = cholesky_nan(A)  # NaN where not positive definite
        return inv_nan(A), 2.0 * np.log(L.diagonal(axis1=-2, axis2=-1)).sum(axis=-1)
    inv, det = _inv3_det(A)
    a00 = A[:, 0, 0]
    pd = (a00 > 0) & (a00 * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0] > 0) & (det > 0)
    return inv, np.where(pd, np.log(np.where(pd, det, 1.0)), np.nan)


def _inv3_det(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`inv3` and :func:`det3` together (the adjugate's columns are cross products of
    the rows; the determinant is one of them dotted with the remaining row)."""
    a, b, c = M[:, 0], M[:, 1], M[:, 2]
    adj = np.empty(M.shape)
    adj[:, :, 0], adj[:, :, 1], adj[:, :, 2] = cross(b, c), cross(c, a), cross(a, b)
    det = (a * adj[:, :, 0]).sum(axis=-1)
    return adj / det[:, None, None], det


def _cholesky_columns(A: np.ndarray) -> np.ndarray:
    n = A.shape[-1]
    L = np.zeros_like(A)
    for j in range(n):
        s = A[:, j, j] - np.sum(L[:, j, :j] ** 2, axis=-1)
        with np.errstate(invalid="ignore"):
            d = np.sqrt(s)
        L[:, j, j] = d
        if j + 1 < n:
            L[:, j + 1 :, j] = (
                A[:, j + 1 :, j] - np.einsum("pik,pk->pi", L[:, j + 1 :, :j], L[:, j, :j])
            ) / d[:, None]
    return L


def _solve_triangular(L: np.ndarray, B: np.ndarray, transpose: bool) -> np.ndarray:
    """Solve ``T X = B`` with ``T = L`` (lower) or ``T = Lᵀ`` (upper); see the module docstring."""
    vec = B.ndim == 2
    B = B[..., None] if vec else B
    T = np.swapaxes(L, -1, -2) if transpose else L
    shape = np.broadcast_shapes(B.shape, L.shape[:-1] + (B.shape[-1],))
    if L.shape[0] < _SMALL_BATCH and np.all(np.isfinite(L)):
        try:
            X = np.linalg.solve(T, np.broadcast_to(B, shape))
            return X[..., 0] if vec else X
        except np.linalg.LinAlgError:  # a zero pivot: the loop below gives inf/NaN there
            pass
    n = L.shape[-1]
    X = np.empty(shape)
    # substitution row by row: forward for lower T, backward for upper T
    for i in range(n - 1, -1, -1) if transpose else range(n):
        known = slice(i + 1, None) if transpose else slice(0, i)
        X[:, i] = (B[:, i] - np.einsum("pk,pkm->pm", T[:, i, known], X[:, known])) / T[
            :, i, i, None
        ]
    return X[..., 0] if vec else X


def solve_lower(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``L X = B`` for lower-triangular ``L (P,n,n)``, ``B (P,n)`` or ``(P,n,m)``."""
    return _solve_triangular(L, B, transpose=False)


def solve_upper_t(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``Lᵀ X = B`` for lower-triangular ``L``."""
    return _solve_triangular(L, B, transpose=True)


def cho_solve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``A X = B`` given ``A = L Lᵀ``."""
    return solve_upper_t(L, solve_lower(L, B))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` over the last axis (length 3), broadcasting; same result as ``np.cross``.

    ``np.cross`` re-arranges axes on every call, which dominates on the small arrays of a
    fusion step; this is plain elementwise arithmetic.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    c0 = a1 * b2 - a2 * b1
    out = np.empty(c0.shape + (3,))  # (np.stack costs more than the arithmetic here)
    out[..., 0] = c0
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def inv3(M: np.ndarray) -> np.ndarray:
    """Inverse of 3×3 matrices ``(P,3,3)`` by the adjugate (its rows are cross products)."""
    a, b, c = M[:, 0], M[:, 1], M[:, 2]
    bc, ca, ab = cross(b, c), cross(c, a), cross(a, b)
    det = np.sum(a * bc, axis=-1)
    return np.stack([bc, ca, ab], axis=-1) / det[:, None, None]


def det3(M: np.ndarray) -> np.ndarray:
    """Determinants of 3×3 matrices ``(P,3,3)``."""
    return np.sum(M[:, 0] * cross(M[:, 1], M[:, 2]), axis=-1)


def logsumexp(a: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """``log Σ exp(a)`` over ``axis`` (all elements when None), stable; ``-inf`` for empty or
    all ``-inf`` slices. Same values as :func:`scipy.special.logsumexp` without its overhead
    (about 7x faster on the small arrays of one fusion step)."""
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return -np.inf if axis is None else np.full(np.delete(a.shape, axis), -np.inf)
    m = a.max(axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    s = np.exp(a - m).sum(axis=axis, keepdims=True)
    # log 0 = -inf without a divide warning (and without an error-state context: its cost
    # is that of the whole sum on these arrays)
    out = np.log(s, out=np.full(s.shape, -np.inf), where=s != 0) + m
    return float(out.reshape(())) if axis is None else out.squeeze(axis=axis)
