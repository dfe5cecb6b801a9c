"""Dual quaternions for rigid poses: ``σ = q + ε ½ t q`` (shape ``(..., 8)``, real part first).

Product of dual quaternions equals pose composition:
``σ(q1,t1) σ(q2,t2) = σ(q1 q2, R(q1) t2 + t1)``.
"""

from __future__ import annotations

import numpy as np

from .quaternion import qconj, qmul


def dq_from_qt(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Dual quaternion of pose ``(q (..., 4), t (..., 3))`` -> ``(..., 8)``."""
    q = np.asarray(q, dtype=float)
    t = np.asarray(t, dtype=float)
    tq = np.concatenate([np.zeros(t.shape[:-1] + (1,)), t], axis=-1)
    q, tq = np.broadcast_arrays(q, tq)
    return np.concatenate([q, 0.5 * qmul(tq, q)], axis=-1)


def dq_to_qt(dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose ``(q, t)`` of a unit dual quaternion ``(..., 8)``: ``t = 2 vec(dual ⊗ real*)``."""
    dq = np.asarray(dq, dtype=float)
    real = dq[..., :4]
    dual = dq[..., 4:]
    t = 2.0 * qmul(dual, qconj(real))[..., 1:]
    return real, t


def dq_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dual-quaternion product ``a b`` (``(..., 8)`` each)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ar, ad = a[..., :4], a[..., 4:]
    br, bd = b[..., :4], b[..., 4:]
    return np.concatenate([qmul(ar, br), qmul(ar, bd) + qmul(ad, br)], axis=-1)
