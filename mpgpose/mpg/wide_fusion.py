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
- the rotation integral is a spherical–radial rule in the whitened chart of the part:
  ``x = m_x + L z`` (``L Lᵀ = P_xx``), ``z = ρ u``, Gauss–Legendre in ``s = ρ / (1 + ρ)``
  (``ρ`` reaches ∞: the chart covers SO(3) but the 180° shell, where the integrand decays as
  ``ρ⁻⁴``) times a Lebedev rule on the sphere; ``dS = (1 + |x|²)⁻² |L| d³z``.

The part keeps its mean and covariance (the Laplace Gaussian at its mode); only its mass
changes. Narrow pairs are not touched (:data:`WIDE_VARIANCE`): there the Laplace mass is
within a few thousandths of a nat and the pipeline's 1×1 / 2×1 fusions pay one comparison.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .. import linalg as la
from ..linalg import logsumexp
from .fastchart import CONJ_LEFT, LEFT
from .normalization import log_normalizer

_LOG_2PI = float(np.log(2.0 * np.pi))
#: A pair is refined when either side's largest rotation variance (Gibbs units², the largest
#: diagonal entry of ``Σ_rr``) reaches this: Gibbs σ 0.15 (17° per axis). See docs/reasoning.md
#: section 7 for the Laplace error below it.
WIDE_VARIANCE = 0.15**2
RADIAL_NODES = 24
LEBEDEV_ORDER = 17
# A second-mode part is attributed to the pair whose exact product at the part's mode matches
# the part's Laplace density there within this many nats (the Laplace fit touches the exact
# product at its mode; other pairs' products differ by far more).
_MATCH_NATS = 1.0


@lru_cache(maxsize=4)
def _rule(radial: int = RADIAL_NODES, order: int = LEBEDEV_ORDER):
    """Nodes ``z (N,3)`` and weights ``(N,)`` with ``Σ w f(z) ≈ ∫_{R³} f(z) d³z``."""
    from scipy.integrate import lebedev_rule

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


def _nodes(tangent, mean, cov):
    """Rotations ``q (n,N,4)`` of the rule in each part's whitened chart, ``log`` of their
    weights times ``dS/d³z`` ``(n,N)``."""
    z, w = _rule(RADIAL_NODES, LEBEDEV_ORDER)
    L = la.cholesky_nan(cov[:, :3, :3])
    x = mean[:, None, :3] + z @ L.swapaxes(1, 2)
    n2 = 1.0 + (x * x).sum(axis=-1)
    lp = (tangent @ LEFT).reshape(-1, 4, 4)
    q = (lp[:, None, :, 0] + x @ lp[:, :, 1:].swapaxes(1, 2)) / np.sqrt(n2)[..., None]
    log_det_l = np.log(L.diagonal(axis1=1, axis2=2)).sum(axis=1)
    return q, np.log(w)[None] - 2.0 * np.log(n2) + log_det_l[:, None]


def _log_part_density(q, tangent, mean, cov, log_z):
    """Rotation marginal of parts ``(m,…)`` at rotations ``q (n,N,4)``, every part against
    every node set: ``(m, n, N)``, w.r.t. ``dS``."""
    v = q[None] @ (tangent @ CONJ_LEFT).reshape(-1, 1, 4, 4).swapaxes(-1, -2)
    r = v[..., 1:] / v[..., :1] - mean[:, None, None, :3]
    s_inv = la.inv_nan(cov[:, :3, :3])
    quad = ((r @ s_inv[:, None]) * r).sum(axis=-1)
    log_det = 2.0 * np.log(la.cholesky_nan(cov[:, :3, :3]).diagonal(axis1=1, axis2=2)).sum(axis=1)
    out = -0.5 * quad - (0.5 * log_det + 1.5 * _LOG_2PI + log_z)[:, None, None]
    return np.where(np.isnan(out), -np.inf, out)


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
        normalizers (the quantity fuse_pairs calls ``log_mass``).
    """
    tA, mA, SA, tB, mB, SB = (x[pair] for x in sides)
    q, log_w = _nodes(tangent, mean, cov)
    lh = _log_h(q, tA, _side(mA, SA), tB, _side(mB, SB))
    log_f = lh + log_w
    same = pair[:, None] == pair[None, :]
    if same.sum() > len(pair):  # pairs with several parts: partition of unity
        lz = log_normalizer(mean[:, :3], cov[:, :3, :3])
        dens = _log_part_density(q, tangent, mean, cov, lz) + log_weight[:, None, None]
        dens = np.where(same[:, :, None], dens, -np.inf)  # (m, n, N): part m at n's nodes
        own = dens[np.arange(len(pair)), np.arange(len(pair))]
        log_f = log_f + own - logsumexp(dens, axis=0)
    return logsumexp(log_f, axis=1)


def _attribute(sides, log_prior, lw_main, second, wide):
    """The pair of each second-mode part ``(M,)`` (``-1`` where none matches; see
    ``_MATCH_NATS``): the wide pair whose exact product at the part's mode equals the part's
    Laplace density there."""
    t2, m2, P2, lw2 = second
    n_pairs = len(log_prior)
    if n_pairs == 1:
        return np.zeros(len(lw2), dtype=int) if wide[0] else np.full(len(lw2), -1)
    v = (t2 @ LEFT).reshape(-1, 4, 4)
    q = v[:, :, 0] + (v[:, :, 1:] @ m2[:, :3, None])[:, :, 0]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)  # the parts' mode rotations (M,4)
    tA, mA, SA, tB, mB, SB = sides
    lh = _log_h(np.broadcast_to(q, (n_pairs, *q.shape)), tA, _side(mA, SA), tB, _side(mB, SB))
    lz = log_normalizer(m2[:, :3], P2[:, :3, :3])
    log_det = 2.0 * np.log(la.cholesky_nan(P2[:, :3, :3]).diagonal(axis1=1, axis2=2)).sum(axis=1)
    own = lw2 - 0.5 * log_det - 1.5 * _LOG_2PI - lz  # c_j N(m_j; m_j, P_j) / Z_j
    diff = np.abs(log_prior[:, None] + lh - own[None])
    diff = np.where((wide & np.isfinite(lw_main))[:, None], diff, np.inf)
    best = np.argmin(diff, axis=0)
    return np.where(diff[best, np.arange(len(lw2))] <= _MATCH_NATS, best, -1)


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
        ``parts`` with the log weights of wide pairs (either side's largest rotation variance
        at least :data:`WIDE_VARIANCE`) replaced by ``log_prior + log E_k``
        (:func:`part_masses`); means and covariances unchanged. Narrow pairs, and all pairs
        when a second-mode part cannot be attributed to its pair, are returned as they came.
    """
    d = np.arange(3)
    var_a, var_b = sides[2][:, d, d].max(axis=1), sides[5][:, d, d].max(axis=1)
    wide = np.maximum(var_a, var_b) >= WIDE_VARIANCE
    if not wide.any():
        return parts  # the pipeline's narrow fusions: one comparison
    tp, m, P, lw = parts[0]
    main = np.nonzero(wide & np.isfinite(lw))[0]
    cols = [(tp[main], m[main], P[main], lw[main])]
    pair = [main]
    for second in parts[1:]:
        owner = _attribute(sides, log_prior, lw, second, wide)
        if np.any(owner < 0):
            return parts  # cannot tell which pair shares its mass with this part
        cols.append(second)
        pair.append(owner)
    pair = np.concatenate(pair)
    if pair.size == 0:
        return parts
    t_k, m_k, P_k, lw_k = (np.concatenate(c) for c in zip(*cols, strict=True))
    lm = part_masses(sides, pair, t_k, m_k, P_k, lw_k)
    new_lw = np.where(np.isfinite(lm), log_prior[pair] + lm, lw_k)
    out, start = [], 0
    for k, (t_c, m_c, P_c, lw_c) in enumerate([parts[0], *parts[1:]]):
        lw_c = lw_c.copy()
        if k == 0:
            lw_c[main] = new_lw[: len(main)]
            start = len(main)
        else:
            lw_c = new_lw[start : start + len(lw_c)]
            start += len(lw_c)
        out.append((t_c, m_c, P_c, lw_c))
    return out
