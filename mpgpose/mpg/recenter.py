"""Re-centering: move each component's tangent point onto its mean rotation.

For a component with tangent ``p`` and rotation mean ``μ_r``, the new tangent point is
``p' = p ⊗ (1, μ_r)/sqrt(1+|μ_r|²)``; the chart change ``x' = g(−μ_r, x)`` is linearized at
``x = μ_r`` (Jacobian ``J``), so ``Σ' = M Σ Mᵀ`` with ``M = blkdiag(J, I₃)`` and ``μ' = [0; μ_t]``.
The component keeps its weight (mass); its normalizer is recomputed.
"""

from __future__ import annotations

import numpy as np

from .fastchart import from_chart_fast, skew_fast

_I3 = np.eye(3)


def recenter_arrays(
    tangent: np.ndarray, mean: np.ndarray, cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Re-center batched components ``(K,4), (K,6), (K,6,6)``; returns the same shapes."""
    mu_r = mean[:, :3]
    new_tangent = from_chart_fast(tangent, mu_r)
    # ∂g(−μ, x)/∂x at x = μ: the numerator μ − μ − μ×μ vanishes, leaving (I − [μ]×)/(1+|μ|²)
    M = np.zeros_like(cov)
    M[:, :3, :3] = (_I3 - skew_fast(mu_r)) / (1.0 + (mu_r * mu_r).sum(axis=1))[:, None, None]
    M[:, 3:, 3:] = _I3
    new_cov = M @ cov @ M.swapaxes(1, 2)
    new_cov = 0.5 * (new_cov + new_cov.swapaxes(1, 2))
    new_mean = mean.copy()
    new_mean[:, :3] = 0.0
    return new_tangent, new_mean, new_cov


def recenter(m):
    """Return a copy of the mixture ``m`` with all components re-centred."""
    from .mixture import MPG

    if len(m) == 0:
        return m.copy()
    t, mu, c = recenter_arrays(m.tangent, m.mean, m.cov)
    return MPG(t, mu, c, m.log_weight.copy(), m.uniform_log_weight, m.box, dict(m.meta))
