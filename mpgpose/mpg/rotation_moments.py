"""Quaternion second moments of projected Gaussians, exact under composition.

For the rotation part of a projected Gaussian (Gibbs mean ``μ``, covariance ``Σ``) write the
rotation relative to the tangent point as the unit quaternion ``r = (1, x) / sqrt(1 + |x|²)``.
Its second moment ``M = E[r rᵀ]`` (4×4, trace 1, the same for ``r`` and ``−r``) is

    M = E_N[(1, x)(1, x)ᵀ (1 + |x|²)⁻³] / E_N[(1 + |x|²)⁻²],

expectations under the Gaussian ``N(μ, Σ)``, the Haar factor ``(1+|x|²)⁻²`` included. Unlike
the Gibbs covariance, ``M`` composes exactly: for independent ``r_1, r_2`` the product
``r = r_1 ⊗ r_2 = L(r_1) r_2`` has ``E[r rᵀ] = Σ_kl M_1[k,l] E_k M_2 E_lᵀ`` (``L(r) = Σ_k r_k E_k``
the left-multiplication matrix), with no approximation. Composition then fits the PG whose
``M`` equals the composed one (:func:`fit_to_moment`), which replaces the first-order sum of
the Gibbs covariances (rms angle 14 % short at 45° per axis on both sides).

``(1+u)⁻³ = ½ ∫₀^∞ s² e^(−s) e^(−s u) ds`` is written as an exponential sum (the trapezoid rule
in ``log s``, as the normalizer's default rule), so every Gaussian expectation is closed form:
``E_N[(1,x)(1,x)ᵀ e^(−b|x|²)] = c_b [1, m_bᵀ; m_b, S_b + m_b m_bᵀ]`` with
``S_b = (Σ⁻¹ + 2b I)⁻¹``, ``m_b = S_b Σ⁻¹ μ``.
"""

from __future__ import annotations

import numpy as np

# Trapezoid rule in v = log s of (1+u)^-3 = ½ ∫ s³ e^(-s) e^(-s u) dv. Step 0.5 and nodes from
# e^-14 to e^3.5: relative error below 4e-6 for u in [0, 1e4] (tests/test_composition_wide.py),
# far below what a moment fit needs (e^-10 left 5e-3 at u = 1e4); 36 terms.
_H = 0.5
_B = np.exp(np.arange(-14.0, 3.5 + 1e-9, _H))
_LOG_A = np.log(0.5 * _H) + 3.0 * np.log(_B) - _B

# Left multiplication: (a ⊗ b) = L(a) b with L(a) = Σ_k a_k E_k (Hamilton, wxyz).
_E = np.zeros((4, 4, 4))
_E[0] = np.eye(4)
_E[1] = [[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 0, -1], [0, 0, 1, 0]]
_E[2] = [[0, 0, -1, 0], [0, 0, 0, 1], [1, 0, 0, 0], [0, -1, 0, 0]]
_E[3] = [[0, 0, 0, -1], [0, 0, -1, 0], [0, 1, 0, 0], [1, 0, 0, 0]]


def weighted_moments(mean_r: np.ndarray, cov_rr: np.ndarray, pull: bool = False):
    """``E_N[(1,x)(1,x)ᵀ (1+|x|²)⁻³]`` up to a positive factor per component: ``(K,4,4)``.

    Parameters
    ----------
    mean_r, cov_rr
        ``(K,3)``, ``(K,3,3)``: Gibbs mean and covariance (positive semi-definite; an exactly
        known rotation, ``Σ = 0``, is allowed).

    Returns
    -------
    (K,4,4)
        Scaled so that entry ``[0,0]`` is 1: ``[[1, m̄ᵀ], [m̄, S̄ + ...]]``, the moments of
        ``(1, x)`` under the weight ``(1+|x|²)⁻³`` relative to the Gaussian.
    """
    lam, U = np.linalg.eigh(cov_rr)
    lam = np.maximum(lam, 0.0)
    nu = np.einsum("kji,kj->ki", U, mean_r)  # mean in the eigenbasis
    d = 1.0 + 2.0 * _B[None, :, None] * lam[:, None, :]  # (K,n,3)
    inv_d = 1.0 / d
    log_c = _LOG_A[None, :] - 0.5 * np.log(np.prod(d, axis=2))
    log_c = log_c - ((inv_d * _B[None, :, None]) @ (nu * nu)[:, :, None])[:, :, 0]
    w = np.exp(log_c - np.max(log_c, axis=1, keepdims=True))
    w = w / np.sum(w, axis=1, keepdims=True)  # (K,n) term weights
    # Term k has mean ν/d_k and covariance diag(λ/d_k) in the eigenbasis: the sums over terms
    # are two small batched products, s1 = Σ w/d and G = Σ w/(d dᵀ).
    s1 = (w[:, None, :] @ inv_d)[:, 0, :]  # (K,3)
    G = np.swapaxes(inv_d * w[:, :, None], 1, 2) @ inv_d  # (K,3,3)
    m1 = nu * s1
    m2 = G * nu[:, :, None] * nu[:, None, :] + (lam * s1)[:, :, None] * np.eye(3)
    out = np.empty((len(lam), 4, 4))
    out[:, 0, 0] = 1.0
    out[:, 1:, 0] = out[:, 0, 1:] = np.einsum("kij,kj->ki", U, m1)
    out[:, 1:, 1:] = U @ m2 @ np.swapaxes(U, 1, 2)
    if pull:
        # The weighted mean is K μ with K = U diag(s1) Uᵀ (each term's mean is (I + 2bΣ)⁻¹ μ).
        return out, (U / s1[:, None, :]) @ np.swapaxes(U, 1, 2)
    return out


def quaternion_moment(mean_r: np.ndarray, cov_rr: np.ndarray) -> np.ndarray:
    """``E[r rᵀ]`` ``(K,4,4)`` of the PG's relative rotation quaternion (trace 1)."""
    raw = weighted_moments(mean_r, cov_rr)
    # tr raw ∝ E_N[(1+|x|²)(1+|x|²)⁻³] = E_N[(1+|x|²)⁻²], the PG normalizer.
    return raw / np.trace(raw, axis1=1, axis2=2)[:, None, None]


def compose_moments(M1: np.ndarray, M2: np.ndarray) -> np.ndarray:
    """``E[(r_1 ⊗ r_2)(r_1 ⊗ r_2)ᵀ]`` for independent ``r_1, r_2``: ``(P,4,4)`` each, exact."""
    return np.einsum("pkl,kab,pbc,ldc->pad", M1, _E, M2, _E, optimize=True)


def _mean_and_spread(N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean ``(P,3)`` and covariance ``(P,3,3)`` of ``x`` from a ``[0,0]``-scaled ``N``."""
    m = N[:, 1:, 0] / N[:, :1, 0]
    C = N[:, 1:, 1:] / N[:, :1, :1] - m[:, :, None] * m[:, None, :]
    return m, C


def fit_to_moment(
    M: np.ndarray, mean0: np.ndarray, cov0: np.ndarray, iterations: int = 40, tol: float = 1e-5
) -> tuple[np.ndarray, np.ndarray]:
    """Gibbs mean and covariance of the PG whose quaternion second moment is ``M``.

    Parameters
    ----------
    M
        ``(P,4,4)`` target ``E[r rᵀ]`` in the chart of the result.
    mean0, cov0
        ``(P,3)``, ``(P,3,3)``: the start (the first-order composition).

    Returns
    -------
    mean, cov
        ``(P,3)``, ``(P,3,3)``. The moments matched are the mean and covariance of ``x`` under
        the weight ``1/(1+|x|²)`` (``M`` scaled by ``1/M[0,0]``), nine numbers for nine
        unknowns. Converges geometrically; 1e-6 in ``M`` within ~10 iterations at 45° per axis
        on both sides.
    """
    target_m, target_C = _mean_and_spread(M)
    root_t = sqrtm(target_C)
    mean, cov = mean0.copy(), cov0.copy()
    scale = np.maximum(np.trace(target_C, axis1=1, axis2=2), 1e-300)
    todo = np.arange(len(M))  # pairs not converged yet: only they are iterated
    for _ in range(iterations):
        N, K_inv = weighted_moments(mean[todo], cov[todo], pull=True)
        m, C = _mean_and_spread(N)
        dm, dC = target_m[todo] - m, target_C[todo] - C
        err = np.max(np.abs(dC).reshape(len(C), -1), axis=1) + np.max(np.abs(dm), axis=1)
        done = err <= tol * scale[todo]
        todo, m, C, K_inv = todo[~done], m[~done], C[~done], K_inv[~done]
        if not len(todo):
            break
        # Multiplicative in the covariance (exact where C(Σ) ∝ Σ, close to it here): Σ <- X Σ Xᵀ
        # with X = C*^½ C^-½, which keeps Σ positive definite. The mean solves m* = K μ with
        # the current pull-in K (exact where K does not change with μ).
        X = root_t[todo] @ np.linalg.inv(sqrtm(C))
        mean[todo] = np.einsum("pij,pj->pi", K_inv, target_m[todo])
        c = X @ cov[todo] @ np.swapaxes(X, 1, 2)
        cov[todo] = 0.5 * (c + np.swapaxes(c, 1, 2))
    return mean, cov


def sqrtm(S: np.ndarray) -> np.ndarray:
    """Symmetric square root of positive semi-definite ``(P,3,3)``."""
    lam, U = np.linalg.eigh(S)
    return (U * np.sqrt(np.maximum(lam, 0.0))[:, None, :]) @ np.swapaxes(U, 1, 2)
