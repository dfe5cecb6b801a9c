"""Reduction of mixtures: prune, merge, cap.

1. **Prune**: drop the lightest components while their total weight stays within
   ``prune_mass``, and move that weight onto the uniform component (the seed's explicit
   treatment of approximation loss: the mass is not silently renormalized away).
2. **Merge**: components whose tangent points lie within ``merge_angle`` and whose Gaussians are
   within ``merge_distance`` (symmetric Mahalanobis distance of the means, each in the heavier
   component's chart) are merged by moment matching in the heaviest member's chart.
3. **Cap**: keep at most ``max_components``; the rest are pruned onto the uniform component.

The result's ``meta["reduction"]`` reports counts and weights pruned and merged. Total weight is
conserved exactly (up to float rounding): pruned weight lands on the uniform component.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from ..errors import ValidationError
from ..geometry import quat_distance, to_chart
from .mixture import MPG, Box
from .recenter import recenter_arrays

DEFAULT_BOX_MARGIN = 1.0  # metres added around the components when a box must be invented


def _default_box(m: MPG) -> Box:
    """A translation box for a mixture that had no uniform part: its means ± 5σ ± margin."""
    sd = np.sqrt(np.maximum(np.diagonal(m.cov[:, 3:, 3:], axis1=1, axis2=2), 0.0))
    lo = np.min(m.mean[:, 3:] - 5 * sd, axis=0) - DEFAULT_BOX_MARGIN
    hi = np.max(m.mean[:, 3:] + 5 * sd, axis=0) + DEFAULT_BOX_MARGIN
    return Box(lo, hi)


def _merge_groups(m: MPG, merge_angle: float, merge_distance: float) -> np.ndarray:
    """Greedy clustering: label ``(K,)``; each group's seed is its heaviest member."""
    K = len(m)
    order = np.argsort(-m.log_weight)
    label = np.full(K, -1)
    ang = quat_distance(m.tangent[:, None, :], m.tangent[None, :, :])  # (K,K)
    near = ang < merge_angle
    # Mahalanobis distance of mean j from seed i measured in seed i's chart, for near pairs only.
    ii, jj = np.nonzero(near)
    d2 = np.full((K, K), np.inf)
    if ii.size:
        x = to_chart(m.tangent[ii], m.tangent[jj])  # tangent of j in chart of i (means centred)
        yj = np.concatenate([x + m.mean[jj, :3], m.mean[jj, 3:]], axis=1)
        r = yj - m.mean[ii]
        S = m.cov[ii] + m.cov[jj]
        d2[ii, jj] = np.einsum("pi,pi->p", r, np.linalg.solve(S, r[..., None])[..., 0])
    close = d2 < merge_distance**2
    for i in order:  # loop over groups, not over pairs: all pair distances are vectorized above
        if label[i] >= 0:
            continue
        members = np.nonzero(close[i] & (label < 0))[0]
        label[members] = i
        label[i] = i
    return label


def moment_match(m: MPG, members: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched ``(mean (6,), cov (6,6))`` of ``members`` in the chart of ``seed``."""
    w = np.exp(m.log_weight[members] - logsumexp(m.log_weight[members]))
    x = to_chart(m.tangent[seed][None], m.tangent[members])
    y = np.concatenate([x + m.mean[members, :3], m.mean[members, 3:]], axis=1)
    mu = w @ y
    r = y - mu
    cov = np.einsum("k,kij->ij", w, m.cov[members]) + np.einsum("k,ki,kj->ij", w, r, r)
    return mu, 0.5 * (cov + cov.T)


def reduce(
    m: MPG,
    *,
    prune_mass: float = 1e-3,
    merge_angle: float = np.deg2rad(10.0),
    merge_distance: float = 0.5,
    max_components: int = 64,
    min_weight: float = 0.0,
) -> MPG:
    """Prune, merge and cap a mixture (see the module docstring).

    Parameters
    ----------
    m
        The mixture.
    prune_mass
        Largest total weight moved onto the uniform component by pruning.
    merge_angle
        Tangent points farther apart than this (rad) are never merged.
    merge_distance
        Merge components whose means are within this Mahalanobis distance (``0`` disables).
    max_components
        Cap on the number of components after merging.
    min_weight
        Components lighter than this are always pruned (on top of ``prune_mass``).

    Returns
    -------
    MPG
        The reduced mixture; ``meta["reduction"]`` holds ``pruned``, ``pruned_weight``,
        ``merged`` (components absorbed), ``capped``, ``components_before`` / ``_after``.
    """
    if prune_mass < 0 or max_components < 0 or merge_distance < 0:
        raise ValidationError("reduction settings must be non-negative")
    K0 = len(m)
    report = {"components_before": K0, "pruned": 0, "pruned_weight": 0.0, "merged": 0, "capped": 0}
    tangent, mean, cov, lw = m.tangent, m.mean, m.cov, m.log_weight
    w = np.exp(lw)
    # 1. prune lightest while cumulative pruned weight <= prune_mass
    order = np.argsort(w)
    cum = np.cumsum(w[order])
    n_prune = int(np.searchsorted(cum, prune_mass, side="right"))
    prune = np.zeros(K0, bool)
    prune[order[:n_prune]] = True
    prune |= w < min_weight
    keep = ~prune
    pruned_w = float(w[prune].sum())
    report["pruned"] = int(prune.sum())
    cur = MPG(tangent[keep], mean[keep], cov[keep], lw[keep], m.uniform_log_weight, m.box, {})
    # 2. merge
    if merge_distance > 0 and len(cur) > 1:
        label = _merge_groups(cur, merge_angle, merge_distance)
        seeds = np.unique(label)
        if seeds.size < len(cur):
            nt, nm, nc, nl = [], [], [], []
            for s in seeds:
                members = np.nonzero(label == s)[0]
                nl.append(logsumexp(cur.log_weight[members]))
                nt.append(cur.tangent[s])
                if members.size == 1:
                    nm.append(cur.mean[s])
                    nc.append(cur.cov[s])
                else:
                    mu, c = moment_match(cur, members, s)
                    nm.append(mu)
                    nc.append(c)
            t2, m2, c2 = recenter_arrays(np.array(nt), np.array(nm), np.array(nc))
            report["merged"] = len(cur) - seeds.size
            cur = MPG(t2, m2, c2, np.array(nl), m.uniform_log_weight, m.box, {})
    # 3. cap
    if len(cur) > max_components:
        order = np.argsort(-cur.log_weight)
        drop = order[max_components:]
        keep_idx = np.sort(order[:max_components])
        pruned_w += float(np.exp(cur.log_weight[drop]).sum())
        report["capped"] = int(drop.size)
        cur = MPG(
            cur.tangent[keep_idx],
            cur.mean[keep_idx],
            cur.cov[keep_idx],
            cur.log_weight[keep_idx],
            m.uniform_log_weight,
            m.box,
            {},
        )
    report["pruned_weight"] = pruned_w
    box = m.box
    lu = m.uniform_log_weight
    if pruned_w > 0:
        lu = float(np.logaddexp(lu, np.log(pruned_w)))
        if box is None:
            box = _default_box(m)
    report["components_after"] = len(cur)
    meta = dict(m.meta)
    meta["reduction"] = report
    return MPG(cur.tangent, cur.mean, cur.cov, cur.log_weight, lu, box, meta)
