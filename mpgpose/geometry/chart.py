"""Tangent charts of SO(3) by Gibbs vectors, and chart changes.

Chart at tangent point ``p`` (unit quaternion): ``x_p(q) = vec(p* q) / scal(p* q)``, the Gibbs
vector of the relative rotation ``p⁻¹ q``, ``|x| = tan(θ/2)``. Inverse:
``q = p ⊗ (1, x) / sqrt(1 + |x|²)``. ``x_p(-q) = x_p(q)``, so no hemisphere bookkeeping is
needed; the chart is undefined only exactly 180° from ``p``. The invariant measure in a chart is
``dS = (1 + |x|²)⁻² d³x`` (SO(3) has volume π²).

Product of rotations with Gibbs vectors ``u`` then ``v`` (``(1,u) ⊗ (1,v)``) has Gibbs vector
``g(u, v) = (u + v + u × v) / (1 − u·v)``; the chart change from ``A`` to ``B`` is
``x_B = g(d, x_A)`` with ``d = x_B(p_A)``.
"""

from __future__ import annotations

import numpy as np

from ..linalg import cross
from .quaternion import qconj, qmul, skew


def to_chart(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Gibbs coordinates ``x_p(q)``: ``p (..., 4)``, ``q (..., 4)`` -> ``(..., 3)``."""
    r = qmul(qconj(p), q)
    return r[..., 1:] / r[..., :1]


def from_chart(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Unit quaternion ``p ⊗ (1, x) / sqrt(1+|x|²)`` for ``x (..., 3)``; sign follows ``p``."""
    x = np.asarray(x, dtype=float)
    one = np.ones(x.shape[:-1] + (1,))
    r = np.concatenate([one, x], axis=-1) / np.sqrt(1.0 + np.sum(x * x, axis=-1, keepdims=True))
    return qmul(p, r)


def gibbs_compose(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Gibbs vector of ``(1,u) ⊗ (1,v)``: ``(u + v + u×v) / (1 − u·v)``."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    den = 1.0 - np.sum(u * v, axis=-1, keepdims=True)
    return (u + v + cross(u, v)) / den


def gibbs_compose_jacobians(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``∂g/∂u`` and ``∂g/∂v`` of :func:`gibbs_compose`, each ``(..., 3, 3)``."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    u, v = np.broadcast_arrays(u, v)
    den = 1.0 - np.sum(u * v, axis=-1)[..., None, None]
    num = (u + v + cross(u, v))[..., :, None]
    eye = np.eye(3)
    # d(u×v)/du = -[v]×,  d(u×v)/dv = [u]×,  d(den)/du = -vᵀ,  d(den)/dv = -uᵀ.
    j_u = (eye - skew(v)) / den + num * v[..., None, :] / den**2
    j_v = (eye + skew(u)) / den + num * u[..., None, :] / den**2
    return j_u, j_v


def chart_change(d: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Coordinates in chart B of the point ``x`` of chart A, with ``d = x_B(p_A)``."""
    return gibbs_compose(d, x)


def chart_change_jacobian(d: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Jacobian ``∂x_B/∂x_A`` of :func:`chart_change` at ``x``; ``(..., 3, 3)``."""
    return gibbs_compose_jacobians(d, x)[1]


def gibbs_to_matrix(x: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation with Gibbs vector ``x (..., 3)``.

    ``R = I + 2 ([x]× + x xᵀ − |x|² I) / (1 + |x|²)`` (using ``[x]×² = x xᵀ − |x|² I``).
    """
    x = np.asarray(x, dtype=float)
    n2 = np.sum(x * x, axis=-1)[..., None, None]
    outer = x[..., :, None] * x[..., None, :]
    return np.eye(3) + 2.0 * (skew(x) + outer - n2 * np.eye(3)) / (1.0 + n2)


def gibbs_rotate(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(x) v = v + 2 (x×v + x×(x×v)) / (1+|x|²)`` without forming matrices; broadcasts."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    xv = cross(x, v)
    return v + 2.0 * (xv + cross(x, xv)) / (1.0 + np.sum(x * x, axis=-1, keepdims=True))
