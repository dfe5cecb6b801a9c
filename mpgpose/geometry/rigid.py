"""Rigid poses ``(q, t)``: composition and inverse (``p_ref = R(q) p_obj + t``)."""

from __future__ import annotations

import numpy as np

from .quaternion import qconj, qmul, rotate


def compose_qt(
    q1: np.ndarray, t1: np.ndarray, q2: np.ndarray, t2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(q1, t1) ∘ (q2, t2) = (q1 q2, R(q1) t2 + t1)``; broadcasts over leading axes."""
    return qmul(q1, q2), rotate(q1, t2) + np.asarray(t1, dtype=float)


def inverse_qt(q: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse pose ``(q*, -R(q)ᵀ t)`` of unit quaternions."""
    qc = qconj(q)
    return qc, -rotate(qc, t)
