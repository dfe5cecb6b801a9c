"""Reduction of mixtures: prune, merge, cap.

1. **Prune**: drop the lightest components while their total weight stays within
   ``prune_mass``, and move that weight onto the uniform component (the seed's explicit
   treatment of approximation loss: the mass is not silently renormalized away).
2. **Merge**: components whose tangent points lie within ``merge_angle`` and whose Gaussians are
   within ``merge_distance`` (symmetric Mahalanobis distance of the means, each in the heavier
   component's chart) are merged by moment matching in the heaviest member's chart.
3. **Cap**: keep at most ``max_components``: the heaviest stay as seeds and every other
   component is merged into its nearest seed by moment matching.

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


def _cap_by_merging(m: MPG, cap: int) -> tuple[MPG, int]:
    """Merge all but the ``cap`` heaviest components into their nearest heavy one (vectorized)."""
    order = np.argsort(-m.log_weight)
    seeds, rest = order[:cap], order[cap:]
    # Offsets of every component's mean from every seed, in the seed's chart: (R, S, 6).
    x = to_chart(m.tangent[seeds][None, :, :], m.tangent[rest][:, None, :])
    y = np.concatenate(
        [x + m.mean[rest][:, None, :3], np.broadcast_to(m.mean[rest][:, None, 3:], x.shape)],
        axis=-1,
    )
    r = y - m.mean[seeds][None]
    prec = np.linalg.inv(m.cov[seeds])
    d2 = np.einsum("rsi,sij,rsj->rs", r, prec, r)
    d2[~np.isfinite(d2)] = np.inf
    nearest = np.argmin(d2, axis=1)  # index into seeds
    label = np.empty(len(m), dtype=int)
    label[seeds] = np.arange(cap)
    label[rest] = nearest
    # Moment matching per group in the seed's chart, with np.add.at over members.
    w_all = np.exp(m.log_weight)
    W = np.bincount(label, weights=w_all, minlength=cap)
    y_all = np.empty((len(m), 6))
    y_all[seeds] = m.mean[seeds]
    y_all[rest] = y[np.arange(len(rest)), nearest]
    mu = np.zeros((cap, 6))
    np.add.at(mu, label, w_all[:, None] * y_all)
    mu /= W[:, None]
    dev = y_all - mu[label]
    cov = np.zeros((cap, 6, 6))
    np.add.at(cov, label, w_all[:, None, None] * (m.cov + dev[:, :, None] * dev[:, None, :]))
    cov /= W[:, None, None]
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    t2, m2, c2 = recenter_arrays(m.tangent[seeds], mu, cov)
    return MPG(t2, m2, c2, np.log(W), m.uniform_log_weight, m.box, {}), len(rest)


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
        Cap on the number of components after merging (the excess is merged, not dropped).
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
    # 3. cap: the heaviest max_components stay as seeds; every other component is merged into
    # its nearest seed (Mahalanobis distance in the seed's chart) by moment matching, so the
    # mass and the spread it represents are kept rather than thrown onto the uniform component.
    if len(cur) > max_components:
        if max_components == 0:
            pruned_w += float(np.exp(cur.log_weight).sum())
            report["capped"] = len(cur)
            cur = MPG(np.zeros((0, 4)), np.zeros((0, 6)), np.zeros((0, 6, 6)), np.zeros(0))
        else:
            cur, n_capped = _cap_by_merging(cur, max_components)
            report["capped"] = n_capped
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
