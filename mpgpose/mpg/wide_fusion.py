"""Wide fusion: the mass of a PG × PG product by quadrature over SO(3) (issue 12, item 2).

:mod:`mpgpose.mpg.fusion` writes the product of two PGs as one Gaussian per mode in the chart
at that mode (Gauss–Newton, then a Laplace step). For wide inputs (Gibbs σ ≳ 0.2) whose means
are far apart the product is not Gaussian in any chart, and the Laplace mass is off by up to
0.17 nats (Gibbs σ 1, 179.9° apart). Here the mass of each such part is replaced by a
deterministic quadrature of the exact product:

``E_k = ∫_{SO(3)} h(q) ρ_k(q) dS(q)``, ``h(q) = ∫ N_A([x_A(q); t]) N_B([x_B(q); t]) dt``,

- ``t`` is integrated in closed form: given the rotation, both sides are Gaussian in ``t``
  (``t | u ~ N(μ_t + Σ_tu Σ_uu⁻¹ (u − μ_u), Σ_tt − Σ_tu Σ_uu⁻¹ Σ_ut)`` with ``u = x_S(q)``), so
  ``h(q) = N(u_A; μ_Au, Σ_Auu) N(u_B; μ_Bu, Σ_Buu) N(a_A − a_B; 0, C_A + C_B)``;
- ``ρ_k`` is a partition of unity over the pair's parts (near 180° the product has two modes,
  one part each): ``ρ_k ∝ c_k N(x_k(q); m_k, P_k) / Z_k``, the parts' own rotation marginals
  with their Laplace weights ``c_k`` (``ρ = 1`` for a pair with one part);
- the rotation integral is a spherical–radial rule in the whitened chart of the part,
  ``x = m_x + L z`` (``L Lᵀ = P_xx``), ``z = ρ u``, ``dS = (1 + |x|²)⁻² |L| d³z``: radii of
  generalized Gauss–Laguerre (weight ``ρ² e^{−ρ²/2}``) for inputs up to Gibbs σ 0.6, of
  Gauss–Legendre in ``s = ρ / (1 + ρ)`` above (``ρ`` reaches ∞: the chart covers SO(3) but
  the 180° shell, where the integrand of a very wide product decays only as ``ρ⁻⁴``), times a
  Lebedev rule on the sphere.

The part keeps its mean and covariance (the Laplace Gaussian at its mode); only its mass
changes. Which pairs are refined is decided by measurement (docs/reasoning.md section 7):
either side's rotation variance at least :data:`WIDE_VARIANCE` (below it the Laplace mass
is within 0.009 nats at any separation; the 151 fusions of saltbox_rgbd, Gibbs σ ≤ 0.105,
pay one comparison), a predicted Laplace error of at least :data:`REFINE_ABOVE_NATS`, and a
weight within :data:`MASS_GATE_NATS` of the heaviest part. Large products fused in chunks
(:func:`mpgpose.mpg.fusion._chunked_pair_parts`) are not refined.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .. import linalg as la
from ..linalg import logsumexp
from .fastchart import CONJ_LEFT, LEFT, from_chart_fast, to_chart_fast
from .normalization import log_normalizer

_LOG_2PI = float(np.log(2.0 * np.pi))
#: A pair is refined when either side's largest rotation variance (Gibbs units², the largest
#: diagonal entry of ``Σ_rr``) reaches this: Gibbs σ 0.15 (17° per axis). See docs/reasoning.md
#: section 7 for the Laplace error below it.
WIDE_VARIANCE = 0.15**2
#: Second gate: the predicted Laplace error ``ERROR_PER_VE · v · |e|`` (measured: the error
#: over ``v |e|`` is at most 2.1 for equal widths up to Gibbs σ 1, 5-180° apart; see
#: :func:`_to_refine`) must reach this many nats.
ERROR_PER_VE = 2.5
REFINE_ABOVE_NATS = 0.005
CHUNK_PARTS = 32
#: Only parts within this many nats of the heaviest part are refined: a lighter one holds less
#: than 6e-6 of it, and its Laplace error (< 0.2 nats) moves the evidence by less than 1e-6.
MASS_GATE_NATS = 12.0
#: Pairs with either side's rotation variance up to this use the Gaussian rule (4 Gauss–
#: Laguerre radii × 26 Lebedev directions: within 1e-3 nats of the full rule up to σ 0.6,
#: 3e-5 up to 0.3); wider ones the full rule (24 × 110, converged to 1e-4 nats at σ 1).
FULL_RULE_VARIANCE = 0.6**2
GAUSS_RULE = (4, 7, True)
RADIAL_NODES = 24
LEBEDEV_ORDER = 17
# A second-mode part is attributed to the pair whose exact product at the part's mode matches
# the part's Laplace density there within this many nats (the Laplace fit touches the exact
# product at its mode; other pairs' products differ by far more).
_MATCH_NATS = 1.0


@lru_cache(maxsize=4)
def _rule(radial: int, order: int, gaussian: bool):
    """Nodes ``z (N,3)`` and weights ``(N,)`` with ``Σ w f(z) ≈ ∫_{R³} f(z) d³z``.

    ``gaussian``: radial nodes of generalized Gauss–Laguerre (``ρ² e^{−ρ²/2}``; exact for a
    Gaussian times a low-degree polynomial, for moderately wide parts), else Gauss–Legendre in
    ``s = ρ / (1 + ρ)`` (reaches ρ = ∞, for the heavy tails of very wide parts). Both times a
    Lebedev rule of degree ``order`` on the sphere.
    """
    from scipy.integrate import lebedev_rule
    from scipy.special import roots_genlaguerre

    if gaussian:
        u, wu_r = roots_genlaguerre(radial, 0.5)  # ∫ u^½ e^-u, u = ρ²/2
        rho = np.sqrt(2.0 * u)
        w_rho = np.sqrt(2.0) * wu_r * np.exp(u)
    else:
        s, ws = np.polynomial.legendre.leggauss(radial)
        s, ws = 0.5 * (s + 1.0), 0.5 * ws
        rho = s / (1.0 - s)
        w_rho = ws * rho**2 / (1.0 - s) ** 2  # ρ² dρ, dρ = ds / (1 − s)²
    u, wu = lebedev_rule(order)  # (3, M), weights sum to 4π
    z = (rho[:, None, None] * u.T[None]).reshape(-1, 3)
    w = (w_rho[:, None] * wu[None]).reshape(-1)
    return z, w


def _side(mean, cov):
    """Per side ``(n,6), (n,6,6)`` ([x; t]): what :func:`_log_h` needs."""
    s_uu_inv = la.inv_nan(cov[:, :3, :3])
    B = cov[:, 3:, :3] @ s_uu_inv
    C = cov[:, 3:, 3:] - B @ cov[:, :3, 3:]
    log_det = 2.0 * np.log(la.cholesky_nan(cov[:, :3, :3]).diagonal(axis1=1, axis2=2)).sum(axis=1)
    return mean[:, :3], mean[:, 3:], s_uu_inv, B, C, log_det


def _log_h(q, tA, sA, tB, sB):
    """``log h(q)`` (see the module docstring) at rotations ``q (n,N,4)`` of ``n`` pairs."""
    out = None
    a = []
    for t, (mu_u, mu_t, s_inv, B, _, log_det) in ((tA, sA), (tB, sB)):
        v = q @ (t @ CONJ_LEFT).reshape(-1, 4, 4).swapaxes(1, 2)  # t* ⊗ q
        r = v[..., 1:] / v[..., :1] - mu_u[:, None]  # x_S(q) − μ_u (inf 180° from t)
        quad = ((r @ s_inv) * r).sum(axis=-1)
        term = -0.5 * quad - 0.5 * log_det[:, None] - 1.5 * _LOG_2PI
        out = term if out is None else out + term
        a.append(mu_t[:, None] + r @ B.swapaxes(1, 2))
    C = sA[4] + sB[4]
    d = a[0] - a[1]
    quad = ((d @ la.inv_nan(C)) * d).sum(axis=-1)
    log_det_c = 2.0 * np.log(la.cholesky_nan(C).diagonal(axis1=1, axis2=2)).sum(axis=1)
    out = out - 0.5 * quad - 0.5 * log_det_c[:, None] - 1.5 * _LOG_2PI
    return np.where(np.isnan(out), -np.inf, out)  # 180° from a tangent point: h = 0


def _nodes(tangent, mean, cov, full: bool):
    """Rotations ``q (n,N,4)`` of the rule (``full``: the heavy-tailed one, see ``_rule``) in
    each part's whitened chart, ``log`` of their weights times ``dS/d³z`` ``(n,N)``."""
    z, w = _rule(*((RADIAL_NODES, LEBEDEV_ORDER, False) if full else GAUSS_RULE))
    L = la.cholesky_nan(cov[:, :3, :3])
    x = mean[:, None, :3] + z @ L.swapaxes(1, 2)
    n2 = 1.0 + (x * x).sum(axis=-1)
    lp = (tangent @ LEFT).reshape(-1, 4, 4)
    q = (lp[:, None, :, 0] + x @ lp[:, :, 1:].swapaxes(1, 2)) / np.sqrt(n2)[..., None]
    log_det_l = np.log(L.diagonal(axis1=1, axis2=2)).sum(axis=1)
    return q, np.log(w)[None] - 2.0 * np.log(n2) + log_det_l[:, None]


def _log_part_density(q, tangent, mean, cov, log_z):
    """Rotation marginals of parts at rotations ``q (n,N,4)``, part ``(n,S)`` against node set
    ``n``: ``tangent (n,S,4)``, ``mean (n,S,6)``, ``cov (n,S,6,6)``, ``log_z (n,S)``; returns
    ``(n,S,N)``, w.r.t. ``dS``."""
    v = q[:, None] @ (tangent @ CONJ_LEFT).reshape(*tangent.shape[:2], 4, 4).swapaxes(-1, -2)
    r = v[..., 1:] / v[..., :1] - mean[:, :, None, :3]
    s_inv = la.inv_nan(cov[..., :3, :3])
    quad = ((r @ s_inv) * r).sum(axis=-1)
    log_det = 2.0 * np.log(la.cholesky_nan(cov[..., :3, :3]).diagonal(axis1=-2, axis2=-1))
    out = -0.5 * quad - (0.5 * log_det.sum(axis=-1) + 1.5 * _LOG_2PI + log_z)[..., None]
    return np.where(np.isnan(out), -np.inf, out)


def _siblings(pair):
    """``(K,S)``: the parts of each part's pair (itself included), ``-1`` padded."""
    _, inv, cnt = np.unique(pair, return_inverse=True, return_counts=True)
    order = np.argsort(inv, kind="stable")
    rank = np.empty(len(pair), dtype=int)
    rank[order] = np.arange(len(pair)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    table = np.full((len(cnt), cnt.max()), -1)
    table[inv, rank] = np.arange(len(pair))
    return table[inv]


def part_masses(sides, pair, tangent, mean, cov, log_weight):
    """Quadrature log masses ``log E_k`` of parts, each of pair ``pair[k]``.

    Parameters
    ----------
    sides
        ``(tA, mA, SA, tB, mB, SB)`` of the pairs: tangents ``(P,4)``, means ``(P,6)`` and
        covariances ``(P,6,6)``, coordinates ``[x; t]``.
    pair
        ``(K,)`` the pair each part belongs to (parts of one pair share its mass through the
        partition of unity).
    tangent, mean, cov, log_weight
        The parts: ``(K,4)``, ``(K,6)``, ``(K,6,6)`` ([x; t], chart at ``tangent``) and their
        Laplace log weights ``(K,)`` (any common offset per pair; only their differences
        within a pair are used).

    Returns
    -------
    (K,)
        ``log ∫ N_A N_B ρ_k dS dt``: the part's mass without the inputs' weights and
        normalizers (the quantity fuse_pairs calls ``log_mass``). Computed
        :data:`CHUNK_PARTS` parts at a time (memory about 1 MB per part).
    """
    sib = _siblings(pair)
    lz = log_normalizer(mean[:, :3], cov[:, :3, :3]) if sib.shape[1] > 1 else None
    d = np.arange(3)
    var = np.maximum(sides[2][:, d, d].max(axis=1), sides[5][:, d, d].max(axis=1))[pair]
    full = var > FULL_RULE_VARIANCE
    out = np.empty(len(pair))
    for group in (np.nonzero(~full)[0], np.nonzero(full)[0]):
        for c in range(0, len(group), CHUNK_PARTS):
            k = group[c : c + CHUNK_PARTS]
            out[k] = _chunk_masses(sides, pair, k, tangent, mean, cov, log_weight, sib, lz,
                                   bool(full[k[0]]))  # fmt: skip
    return out


def _chunk_masses(sides, pair, k, tangent, mean, cov, log_weight, sib, lz, full):
    """:func:`part_masses` of the parts ``k``, all with the same rule (``full``)."""
    tA, mA, SA, tB, mB, SB = (x[pair[k]] for x in sides)
    q, log_w = _nodes(tangent[k], mean[k], cov[k], full)
    log_f = _log_h(q, tA, _side(mA, SA), tB, _side(mB, SB)) + log_w
    if lz is not None:  # pairs with several parts: partition of unity
        j = sib[k]
        jj = np.where(j >= 0, j, k[:, None])
        dens = _log_part_density(q, tangent[jj], mean[jj], cov[jj], lz[jj])
        dens = np.where((j >= 0)[..., None], dens + log_weight[jj][..., None], -np.inf)
        own = _log_part_density(q, tangent[k][:, None], mean[k][:, None], cov[k][:, None],
                                lz[k][:, None])[:, 0] + log_weight[k][:, None]  # fmt: skip
        log_f = log_f + np.where(np.isfinite(own), own - logsumexp(dens, axis=1), 0.0)
    return logsumexp(log_f, axis=1)


def _attribute(sides, log_prior, candidates, second):
    """The pair of each second-mode part ``(M,)`` (``-1`` where none matches; see
    ``_MATCH_NATS``): among the ``candidates`` (bool ``(P,)``: finite, more than 90° apart,
    where second modes are searched), the pair whose exact product at the part's mode equals
    the part's Laplace density there."""
    t2, m2, P2, lw2 = second
    if len(log_prior) == 1:
        return np.zeros(len(lw2), dtype=int)
    cand = np.nonzero(candidates)[0]
    if len(lw2) == 0 or cand.size == 0:
        return np.full(len(lw2), -1)
    v = (t2 @ LEFT).reshape(-1, 4, 4)
    q = v[:, :, 0] + (v[:, :, 1:] @ m2[:, :3, None])[:, :, 0]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)  # the parts' mode rotations (M,4)
    tA, mA, SA, tB, mB, SB = (x[cand] for x in sides)
    lh = _log_h(np.broadcast_to(q, (len(cand), *q.shape)), tA, _side(mA, SA), tB, _side(mB, SB))
    lz = log_normalizer(m2[:, :3], P2[:, :3, :3])
    log_det = 2.0 * np.log(la.cholesky_nan(P2[:, :3, :3]).diagonal(axis1=1, axis2=2)).sum(axis=1)
    own = lw2 - 0.5 * log_det - 1.5 * _LOG_2PI - lz  # c_j N(m_j; m_j, P_j) / Z_j
    diff = np.abs(log_prior[cand][:, None] + lh - own[None])
    best = np.argmin(diff, axis=0)
    return np.where(diff[best, np.arange(len(lw2))] <= _MATCH_NATS, cand[best], -1)


def _to_refine(sides, part):
    """Pairs whose Laplace mass may be off by more than :data:`REFINE_ABOVE_NATS` ``(P,)``:
    predicted error ``ERROR_PER_VE · v · |e|`` (``v``: the part's mean rotation variance,
    ``|e|``: the larger Gibbs distance of a tangent point from the part's chart point)."""
    tp, _, P, lw = part
    d = np.arange(3)
    v = P[:, d, d].mean(axis=1)
    e2 = np.maximum(*(np.sum(to_chart_fast(t, tp) ** 2, axis=1) for t in (sides[0], sides[3])))
    pred = ERROR_PER_VE * v * np.sqrt(np.where(np.isnan(e2), np.inf, e2))
    return np.isfinite(lw) & (pred >= REFINE_ABOVE_NATS)


def refine_wide(parts: list, sides: tuple, log_prior: np.ndarray) -> list:
    """Pair products of fusion with the masses of wide pairs from quadrature.

    Parameters
    ----------
    parts
        ``[(tangent, mean, cov, log_weight), ...]`` as :func:`mpgpose.mpg.fusion._pair_parts`
        forms them: the first entry has one row per pair (``-inf`` weight where gated), any
        further entries are second modes of pairs more than 90° apart. Coordinates ``[x; t]``.
    sides
        ``(tA, mA, SA, tB, mB, SB)`` of the pairs ``(P,4), (P,6), (P,6,6)`` each.
    log_prior
        ``(P,)`` ``log(w_A w_B / (Z_A Z_B))`` per pair.

    Returns
    -------
    list
        ``parts`` with the log weights of the refined pairs replaced by
        ``log_prior + log E_k`` (:func:`part_masses`); means and covariances unchanged.
        Refined: either side's largest rotation variance is at least :data:`WIDE_VARIANCE`
        and the predicted Laplace error (:func:`_to_refine`) reaches
        :data:`REFINE_ABOVE_NATS`. Everything comes back as it came when no pair is refined
        or when a second-mode part cannot be attributed to its pair.
    """
    d = np.arange(3)
    if max(sides[2][:, d, d].max(), sides[5][:, d, d].max()) < WIDE_VARIANCE:
        return parts  # the pipeline's narrow fusions: one comparison
    var = np.maximum(sides[2][:, d, d].max(axis=1), sides[5][:, d, d].max(axis=1))
    refine = (var >= WIDE_VARIANCE) & _to_refine(sides, parts[0])
    if not refine.any():
        return parts
    lw_main = parts[0][3]
    top = max(float(np.max(p[3], initial=-np.inf)) for p in parts)
    refine &= lw_main >= top - MASS_GATE_NATS
    if not refine.any():
        return parts
    qa, qb = (from_chart_fast(sides[k], sides[k + 1][:, :3]) for k in (0, 3))
    far = np.isfinite(lw_main) & (np.abs((qa * qb).sum(axis=1)) < np.sqrt(0.5))  # > 90°
    owners = [np.nonzero(refine)[0]]
    for second in parts[1:]:
        sig = second[3] >= top - MASS_GATE_NATS
        owner = np.full(len(sig), -1)
        owner[sig] = _attribute(sides, log_prior, far, [x[sig] for x in second])
        if np.any(owner[sig] < 0):
            return parts  # cannot tell which pair shares its mass with this part
        owners.append(owner)
    use = [np.ones(len(owners[0]), bool)] + [
        (o >= 0) & refine[np.maximum(o, 0)] for o in owners[1:]
    ]
    cols = [[x[u] for x in (p if k else [x[o] for x in p])]
            for k, (p, o, u) in enumerate(zip(parts, owners, use, strict=True))]  # fmt: skip
    pair = np.concatenate([o[u] for o, u in zip(owners, use, strict=True)])
    t_k, m_k, P_k, lw_k = (np.concatenate(c) for c in zip(*cols, strict=True))
    lm = part_masses(sides, pair, t_k, m_k, P_k, lw_k)
    new_lw = np.where(np.isfinite(lm), log_prior[pair] + lm, lw_k)
    out, start = [], 0
    for k, (p, o, u) in enumerate(zip(parts, owners, use, strict=True)):
        rows = o if k == 0 else np.nonzero(u)[0]
        lw_c = p[3].copy()
        lw_c[rows] = new_lw[start : start + len(rows)]
        start += len(rows)
        out.append((*p[:3], lw_c))
    return out
