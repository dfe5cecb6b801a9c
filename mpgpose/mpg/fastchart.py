"""Gibbs charts of :mod:`mpgpose.geometry.chart` for flat batches, in a few numpy calls each.

Fusion and re-centring call these on 1- and 2-row batches (the pipeline's fusions), where the
cost is the number of numpy calls, not the flops: the quaternion product ``p ⊗ q = L(p) q``
is one matmul with ``L(p)`` linear in ``p`` (built from a constant ``(4, 16)`` tensor), and
``[e]×`` is one matmul with a constant ``(3, 9)`` tensor. Same conventions as
:mod:`mpgpose.geometry` (Hamilton, scalar first; ``x_p(q) = vec(p* q) / scal(p* q)``).
"""

from __future__ import annotations

import numpy as np

from ..geometry import qconj, qmul, skew

_B4 = np.eye(4)
#: ``(p @ LEFT).reshape(-1, 4, 4)`` is ``L(p)``: ``p ⊗ q = L(p) q``.
LEFT = np.stack([qmul(_B4[k], _B4).T for k in range(4)]).reshape(4, 16)
#: ``(p @ CONJ_LEFT).reshape(-1, 4, 4)`` is ``L(p*)``: ``p* ⊗ q = L(p*) q``.
CONJ_LEFT = np.stack([qmul(qconj(_B4[k]), _B4).T for k in range(4)]).reshape(4, 16)
#: ``(e @ SKEW).reshape(..., 3, 3)`` is ``[e]×``.
SKEW = skew(np.eye(3)).reshape(3, 9)


def skew_fast(e: np.ndarray) -> np.ndarray:
    """``[e]×`` for ``e (..., 3)`` -> ``(..., 3, 3)``."""
    return (e @ SKEW).reshape(e.shape + (3,))


def to_chart_fast(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Gibbs coordinates ``x_p(q)`` for ``p, q (P,4)`` -> ``(P,3)`` (inf exactly 180° away)."""
    u = ((p @ CONJ_LEFT).reshape(-1, 4, 4) @ q[:, :, None])[:, :, 0]
    return u[:, 1:] / u[:, :1]


def from_chart_fast(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``p ⊗ (1, x) / sqrt(1 + |x|²)`` for ``p (P,4)``, ``x (P,3)``; sign follows ``p``."""
    lp = (p @ LEFT).reshape(-1, 4, 4)
    q = lp[:, :, 0] + (lp[:, :, 1:] @ x[:, :, None])[:, :, 0]
    return q / np.sqrt(1.0 + (x * x).sum(axis=1))[:, None]
