"""Fusion: the normalized product of two pose mixtures (independent evidence on one pose).

For every pair of components ``(i, j)`` (all pairs at once, batch-first):

1. Chart change ``A → B`` (exact, projective): ``x_B = φ(x) = g(d, x)``, ``d = x_B(p_A)``.
2. Linearize ``φ`` at ``x_lin`` (Jacobian ``J``): in chart A, ``N_B`` becomes
   ``|det J|⁻¹ N([x;t]; [x_s; μ_Bt], T Σ_B Tᵀ)`` with ``x_s = x_lin − J⁻¹(φ(x_lin) − μ_Br)`` and
   ``T = blkdiag(J⁻¹, I₃)``.
3. Gaussian product: ``N(y; m1, S1) N(y; m2, S2) = N(m1; m2, S1+S2) N(y; m, S)``.
4. Mass ``c = w_A w_B N(m1; m2, S1+S2) |det J|⁻¹ Z(m, S) / (Z_A Z_B)``.
5. Iterated linearization: ``x_lin`` starts at A's mean (the data, never the identity) and moves to
   the posterior mean for ``iterations`` rounds (fewer once it stops moving). Pairs whose mass
   after the first round is negligible against the best pair (``gate``) are dropped then.
6. Re-center the result on its mode; the uniform component multiplies like any proper density:
   ``u_A · pg_j`` is ``pg_j`` restricted to A's box, mass ``w0 w_j P_j(t ∈ box) / (π² V_A)``,
   written as pieces cut at the box faces where the box cuts the component
   (:mod:`mpgpose.mpg.truncation`); ``u_A · u_B`` is uniform on the box intersection.

``log Σ c`` is the log evidence ``log ∫ p_A p_B dS dt``, stored in ``meta["log_evidence"]``.
"""

from __future__ import annotations

import numpy as np

from .. import linalg as la
from ..errors import ValidationError
from ..geometry import chart_change, chart_change_jacobian, to_chart
from ..linalg import logsumexp
from .mixture import LOG_PI2, MPG, Box
from .normalization import log_normalizer
from .recenter import recenter_arrays
from .truncation import truncate_to_box

_LOG_2PI = float(np.log(2.0 * np.pi))
DEFAULT_GATE = 25.0


def _product_in_chart_a(d, x_lin, mA, SA, mB, SB):
    """One linearization of the pair products at ``x_lin``; see the module docstring."""
    phi = chart_change(d, x_lin)
    J = chart_change_jacobian(d, x_lin)
    Jinv = la.inv3(J)
    x_s = x_lin - np.einsum("pij,pj->pi", Jinv, phi - mB[:, :3])
    # S2 = T Σ_B Tᵀ with T = blkdiag(J⁻¹, I), written blockwise.
    S2 = np.empty_like(SB)
    S2[:, :3, :3] = Jinv @ SB[:, :3, :3] @ np.swapaxes(Jinv, 1, 2)
    S2[:, :3, 3:] = Jinv @ SB[:, :3, 3:]
    S2[:, 3:, :3] = np.swapaxes(S2[:, :3, 3:], 1, 2)
    S2[:, 3:, 3:] = SB[:, 3:, 3:]
    m2 = np.concatenate([x_s, mB[:, 3:]], axis=1)
    L = la.cholesky(SA + S2)
    # Gain: m = mA + SA S⁻¹ (m2 − mA), P = SA − SA S⁻¹ SA, with S = SA + S2 = L Lᵀ.
    W = la.solve_lower(L, SA)  # L⁻¹ SA
    z = la.solve_lower(L, m2 - mA)  # L⁻¹ (m2 − mA)
    m = mA + np.einsum("pji,pj->pi", W, z)
    P = SA - np.swapaxes(W, 1, 2) @ W
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    log_overlap = (
        -0.5 * np.sum(z * z, axis=1)
        - np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        - 3.0 * _LOG_2PI
    )
    return m, P, log_overlap - np.log(np.abs(la.det3(J)))


def fuse_pairs(
    tA: np.ndarray,
    mA: np.ndarray,
    SA: np.ndarray,
    tB: np.ndarray,
    mB: np.ndarray,
    SB: np.ndarray,
    iterations: int = 3,
    log_prior: np.ndarray | None = None,
    gate: float = DEFAULT_GATE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Products of paired PGs (``P`` pairs) in chart A.

    Parameters
    ----------
    tA, mA, SA, tB, mB, SB
        Tangent points ``(P,4)``, means ``(P,6)``, covariances ``(P,6,6)`` of both sides.
    iterations
        Linearization rounds (1 = plain linearization at A's mean).
    log_prior
        ``(P,)`` log of ``w_A w_B / (Z_A Z_B)`` per pair, used only for gating.
    gate
        After the first round, pairs whose log mass (with ``log_prior``) is more than ``gate``
        nats below the best pair are dropped (mass ``-inf``): their share of the product is
        below ``e^-gate`` each, and re-linearizing them would cost most of the time.

    Returns
    -------
    mean : (P,6)
        Posterior mean in chart A (not re-centred).
    cov : (P,6,6)
        Posterior covariance.
    log_mass : (P,)
        ``log(N(m1; m2, S1+S2) |det J|⁻¹ Z(m, S))`` — the pair's unnormalized log mass before
        the input weights and normalizers; ``-inf`` for gated pairs and pairs that cannot
        overlap (antipodal tangent points).
    log_z : (P,)
        ``log Z`` of the posterior components (in chart A; 0 where the mass is ``-inf``).
    """
    n_pairs = tA.shape[0]
    m = mA.copy()
    P = SA.copy()
    log_mass = np.full(n_pairs, -np.inf)
    log_z = np.zeros(n_pairs)
    with np.errstate(all="ignore"):
        d = to_chart(tB, tA)  # x_B(p_A), (P,3)
        m1, P1, lm1 = _product_in_chart_a(d, mA[:, :3], mA, SA, mB, SB)
        ok = np.isfinite(lm1) & np.isfinite(m1).all(axis=1) & np.isfinite(P1).all(axis=(1, 2))
        score = lm1 + (0.0 if log_prior is None else log_prior)
        if ok.any():
            ok &= score >= np.max(score[ok]) - gate
        idx = np.nonzero(ok)[0]
        mi, Pi, lmi = m1[idx], P1[idx], lm1[idx]
        dA, mAi, SAi, mBi, SBi = d[idx], mA[idx], SA[idx], mB[idx], SB[idx]
        for _ in range(max(1, iterations) - 1):
            x_prev = mi[:, :3]
            mi, Pi, lmi = _product_in_chart_a(dA, x_prev, mAi, SAi, mBi, SBi)
            if np.max(np.abs(mi[:, :3] - x_prev), initial=0.0) < 1e-12:
                break  # converged: further rounds would not move the linearization point
        lzi = log_normalizer(mi[:, :3], Pi[:, :3, :3])
        lmi = lmi + lzi
    good = np.isfinite(lmi) & np.isfinite(mi).all(axis=1) & np.isfinite(Pi).all(axis=(1, 2))
    idx, mi, Pi, lmi, lzi = idx[good], mi[good], Pi[good], lmi[good], lzi[good]
    m[idx], P[idx], log_mass[idx], log_z[idx] = mi, Pi, lmi, lzi
    return m, P, log_mass, log_z


def fuse(
    a: MPG, b: MPG, *, iterations: int = 3, reduce: bool | dict = True, gate: float = DEFAULT_GATE
) -> MPG:
    """Normalized product of two pose mixtures: the posterior of independent evidence.

    Parameters
    ----------
    a, b
        Mixtures over the same pose (same reference frame).
    iterations
        Rounds of iterated linearization of the chart change (default 3).
    gate
        Pairs more than ``gate`` nats below the best pair after the first round are dropped
        (each carries less than ``e^-gate`` of the best pair's mass).
    reduce
        ``True`` (default) reduces the result with the default settings of
        :func:`mpgpose.mpg.reduction.reduce`; a dict passes its own settings; ``False`` keeps
        all pair products.

    Returns
    -------
    MPG
        The posterior, re-centred; ``meta["log_evidence"]`` is ``log ∫ p_a p_b dS dt`` and
        ``meta["reduction"]`` (when reduced) reports what was pruned and merged.

    Raises
    ------
    ValidationError
        If the product is zero everywhere (e.g. disjoint uniform boxes and no components).
    """
    KA, KB = len(a), len(b)
    ia, ib = np.meshgrid(np.arange(KA), np.arange(KB), indexing="ij")
    ia, ib = ia.ravel(), ib.ravel()
    parts_t, parts_m, parts_c, parts_lw = [], [], [], []
    if ia.size:
        log_prior = a.log_weight[ia] + b.log_weight[ib] - a.log_z[ia] - b.log_z[ib]
        m, P, log_mass, _ = fuse_pairs(
            a.tangent[ia], a.mean[ia], a.cov[ia], b.tangent[ib], b.mean[ib], b.cov[ib],
            iterations, log_prior, gate,
        )  # fmt: skip
        lw = log_prior + log_mass
        parts_t.append(a.tangent[ia])
        parts_m.append(m)
        parts_c.append(P)
        parts_lw.append(lw)
    # Uniform of one side times the components of the other: the components restricted to
    # that side's box (exact mass, pieces cut at the faces; see mpgpose.mpg.truncation).
    for u_side, c_side, n_c in ((a, b, KB), (b, a, KA)):
        if u_side.uniform_log_weight > -np.inf and n_c:
            lw_u = u_side.uniform_log_weight - LOG_PI2 - np.log(u_side.box.volume)
            t_, m_, c_, lw_ = truncate_to_box(
                c_side.tangent, c_side.mean, c_side.cov, c_side.log_weight + lw_u, u_side.box,
                c_side.log_z,
            )  # fmt: skip
            parts_t.append(t_)
            parts_m.append(m_)
            parts_c.append(c_)
            parts_lw.append(lw_)
    lu, box = -np.inf, None
    if a.uniform_log_weight > -np.inf and b.uniform_log_weight > -np.inf:
        box = a.box.intersect(b.box)
        if np.all(box.hi > box.lo):
            lu = (
                a.uniform_log_weight
                + b.uniform_log_weight
                + np.log(box.volume)
                - np.log(a.box.volume)
                - np.log(b.box.volume)
                - LOG_PI2
            )
        else:
            box = None
    if parts_t:
        tangent = np.concatenate(parts_t)
        mean = np.concatenate(parts_m)
        cov = np.concatenate(parts_c)
        lw = np.concatenate(parts_lw)
    else:
        tangent, mean, cov, lw = (
            np.zeros((0, 4)),
            np.zeros((0, 6)),
            np.zeros((0, 6, 6)),
            np.zeros(0),
        )
    keep = np.isfinite(lw)
    tangent, mean, cov, lw = tangent[keep], mean[keep], cov[keep], lw[keep]
    log_evidence = float(logsumexp(np.append(lw, lu)))
    if not np.isfinite(log_evidence):
        raise ValidationError("the two mixtures do not overlap: their product is zero everywhere")
    if len(tangent):
        tangent, mean, cov = recenter_arrays(tangent, mean, cov)
    if box is None and lu == -np.inf:
        box = None
    meta = {"log_evidence": log_evidence}
    out = MPG(tangent, mean, cov, lw - log_evidence, float(lu - log_evidence), box, meta)
    if reduce:
        from .reduction import reduce as reduce_fn

        out = reduce_fn(out, **(reduce if isinstance(reduce, dict) else {}))
        out.meta["log_evidence"] = log_evidence
    return out


def fuse_many(mixtures: list[MPG], **kwargs) -> MPG:
    """Fuse a sequence left to right; ``meta["log_evidence"]`` is the sum of the steps'."""
    if not mixtures:
        raise ValidationError("nothing to fuse: no mixtures given")
    out = mixtures[0].copy()
    total = 0.0
    for m in mixtures[1:]:
        out = fuse(out, m, **kwargs)
        total += out.meta["log_evidence"]
    out.meta["log_evidence"] = total
    return out


__all__ = ["Box", "fuse", "fuse_many", "fuse_pairs"]
