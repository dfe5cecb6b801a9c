"""Reduction of mixtures: prune, merge, cap.

1. **Prune**: drop the lightest components while their total weight stays within
   ``prune_mass``, and move that weight onto the uniform component (the seed's explicit
   treatment of approximation loss: the mass is not silently renormalized away).
2. **Merge**: each component joins the heaviest component whose tangent point lies within
   ``merge_angle`` and whose mean is within ``merge_distance`` (Mahalanobis distance with the
   summed covariances, in that component's chart); groups are merged by moment matching.
3. **Cap**: keep at most ``max_components``: the heaviest stay as seeds and every other
   component is merged into its nearest seed by moment matching.

The result's ``meta["reduction"]`` reports counts and weights pruned and merged. Total weight is
conserved exactly (up to float rounding): pruned weight lands on the uniform component.
"""

from __future__ import annotations

import numpy as np

from .. import linalg as la
from ..errors import ValidationError
from ..geometry import quat_distance, to_chart
from .mixture import MPG, Box
from .recenter import recenter_arrays

DEFAULT_BOX_MARGIN = 1.0  # metres added around the components when a box must be invented
DEFAULT_FAR_SD = 4.0
_PAIRWISE_MAX = 128  # the all-pairs merge test builds a K×K table: only up to this K


def _default_box(m: MPG) -> Box:
    """A translation box for a mixture that had no uniform part: its means ± 5σ ± margin."""
    sd = np.sqrt(np.maximum(np.diagonal(m.cov[:, 3:, 3:], axis1=1, axis2=2), 0.0))
    lo = np.min(m.mean[:, 3:] - 5 * sd, axis=0) - DEFAULT_BOX_MARGIN
    hi = np.max(m.mean[:, 3:] + 5 * sd, axis=0) + DEFAULT_BOX_MARGIN
    return Box(lo, hi)


def _merge_labels(m: MPG, merge_angle: float, merge_distance: float) -> np.ndarray:
    """Group label ``(K,)``: each component joins the heaviest component close to it.

    Close: tangent points within ``merge_angle`` and means within ``merge_distance``
    (Mahalanobis with the summed covariances, in the other component's chart). Every component
    is close to itself, so every label is defined; all pair distances are vectorized.
    """
    K = len(m)
    ang = quat_distance(m.tangent[:, None, :], m.tangent[None, :, :])  # (K,K)
    ii, jj = np.nonzero(ang < merge_angle)
    d2 = np.full((K, K), np.inf)
    x = to_chart(m.tangent[ii], m.tangent[jj])  # tangent of j in chart of i (means centred)
    r = np.concatenate([x + m.mean[jj, :3], m.mean[jj, 3:]], axis=1) - m.mean[ii]
    S = m.cov[ii] + m.cov[jj]
    d2[ii, jj] = np.einsum("pi,pi->p", r, np.linalg.solve(S, r[..., None])[..., 0])
    score = np.where(d2 < merge_distance**2, m.log_weight[:, None], -np.inf)  # row i, column j
    return np.argmax(score, axis=0)


def _merge_by_label(m: MPG, label: np.ndarray) -> MPG:
    """Moment-match the components sharing a label, in the chart of the label's component.

    ``label[k]`` is the index of the component whose tangent point hosts ``k``'s group. Weights
    add; means and covariances are matched with the members' means expressed in that chart.
    The result is re-centred. Vectorized over components (``np.add.at`` per group).
    """
    seeds, group = np.unique(label, return_inverse=True)
    G = len(seeds)
    x = to_chart(m.tangent[label], m.tangent)
    y = np.concatenate([x + m.mean[:, :3], m.mean[:, 3:]], axis=1)
    lmax = float(m.log_weight.max())
    w = np.exp(m.log_weight - lmax)  # scaled: tiny weights must not underflow to 0/0
    W = np.bincount(group, weights=w, minlength=G)
    mu = np.zeros((G, 6))
    np.add.at(mu, group, w[:, None] * y)
    mu /= W[:, None]
    dev = y - mu[group]
    cov = np.zeros((G, 6, 6))
    np.add.at(cov, group, w[:, None, None] * (m.cov + dev[:, :, None] * dev[:, None, :]))
    cov /= W[:, None, None]
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    t2, m2, c2 = recenter_arrays(m.tangent[seeds], mu, cov)
    return MPG(t2, m2, c2, np.log(W) + lmax, m.uniform_log_weight, m.box, {})


def _runnalls_to(m: MPG, seed: int, w: np.ndarray, ld: np.ndarray) -> np.ndarray:
    """Runnalls' bound on the KL increase of merging each component into component ``seed``.

    ``B(i,s) = ½ [(w_i + w_s) log|P_is| − w_i log|P_i| − w_s log|P_s|]`` with ``P_is`` the
    moment-matched covariance of the pair, the means written in the seed's chart (a common
    chart). ``w``: weights relative to the heaviest, ``ld``: ``log|P_i|``. ``(K,)``, 0 for the
    seed itself.
    """
    x = to_chart(m.tangent[seed], m.tangent)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.concatenate([x + m.mean[:, :3], m.mean[:, 3:]], axis=1) - m.mean[seed]
        ws = w[seed]
        f = w / (w + ws)
        # P = f P_i + (1 − f) P_s + f (1 − f) d dᵀ, built in place (K×6×6, the hot part)
        P = np.einsum("ki,kj->kij", d, (1.0 - f)[:, None] * d)
        P += m.cov
        P -= m.cov[seed]
        P *= f[:, None, None]
        P += m.cov[seed]
        ld_pair = 2.0 * np.sum(np.log(np.diagonal(la.cholesky(P), axis1=1, axis2=2)), axis=1)
        cost = 0.5 * ((w + ws) * ld_pair - w * ld - ws * ld[seed])
    cost[~np.isfinite(cost)] = np.inf
    cost[seed] = 0.0
    return cost


def _cap_labels(m: MPG, cap: int, far_sd: float) -> np.ndarray:
    """Labels for at most ``cap`` groups; ``-1``: the component goes to the uniform.

    Seeds are chosen greedily (the heaviest first, then the component whose merge into its
    nearest seed would cost most, Runnalls' bound), every component joins the seed it costs
    least to merge into, and a component farther than ``far_sd`` from that seed (a separate
    mode) goes to the uniform instead of into a far-away mode. Work O(K · cap): one vectorized
    pass over the components per seed.
    """
    w = np.exp(m.log_weight - m.log_weight.max())
    ld = 2.0 * np.sum(np.log(np.diagonal(m.chol, axis1=1, axis2=2)), axis=1)
    seeds = [int(np.argmax(w))]
    costs = [_runnalls_to(m, seeds[0], w, ld)]
    best = costs[0].copy()
    while len(seeds) < cap:
        nxt = int(np.argmax(np.where(np.isfinite(best), best, np.max(w) * 1e300)))
        if best[nxt] <= 0.0:
            break
        seeds.append(nxt)
        costs.append(_runnalls_to(m, nxt, w, ld))
        best = np.minimum(best, costs[-1])
    C = np.stack(costs)  # (S,K)
    label = np.asarray(seeds)[np.argmin(C, axis=0)]
    # Far: the member's mean is more than far_sd from its seed's (Mahalanobis with the summed
    # covariances, in the seed's chart). Runnalls' bound alone grows only like log(1 + d²/4)
    # for equal weights, so it would fold distinct modes into one blob.
    with np.errstate(invalid="ignore", divide="ignore"):
        x = to_chart(m.tangent[label], m.tangent)
        d = np.concatenate([x + m.mean[:, :3], m.mean[:, 3:]], axis=1) - m.mean[label]
        z = la.solve_lower(la.cholesky(m.cov + m.cov[label]), d)
        d2 = np.sum(z * z, axis=1)
    label[~(d2 <= far_sd**2)] = -1
    label[seeds] = seeds
    return label


def reduce(
    m: MPG,
    *,
    prune_mass: float = 1e-3,
    merge_angle: float = np.deg2rad(10.0),
    merge_distance: float = 0.5,
    max_components: int = 64,
    min_weight: float = 0.0,
    far_sd: float = DEFAULT_FAR_SD,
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
    far_sd
        When capping, a component whose mean is farther than this from the seed it would
        join (Mahalanobis, summed covariances) goes to the uniform component instead of into
        a far-away mode.

    Returns
    -------
    MPG
        The reduced mixture; ``meta["reduction"]`` holds ``pruned``, ``pruned_weight``,
        ``merged`` (components absorbed), ``capped``, ``components_before`` / ``_after``.
    """
    if prune_mass < 0 or max_components < 0 or merge_distance < 0:
        raise ValidationError("reduction settings must be non-negative")
    report = {"components_before": len(m), "pruned": 0, "pruned_weight": 0.0, "merged": 0,
              "capped": 0}  # fmt: skip
    cur, pruned_w = _prune(m, prune_mass, min_weight, report)
    # 2. merge (all pairs within merge_angle: only while that table stays small, 128; larger
    # mixtures go straight to the O(K · cap) capping below)
    if merge_distance > 0 and 1 < len(cur) <= _PAIRWISE_MAX:
        label = _merge_labels(cur, merge_angle, merge_distance)
        n_groups = len(np.unique(label))
        if n_groups < len(cur):
            report["merged"] = len(cur) - n_groups
            cur = _merge_by_label(cur, label)
    if len(cur) > max_components:
        cur, w_out = _cap(cur, max_components, far_sd, report)
        pruned_w += w_out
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


def _prune(m: MPG, prune_mass: float, min_weight: float, report: dict) -> tuple[MPG, float]:
    """Step 1: drop the lightest components while their total weight stays within
    ``prune_mass`` (and all below ``min_weight``); returns the rest and the weight dropped."""
    w = np.exp(m.log_weight)
    order = np.argsort(w)
    n_prune = int(np.searchsorted(np.cumsum(w[order]), prune_mass, side="right"))
    prune = w < min_weight
    prune[order[:n_prune]] = True
    report["pruned"] = int(prune.sum())
    keep = ~prune  # (copies: the result never shares arrays with the input)
    cur = MPG(m.tangent[keep], m.mean[keep], m.cov[keep], m.log_weight[keep],
              m.uniform_log_weight, m.box, {})  # fmt: skip
    return cur, float(w[prune].sum())


def _cap(cur: MPG, max_components: int, far_sd: float, report: dict) -> tuple[MPG, float]:
    """Step 3: the heaviest ``max_components`` stay as seeds; every other component is merged
    into its nearest seed (Mahalanobis distance in the seed's chart) by moment matching, so the
    mass and the spread it represents are kept, except those farther than ``far_sd``, which go
    to the uniform component. Returns the capped mixture and the weight sent to the uniform."""
    if max_components == 0:
        report["capped"] = len(cur)
        empty = MPG(np.zeros((0, 4)), np.zeros((0, 6)), np.zeros((0, 6, 6)), np.zeros(0))
        return empty, float(np.exp(cur.log_weight).sum())
    label = _cap_labels(cur, max_components, far_sd)
    out = label < 0
    report["capped"] = len(cur) - len(np.unique(label[~out]))
    report["capped_to_uniform"] = int(out.sum())
    kept = MPG(cur.tangent[~out], cur.mean[~out], cur.cov[~out], cur.log_weight[~out])
    merged = _merge_by_label(kept, np.searchsorted(np.nonzero(~out)[0], label[~out]))
    return merged, float(np.exp(cur.log_weight[out]).sum())
