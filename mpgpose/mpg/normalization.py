"""Normalizer of projected Gaussians.

A projected Gaussian with rotation mean ``μ_r`` and rotation covariance ``Σ_rr`` (Gibbs chart) has

    Z = E_{x ~ N(μ_r, Σ_rr)} [ (1 + |x|²)⁻² ],

the probability mass that the measure ``dS = (1+|x|²)⁻² d³x`` gives the Gaussian. With the
exponential sum ``(1+r²)⁻² ≈ Σ_i a_i exp(−b_i r²)`` each term has the closed form

    I_i = a_i det(I₃ + 2 b_i Σ_rr)^(−1/2) exp(−½ μ_rᵀ (Σ_rr + I/(2 b_i))⁻¹ μ_r),   Z ≈ Σ_i I_i.

(The seed paper prints ``(2π)³ / det(2bR + Σ⁻¹)``: the determinant belongs under a square root and
the Gaussian's own normalization must be included.) Every term costs a few scalar flops once the
invariants of ``Σ_rr`` are known (see :func:`log_normalizer_terms`).

Which coefficient set is used is a setting: :func:`set_coefficients` (a name under
``mpgpose/mpg/coefficients/`` or a YAML path), or the environment variable
``MPGPOSE_NORMALIZER``; the default set ``"default"`` (a sinc quadrature rule) gives Z to far
better than 1e-6 relative.
An exact reference for tests, :func:`normalizer_quadrature`, uses
``(1+u)⁻² = ∫₀^∞ s e^(−s) e^(−s u) ds`` and ``scipy.integrate.quad``.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import ValidationError
from ..linalg import det_nan, logsumexp

_ACTIVE: tuple[np.ndarray, np.ndarray] | None = None


def set_coefficients(name_or_path: str = "default") -> None:
    """Choose the exponential-sum coefficients used by :func:`normalizer` from now on.

    Parameters
    ----------
    name_or_path
        A set name under ``mpgpose/mpg/coefficients/`` (``default``, ``minimax2``, ``minimax4``,
        ``minimax6``, ...) or a path to a YAML file written by ``mpgpose fit-approx``.
    """
    global _ACTIVE
    from .expfit import load_coefficients

    fit = load_coefficients(name_or_path)
    _ACTIVE = (np.asarray(fit.a, dtype=float), np.asarray(fit.b, dtype=float))


def active_coefficients() -> tuple[np.ndarray, np.ndarray]:
    """The coefficients ``(a (n,), b (n,))`` in use (loaded on first use)."""
    if _ACTIVE is None:
        set_coefficients(os.environ.get("MPGPOSE_NORMALIZER", "default"))
    assert _ACTIVE is not None
    return _ACTIVE


def log_normalizer_terms(
    mean_r: np.ndarray, cov_rr: np.ndarray, coefficients: tuple | None = None
) -> np.ndarray:
    """Per-term log masses ``log I_i``; ``(K,3), (K,3,3) -> (K, n_terms)``.

    No eigen-decomposition or inverse per term: with the invariants of ``Σ`` (``c1 = tr Σ``,
    ``c2`` = sum of principal 2×2 minors, ``c3 = det Σ``) and ``a_k = μᵀ Σ^k μ``,
    ``det(I + 2bΣ) = (2b)³ det M`` for ``M = Σ + sI``, ``s = 1/(2b)``, and by Cayley–Hamilton
    ``μᵀ M⁻¹ μ = (|Mμ|² − tr(M) μᵀMμ + c2(M)|μ|²) / det M = (e0 + s e1 + s² a_0) / det M`` with
    ``e0 = a_2 − c1 a_1 + c2 a_0`` and ``e1 = c1 a_0 − a_1``. All per-term work is scalar.
    """
    co = active_coefficients() if coefficients is None else coefficients
    return _terms(np.asarray(mean_r, dtype=float), np.asarray(cov_rr, dtype=float), co)[0]


def _terms(mu: np.ndarray, S: np.ndarray, coefficients: tuple) -> tuple[np.ndarray, np.ndarray]:
    """:func:`log_normalizer_terms` for float arrays, and the reach ``tr Σ + |μ|²`` ``(K,)``.

    In as few numpy calls as the maths allows (the fusions of the pipeline call it on one to
    three rows, where each call costs more than the flops): both polynomials in ``s`` (``det
    M = c3 + c2 s + c1 s² + s³`` and the numerator) are one matmul with the powers of ``s``.
    """
    const, powers = _term_constants(coefficients)
    V = np.empty((len(mu), 2, 3))
    V[:, 0] = mu
    V[:, 1] = (S @ mu[:, :, None])[:, :, 0]
    G = V @ V.swapaxes(1, 2)  # [[a0, a1], [a1, a2]]
    a0, a1, a2 = G[:, 0, 0], G[:, 0, 1], G[:, 1, 1]
    c1 = S[:, 0, 0] + S[:, 1, 1] + S[:, 2, 2]
    c2 = 0.5 * (c1 * c1 - (S * S.swapaxes(1, 2)).sum(axis=(1, 2)))  # ½ (tr² Σ − tr Σ²)
    coef = np.empty((len(mu), 2, 4))
    coef[:, 0, 0], coef[:, 0, 1], coef[:, 0, 2], coef[:, 0, 3] = det_nan(S), c2, c1, 1.0
    # Numerator of μᵀ M⁻¹ μ: e0 + s e1 + s² a0 with e0 = a2 − c1 a1 + c2 a0, e1 = c1 a0 − a1
    coef[:, 1, 0], coef[:, 1, 1], coef[:, 1, 2] = a2 - c1 * a1 + c2 * a0, c1 * a0 - a1, a0
    coef[:, 1, 3] = 0.0
    poly = coef @ powers  # (K, 2, n): det M and the numerator at every s
    det_m = poly[:, 0]
    return const - 0.5 * (np.log(det_m) + poly[:, 1] / det_m), c1 + a0


_CONSTANTS: dict = {}


def _term_constants(coefficients: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``log a_i − 1.5 log(2 b_i)`` ``(1, n)`` and the powers ``s_i^k``, ``k = 0…3``, of ``s_i
    = 1/(2 b_i)`` ``(4, n)``, per coefficient set (cached by identity: the sets are
    module-level arrays, reused for every call)."""
    key = id(coefficients[0]), id(coefficients[1])
    hit = _CONSTANTS.get(key)
    if hit is None or hit[0] is not coefficients[0] or hit[1] is not coefficients[1]:
        a = np.asarray(coefficients[0], dtype=float)[None, :]
        b = np.asarray(coefficients[1], dtype=float)[None, :]
        s = 0.5 / b[0]
        powers = np.stack([np.ones_like(s), s, s * s, s**3])  # (4, n)
        hit = (coefficients[0], coefficients[1], np.log(a) - 1.5 * np.log(2.0 * b), powers)
        if len(_CONSTANTS) > 16:  # sets passed by value, one per call: do not grow without end
            _CONSTANTS.clear()
        _CONSTANTS[key] = hit
    return hit[2], hit[3]


# Wide or far-out components (tr Σ_rr + |μ_r|² above this) reach |x| where the rule's smallest
# b no longer resolves (1+r²)⁻² (the default rule ends at b = 1.7e-5: Z off by -4.3e-6 at Gibbs
# σ 30, -1.2e-4 at 100, -2.9e-3 at 1000, -1.5e-6 for a 1° PG 170° from its tangent point);
# they get the rule's continuation down to b = 1e-12 as well.
_WIDE_TRACE = 3.0
_CHUNK = 4096  # rows per pass of log_normalizer (its term tables: 4096 × 2 × n floats)
_TAIL_B_MIN = 1e-12
_TAILS: dict = {}


def _tail_terms(coefficients: tuple) -> tuple | None:
    """Continuation below its smallest ``b`` of a trapezoid rule in ``log b``, else ``None``.

    ``(1+r²)⁻² = ∫ s² e^(−s) e^(−s r²) d(log s)``: a trapezoid rule of step ``h`` has
    ``a_i = h b_i² e^(−b_i)``, and its terms below ``b_min`` are the same formula on the same
    grid (the terms are disjoint, so adding them to the sum is exact). Fitted (minimax) sets
    are not such rules and get no continuation.
    """
    a, b = (np.asarray(c, dtype=float) for c in coefficients)
    key = (a.tobytes(), b.tobytes())
    if key not in _TAILS:
        o = np.argsort(b)
        a, b = a[o], b[o]
        tail = None
        if b.size > 2:
            h = np.log(b[1] / b[0])
            rule = np.allclose(np.diff(np.log(b)), h, rtol=1e-9) and np.allclose(
                a, h * b**2 * np.exp(-b), rtol=1e-6
            )
            if rule and b[0] > _TAIL_B_MIN:
                n = int(np.ceil(np.log(b[0] / _TAIL_B_MIN) / h))
                bt = b[0] * np.exp(-h * np.arange(n, 0, -1))
                tail = (h * bt**2 * np.exp(-bt), bt)
        _TAILS[key] = tail
    return _TAILS[key]


def log_normalizer(
    mean_r: np.ndarray, cov_rr: np.ndarray, coefficients: tuple | None = None
) -> np.ndarray:
    """``log Z`` for a batch of rotation means ``(K,3)`` and covariances ``(K,3,3)`` -> ``(K,)``.

    Components with ``tr Σ_rr + |μ_r|² > 3`` also get the rule's continuation to small ``b``
    (:func:`_tail_terms`): Z within 1e-8 relative up to Gibbs σ 1e4 with the default rule.
    """
    co = active_coefficients() if coefficients is None else coefficients
    mean_r = np.asarray(mean_r, dtype=float)
    cov_rr = np.asarray(cov_rr, dtype=float)
    if len(mean_r) > _CHUNK:  # passes whose (K, n) term tables stay in cache
        return np.concatenate([log_normalizer(mean_r[s : s + _CHUNK], cov_rr[s : s + _CHUNK], co)
                               for s in range(0, len(mean_r), _CHUNK)])  # fmt: skip
    terms, reach = _terms(mean_r, cov_rr, co)
    # the terms are finite for any finite PD input: log Σ exp without logsumexp's guards
    top = terms.max(axis=1)
    out = np.log(np.exp(terms - top[:, None]).sum(axis=1)) + top
    # E|x|² = tr Σ + |μ|²: wide, or far from the tangent point (a mean 170° away has |μ| = 11).
    wide = reach > _WIDE_TRACE
    if wide.any():
        tail = _tail_terms(co)
        if tail is not None:
            extra = logsumexp(_terms(mean_r[wide], cov_rr[wide], tail)[0], axis=-1)
            out[wide] = np.logaddexp(out[wide], extra)
    return out


def normalizer(
    mean_r: np.ndarray, cov_rr: np.ndarray, coefficients: tuple | None = None
) -> np.ndarray:
    """Normalizer ``Z`` of projected Gaussians: ``(K,3), (K,3,3) -> (K,)``.

    Parameters
    ----------
    mean_r
        Rotation part of the means (Gibbs coordinates in each component's own chart).
    cov_rr
        Rotation blocks of the covariances (a parameter, not the covariance of ``x``).
    coefficients
        ``(a, b)`` of an exponential sum; default: the active set (:func:`set_coefficients`).

    Raises
    ------
    ValidationError
        If the shapes do not fit or a mean / covariance is not finite, symmetric or positive
        definite (the internal :func:`log_normalizer` is not checked: it is on the hot path).
    """
    try:
        mean_r = np.asarray(mean_r, dtype=float)
        cov_rr = np.asarray(cov_rr, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError("expected numbers", field="mean_r / cov_rr") from exc
    single = mean_r.ndim == 1
    if mean_r.size % 3 or cov_rr.size != 3 * mean_r.size:
        raise ValidationError(
            f"expected mean_r (K,3) and cov_rr (K,3,3), got {mean_r.shape} and {cov_rr.shape}",
            field="cov_rr",
        )
    mean_r, cov_rr = mean_r.reshape(-1, 3), cov_rr.reshape(-1, 3, 3)
    for name, arr in (("mean_r", mean_r), ("cov_rr", cov_rr)):
        bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1)
        if bad.any():
            raise ValidationError("contains NaN or infinity", field=f"{name}[{np.argmax(bad)}]")
    scale = np.maximum(np.abs(cov_rr).reshape(len(cov_rr), -1).max(axis=1, initial=0.0), 1e-300)
    asym = np.abs(cov_rr - np.swapaxes(cov_rr, 1, 2)).reshape(len(cov_rr), -1).max(axis=1)
    bad = asym > 1e-9 * scale
    if bad.any():
        raise ValidationError("covariance must be symmetric", field=f"cov_rr[{np.argmax(bad)}]")
    eig = np.linalg.eigvalsh(cov_rr)[:, 0] if len(cov_rr) else np.zeros(0)
    bad = ~(eig > 1e-14 * scale)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValidationError(
            f"covariance must be positive definite (smallest eigenvalue {eig[k]:.3g})",
            field=f"cov_rr[{k}]",
        )
    z = np.exp(log_normalizer(mean_r, cov_rr, coefficients))
    return z[0] if single else z


def normalizer_quadrature(mean_r: np.ndarray, cov_rr: np.ndarray) -> float:
    """Exact ``Z`` of one component by adaptive quadrature (reference for tests; slow).

    Uses ``Z = ∫₀^∞ s e^(−s) E[e^(−s|x|²)] ds`` with the Gaussian Laplace transform
    ``E[e^(−s|x|²)] = det(I + 2sΣ)^(−1/2) exp(−s μᵀ (I + 2sΣ)⁻¹ μ)``.
    """
    # scipy.integrate costs ~0.2 s to import; only this reference needs it, not `import mpgpose`.
    from scipy import integrate

    mean_r = np.asarray(mean_r, dtype=float).reshape(3)
    lam, U = np.linalg.eigh(np.asarray(cov_rr, dtype=float).reshape(3, 3))
    nu2 = (U.T @ mean_r) ** 2

    def integrand(v: float) -> float:
        # Substitute s = e^v so the integrand is smooth on the real line.
        s = np.exp(v)
        op = 1.0 + 2.0 * s * lam
        return float(s * s * np.exp(-s - 0.5 * np.sum(np.log(op)) - s * np.sum(nu2 / op)))

    val, _ = integrate.quad(integrand, -40.0, 5.0, limit=500, epsabs=0.0, epsrel=1e-12)
    return val
