"""Reduction of mixtures: prune, merge, cap.

1. **Prune**: drop the lightest components while their total weight stays within
   ``prune_mass``, and move that weight onto the uniform component (the seed's explicit
   treatment of approximation loss: the mass is not silently renormalized away).
2. **Merge**: each component joins the heaviest component whose tangent point lies within
   ``merge_angle`` and whose mean is within ``merge_distance`` (Mahalanobis distance with the
   summed covariances, in that component's chart); groups are merged by moment matching.
3. **Cap**: keep at most ``max_components``. Seeds are chosen greedily (the heaviest, then the
   component that would cost most to merge into its cheapest seed, by an upper bound on
   Runnalls' KL bound); every other component is merged by moment matching into the seed it
   costs least to merge into, unless it lies farther than ``far_sd`` from that seed: then its
   weight goes to the uniform component (mass the budget cannot hold), never into a far-away
   mode. ``O(K · max_components)`` time, ``O(K)`` memory.

The result's ``meta["reduction"]`` reports counts and weights pruned and merged. Total weight is
conserved exactly (up to float rounding): pruned weight lands on the uniform component.
"""

from __future__ import annotations

import numpy as np

from .. import linalg as la
from ..errors import ValidationError
from ..geometry import from_chart, quat_distance, to_chart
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


def _group_sum(group: np.ndarray, G: int, X: np.ndarray) -> np.ndarray:
    """Row sums of ``X (K,n)`` per group ``(G,n)``: one ``bincount`` over flat indices
    (``np.add.at`` on the same rows is ~10× slower)."""
    n = X.shape[1]
    idx = (group[:, None] * n + np.arange(n)).ravel()
    return np.bincount(idx, weights=X.ravel(), minlength=G * n).reshape(G, n)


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
    mu = _group_sum(group, G, w[:, None] * y) / W[:, None]
    dev = y - mu[group]
    spread = w[:, None, None] * (m.cov + dev[:, :, None] * dev[:, None, :])
    cov = _group_sum(group, G, spread.reshape(-1, 36)).reshape(G, 6, 6) / W[:, None, None]
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    t2, m2, c2 = recenter_arrays(m.tangent[seeds], mu, cov)
    return MPG(t2, m2, c2, np.log(W) + lmax, m.uniform_log_weight, m.box, {})


def _conj_left(p: np.ndarray) -> np.ndarray:
    """``(4,4)`` matrix ``M`` with ``M @ q = p* ⊗ q`` for columns ``q (4,N)`` (Hamilton, wxyz)."""
    w, x, y, z = p[0], -p[1], -p[2], -p[3]  # p* = (w, −v)
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


_COLS = 4096  # columns per BLAS call: keeps OpenBLAS on one thread (threads on a loaded
# 2-core machine made a (6,6)@(6,55k) product 25× slower than this loop of small ones)
_CELL_HASH = np.array([1, 1000003, 998244353, 1000000007, 2147483647, 4294967291, 68719476731])
# fractional offsets of the shifted grids, per coordinate (golden-ratio steps; the first is 0)
_GRID_SHIFTS = np.modf(np.arange(4)[:, None] * (np.arange(1, 8) * 0.6180339887))[0]
_IU = np.triu_indices(6)  # the 21 distinct entries of a symmetric 6×6


def _matmul_cols(A: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``A @ X`` for ``A (r,c)`` and a wide ``X (c,N)``, in column blocks of :data:`_COLS`."""
    out = np.empty((A.shape[0], X.shape[1]))
    for j in range(0, X.shape[1], _COLS):
        np.matmul(A, X[:, j : j + _COLS], out=out[:, j : j + _COLS])
    return out


class _Capper:
    """Per-component terms of the merge bound, computed once for the whole cap.

    The bound on the KL increase of merging component ``i`` into seed ``s`` (both Gaussians
    in the seed's chart, the member's mean moved there, its covariance as is):

        U(i,s) = w_i KL(N_i ‖ N_s)  ≥  B(i,s),

    ``B`` Runnalls' bound ``½[(w_i+w_s) log|P_is| − w_i log|P_i| − w_s log|P_s|]`` with ``P_is``
    the moment-matched pair covariance. Why ``U ≥ B``: ``B = w_i KL(N_i‖N_is) + w_s KL(N_s‖N_is)``
    and the moment-matched ``N_is`` minimizes that sum over all Gaussians, so putting ``N_s`` in
    its place can only raise it. ``U`` is exact to first order in ``w_i / w_s`` (seeds are the
    heavy components), and it needs no per-pair factorization: with ``A = P_s⁻¹``,
    ``tr(A P_i)`` is one product with the 21 distinct covariance entries and ``dᵀ A d`` one 6×6
    product, so a pass over all components is a few small matrix products. Arrays are kept
    component-last (``(6,K)``, ``(21,K)``): every row operation is then contiguous.
    """

    def __init__(self, m: MPG):
        self.m = m
        self.w = np.exp(m.log_weight - m.log_weight.max())  # relative: no underflow
        self.ld = 2.0 * np.sum(np.log(np.diagonal(m.chol, axis1=1, axis2=2)), axis=1)
        self.tT = np.ascontiguousarray(m.tangent.T)  # (4,K)
        self.muT = np.ascontiguousarray(m.mean.T)  # (6,K)
        self.covT = np.ascontiguousarray(m.cov[:, _IU[0], _IU[1]].T)  # (21,K)
        self.off = np.where(_IU[0] == _IU[1], 1.0, 2.0)  # off-diagonal entries count twice

    def deviation(self, s: int) -> np.ndarray:
        """Means ``(6,K)`` in seed ``s``'s chart minus the seed's mean (inf/NaN 180° away).

        The member's rotation mean is added to the chart coordinate of its tangent point (the
        first-order chart change, as in the merge itself)."""
        m = self.m
        r = _matmul_cols(_conj_left(m.tangent[s]), self.tT)
        d = np.empty_like(self.muT)
        with np.errstate(invalid="ignore", divide="ignore"):
            np.divide(r[1:], r[0], out=d[:3])
        d[:3] += self.muT[:3]
        d[3:] = self.muT[3:]
        d -= m.mean[s][:, None]
        return d

    def bound(self, s: int) -> np.ndarray:
        """``U(i,s)`` for every component ``i`` ``(K,)``; 0 for the seed, inf where undefined."""
        d = self.deviation(s)
        A = la.inv_nan(self.m.cov[s : s + 1])[0]  # the bare gufunc: no per-call checks
        with np.errstate(invalid="ignore", over="ignore"):
            tr = _matmul_cols((A[_IU] * self.off)[None], self.covT)[0]
            q = tr + np.sum(_matmul_cols(A, d) * d, axis=0)
            cost = (0.5 * self.w) * (q - 6.0 + self.ld[s] - self.ld)
        cost[~np.isfinite(cost)] = np.inf
        cost[s] = 0.0
        return np.maximum(cost, 0.0)

    def far(self, label: np.ndarray, far_sd: float) -> np.ndarray:
        """``(K,)`` bool: the mean is farther than ``far_sd`` from its seed's (Mahalanobis with
        the summed covariances, in the seed's chart)."""
        m = self.m
        with np.errstate(invalid="ignore", divide="ignore"):
            x = to_chart(m.tangent[label], m.tangent)
            d = np.concatenate([x + m.mean[:, :3], m.mean[:, 3:]], axis=1) - m.mean[label]
            z = la.solve_lower(la.cholesky(m.cov + m.cov[label]), d)
            d2 = np.sum(z * z, axis=1)
        return ~(d2 <= far_sd**2)


class _Cells:
    """Weight near each component's mean pose, from grid cells: a cheap estimate of the mass
    one seed there could hold, so that a mode made of many light components outranks a single
    heavier one.

    Coordinates: the mean pose as the unit quaternion with ``qw ≥ 0`` (4 numbers) and the
    translation (3), in units of a seed's reach ``far_sd · √2 ·`` the median component sd
    (rotation: Gibbs sd, about the quaternion's scale for small angles; translation: metres).
    Cubes of side one reach, on :data:`_GRID_SHIFTS` shifted grids: a compact mode that one
    grid cuts at a face (a mode at the identity lies on the faces through 0) is whole in
    another; each component gets the largest of its cells' weights. Set-up ``O(K log K)``,
    each :meth:`mass` ``O(K)``.
    """

    def __init__(self, m: MPG, far_sd: float):
        q = from_chart(m.tangent, m.mean[:, :3])
        q = np.where(q[:, :1] < 0, -q, q)
        var = np.diagonal(m.cov, axis1=1, axis2=2)
        reach_r = far_sd * np.sqrt(2.0 * np.median(var[:, :3]))
        reach_t = far_sd * np.sqrt(2.0 * np.median(var[:, 3:]))
        y = np.concatenate([q / reach_r, m.mean[:, 3:] / reach_t], axis=1)
        self.cells = []
        for shift in _GRID_SHIFTS:
            key = np.floor(y + shift).astype(np.int64)
            # one int64 per cell (a wrapping linear hash: 20× faster than np.unique over
            # rows; a rare collision only merges two cells' estimates, which order the seeds)
            self.cells.append(np.unique(key @ _CELL_HASH, return_inverse=True)[1])

    def mass(self, w: np.ndarray) -> np.ndarray:
        """``(K,)``: the largest total of ``w`` over the cells (one per grid) holding each."""
        out = np.zeros(len(w))
        for cell in self.cells:
            out = np.maximum(out, np.bincount(cell, weights=w)[cell])
        return out


def _cap_labels(m: MPG, cap: int, far_sd: float) -> np.ndarray:
    """Labels for at most ``cap`` groups; ``-1``: the component goes to the uniform.

    Seeds are chosen greedily (the heaviest first, then the component whose merge into its
    cheapest seed would cost most by the bound ``U`` of :class:`_Capper`, an upper bound on
    Runnalls' KL bound), every component joins the seed it costs least to merge into, and a
    component farther than ``far_sd`` from that seed (a separate mode) goes to the uniform
    instead of into a far-away mode. Work ``O(K · cap)``, memory ``O(K)``: one vectorized pass
    over the components per seed, keeping only the running cheapest seed.
    """
    c, cells = _Capper(m), _Cells(m, far_sd)
    seeds: list[int] = []
    best = np.full(len(m), np.inf)  # cheapest merge so far (inf: no seed yet)
    which = np.zeros(len(m), dtype=np.intp)  # index into seeds of the cheapest seed so far
    # A component beyond far_sd of every seed goes to the uniform whatever its distance: what
    # it costs is the mass lost, not its distance. So its priority is capped at what its cell
    # would lose: far_sd² (the bound's value at the far boundary for equal covariances) times
    # the weight not yet held in its cell (the mass a seed there could hold), plus its own
    # weight (ties). Without the ceiling the seeds chase the farthest outliers; with the
    # component's own weight alone a heavy singleton outranks a mode of many light components.
    far_cost = far_sd**2 * c.w
    while len(seeds) < cap:
        loose = best >= far_cost  # not held by any seed so far
        prio = best
        if loose.any():
            held_not = cells.mass(np.where(loose, c.w, 0.0))
            prio = np.minimum(best, far_sd**2 * (held_not + c.w))
        nxt = int(np.argmax(prio))
        if best[nxt] <= 0.0:
            break
        cost = c.bound(nxt)
        better = cost < best
        which[better] = len(seeds)
        best = np.where(better, cost, best)
        seeds.append(nxt)
    label = np.asarray(seeds)[which]
    # Far: Runnalls' bound alone grows only like log(1 + d²/4) for equal weights, so it would
    # fold distinct modes into one blob; beyond far_sd the member is a mode of its own.
    label[c.far(label, far_sd)] = -1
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
    """Step 3: at most ``max_components`` seeds (:func:`_cap_labels`); every other component
    is merged into its seed by moment matching, so the mass and the spread it represents are
    kept, except those farther than ``far_sd``, which go to the uniform component. Returns the
    capped mixture and the weight sent to the uniform."""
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
