"""Modes of a mixture: components that describe one pose, counted together.

A posterior often holds several components a fraction of a standard deviation apart (fusion
splits, merges that stopped just short of the merge distance). Each of them is the same answer;
reporting the heaviest one's weight alone as "the score" understates the mass of that answer.

The rule (one place, used for ``results.csv``'s score and pose, the evaluation's mode pose and
the plots' mode marker):

1. Every component ``k`` has a mean pose ``(q_k, t_k)``: ``q_k = from_chart(p_k, μ_k[:3])``
   (tangent point ⊗ mean offset), ``t_k = μ_k[3:]``.
2. Components are taken in order of decreasing weight (ties: lower index first). The heaviest
   component not yet assigned becomes a *seed*; every unassigned component ``j`` whose mean pose
   lies within Mahalanobis distance ``radius`` of the seed's mean, measured in the seed's chart
   with the seed's covariance,

       d²(j; s) = rᵀ Σ_s⁻¹ r,   r = [x_{p_s}(q_j) − μ_s[:3];  t_j − μ_s[3:]],

   joins the seed's mode (the seed itself has ``d = 0``). Repeat until every component has a mode.
3. A mode's mass is the sum of its members' weights (the uniform component belongs to no mode);
   its pose is its seed's mean pose (the heaviest member's; unchanged by members joining).
4. The chosen mode is the one of largest mass (ties: the earlier seed).

``radius = 2`` (:data:`MODE_RADIUS`): in 6-D, half the mass of a Gaussian lies beyond Mahalanobis
distance 2.31 from its mean (the median of a χ² with 6 degrees of freedom is 5.35), so a component
whose mean is within 2 of the seed's sits inside the seed's typical spread: the two describe one
pose. Components 180° apart (a symmetry flip) or several standard deviations apart stay separate
modes. The mixture itself is not changed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import from_chart, to_chart
from .mixture import MPG

#: Mahalanobis radius (in the seed's chart and covariance) within which components share a mode.
MODE_RADIUS = 2.0


@dataclass(frozen=True)
class Mode:
    """One mode of a mixture.

    Attributes
    ----------
    seed : int
        Index of the heaviest member component (its mean pose is the mode's pose).
    members : (n,) int
        Indices of the member components, the seed first, then by decreasing weight.
    mass : float
        Sum of the members' weights (weights normalized with the uniform component's).
    q : (4,)
        Mean rotation of the seed (unit quaternion, wxyz, ``qw >= 0``).
    t : (3,)
        Mean translation of the seed (metres, the mixture's reference frame).
    """

    seed: int
    members: np.ndarray
    mass: float
    q: np.ndarray
    t: np.ndarray


def mean_poses(m: MPG) -> tuple[np.ndarray, np.ndarray]:
    """Mean pose of every component: ``q (K,4)`` (unit, ``qw >= 0``), ``t (K,3)`` (metres)."""
    q = from_chart(m.tangent, m.mean[:, :3])
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return q, m.mean[:, 3:].copy()


def mixture_modes(m: MPG, radius: float = MODE_RADIUS, top: int | None = None) -> list[Mode]:
    """The modes of ``m`` by the rule of the module docstring, heaviest mass first.

    Parameters
    ----------
    m : MPG
        Any mixture; a uniform-only one has no modes (empty list).
    radius : float
        Mahalanobis radius (``> 0``) of a mode around its seed.
    top : int, optional
        Return only the ``top`` heaviest modes (the same as the first ``top`` of the full list).
        The search stops once the weight not yet in a mode cannot make a heavier one.

    Returns
    -------
    list of Mode, sorted by decreasing ``mass`` (ties: earlier seed first). Without ``top``,
    every component belongs to exactly one mode and the masses add up to ``1 − uniform_weight``.

    Notes
    -----
    ``O(K · n_modes)`` time, ``O(K)`` memory: one vectorized distance pass per seed.
    """
    K = len(m)
    if K == 0:
        return []
    q, t = mean_poses(m)
    w = m.weights
    order = np.argsort(-m.log_weight, kind="stable")
    free = np.ones(K, bool)
    L = m.chol
    modes: list[Mode] = []
    left = float(np.sum(w))  # weight not yet in a mode: bounds every later mode's mass
    for s in order:
        if not free[s]:
            continue
        if top is not None and len(modes) >= top:
            kth = sorted((mo.mass for mo in modes), reverse=True)[top - 1]
            if left <= kth:  # a later mode would lose even a tie (later seed)
                break
        cand = np.flatnonzero(free)
        with np.errstate(divide="ignore", invalid="ignore"):  # 180° from p_s: no chart point
            x = to_chart(np.broadcast_to(m.tangent[s], (len(cand), 4)), q[cand])
        r = np.concatenate([x - m.mean[s, :3], t[cand] - m.mean[s, 3:]], axis=1)  # (n,6)
        z = np.linalg.solve(L[s], r.T)  # Σ_s = L Lᵀ: d² = |L⁻¹ r|²
        with np.errstate(invalid="ignore"):
            d2 = np.sum(z * z, axis=0)
        inside = np.isfinite(d2) & (d2 <= radius * radius)
        inside[cand == s] = True
        mem = cand[inside]
        mem = np.concatenate([[s], mem[mem != s]])
        mem = mem[np.argsort(-m.log_weight[mem], kind="stable")]
        free[mem] = False
        left -= float(np.sum(w[mem]))
        modes.append(Mode(int(s), mem, float(np.sum(w[mem])), q[s].copy(), t[s].copy()))
    idx = sorted(range(len(modes)), key=lambda i: -modes[i].mass)  # stable: earlier seed first
    return [modes[i] for i in idx][:top]


def main_mode(m: MPG, radius: float = MODE_RADIUS) -> Mode | None:
    """The chosen mode of ``m`` (largest mass, :func:`mixture_modes`); None without components."""
    modes = mixture_modes(m, radius, top=1)
    return modes[0] if modes else None


__all__ = ["MODE_RADIUS", "Mode", "main_mode", "mean_poses", "mixture_modes"]
