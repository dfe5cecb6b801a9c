"""Fusion: the normalized product of two pose mixtures (independent evidence on one pose).

For every pair of components ``(i, j)`` (all pairs at once, batch-first), in the chart at a
rotation ``r`` close to the pair's posterior mode (both sides are moved there, so the tangent
points may be any distance apart, 180° included):

1. Chart change ``S → r`` (exact, projective): ``x_S = ψ(x) = g(e, x)``, ``e = x_S(r)``.
2. Linearize ``ψ`` at ``x = 0`` (Jacobian ``J``): ``N_S`` becomes
   ``|det J|⁻¹ N([x;t]; [J⁻¹(μ_Sr − e); μ_St], T Σ_S Tᵀ)``, ``T = blkdiag(J⁻¹, I₃)``.
3. Gaussian product: ``N(y; m1, S1) N(y; m2, S2) = N(m1; m2, S1+S2) N(y; m, S)``.
4. Mass ``c = w_A w_B N(m1; m2, S1+S2) |det J_A det J_B|⁻¹ Z(m, S) / (Z_A Z_B)``.
5. Iterate (Gauss–Newton): ``r`` starts on the geodesic between the two mean rotations (the
   data, never the identity; :func:`start_rotation`) and moves to the posterior mean for
   ``iterations`` rounds. Pairs whose mass after the first round is negligible against the best
   pair (``gate``) are dropped then. A final Laplace step at the mode adds the curvature of the
   chart changes weighted by the residuals (Gauss–Newton drops it: 0.04 nats at 40° with Gibbs
   σ 0.3, 0.44 at 120°; with it 0.008 and 0.033, see docs/reasoning.md).
   Pairs more than 90° apart are also started the long way round: near 180° the product has
   two modes, one on each arc; the second is kept where it is a different mode.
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
from ..geometry import chart_change_jacobian, from_chart, quat_distance, skew, to_chart
from ..linalg import logsumexp
from .mixture import LOG_PI2, MPG, Box
from .normalization import log_normalizer
from .recenter import recenter_arrays
from .truncation import truncate_to_box

_LOG_2PI = float(np.log(2.0 * np.pi))
DEFAULT_GATE = 25.0
# Largest Newton decrement² (gᵀH⁻¹g, nats ×2) at which the Laplace step is taken (see fuse_pairs).
LAPLACE_MAX_DECREMENT = 0.1
LAPLACE_NEWTON_STEPS = 4


def _into_chart(r, tS, mS, SS):
    """Side ``S`` written in the chart at ``r``, its chart change linearized at ``r`` itself.

    ``x_S = g(e, x)`` with ``e = x_S(r)``; at ``x = 0`` (the point ``r``) the map is
    ``e + J x``, so ``N_S(e + J x, t) = |det J|⁻¹ N([x; t]; [J⁻¹(μ_Sr − e); μ_St], T Σ_S Tᵀ)``
    with ``T = blkdiag(J⁻¹, I₃)``. Returns ``mean (P,6)``, ``cov (P,6,6)``, ``log|det J| (P,)``.
    """
    e = to_chart(tS, r)
    J = chart_change_jacobian(e, np.zeros_like(e))
    Jinv = la.inv3(J)
    m = np.concatenate([np.einsum("pij,pj->pi", Jinv, mS[:, :3] - e), mS[:, 3:]], axis=1)
    S = np.empty_like(SS)
    S[:, :3, :3] = Jinv @ SS[:, :3, :3] @ np.swapaxes(Jinv, 1, 2)
    S[:, :3, 3:] = Jinv @ SS[:, :3, 3:]
    S[:, 3:, :3] = np.swapaxes(S[:, :3, 3:], 1, 2)
    S[:, 3:, 3:] = SS[:, 3:, 3:]
    return m, S, np.log(np.abs(la.det3(J)))


def _product_at(r, tA, mA, SA, tB, mB, SB):
    """Both sides in the chart at ``r`` and their Gaussian product; see the module docstring.

    Returns the posterior ``mean (P,6)``, ``cov (P,6,6)`` in the chart at ``r`` and
    ``log(N(m1; m2, S1+S2) |det J_A det J_B|⁻¹)`` ``(P,)``.
    """
    m1, S1, ld1 = _into_chart(r, tA, mA, SA)
    m2, S2, ld2 = _into_chart(r, tB, mB, SB)
    L = la.cholesky(S1 + S2)
    # Gain: m = m1 + S1 S⁻¹ (m2 − m1), P = S1 − S1 S⁻¹ S1, with S = S1 + S2 = L Lᵀ.
    W = la.solve_lower(L, S1)  # L⁻¹ S1
    z = la.solve_lower(L, m2 - m1)  # L⁻¹ (m2 − m1)
    m = m1 + np.einsum("pji,pj->pi", W, z)
    P = S1 - np.swapaxes(W, 1, 2) @ W
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    log_overlap = (
        -0.5 * np.sum(z * z, axis=1)
        - np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        - 3.0 * _LOG_2PI
    )
    return m, P, log_overlap - ld1 - ld2


def _side_terms(r, tS, mS, SS):
    """Exact local quadratic of ``−log N_S`` in the chart at ``r`` around ``y = 0``.

    ``y_S(y) = [ψ(x); t]`` with ``ψ(x) = g(e, x)``, ``e = x_S(r)``. With ``ρ = Σ⁻¹ (y_S(0) − μ)``:
    value ``f0 = ½ (y_S(0) − μ)ᵀ ρ``, gradient ``Tᵀ ρ``, Hessian ``Tᵀ Σ⁻¹ T + Σ_k ρ_k ∇²ψ_k``
    (``T = blkdiag(∂ψ, I₃)``), with ``∂²ψ_k/∂x_i∂x_j = M_ki e_j + M_kj e_i + 2 e_k e_i e_j`` at
    ``x = 0`` (``M = I + [e]×``). Also returns ``log det Σ``.
    """
    e = to_chart(tS, r)
    P = len(e)
    M = np.eye(3) + skew(e)
    J = M + e[:, :, None] * e[:, None, :]
    L = la.cholesky(SS)
    res = np.concatenate([e - mS[:, :3], -mS[:, 3:]], axis=1)
    rho = la.cho_solve(L, res)
    f0 = 0.5 * np.sum(res * rho, axis=1)
    T = np.zeros((P, 6, 6))
    T[:, :3, :3] = J
    T[:, 3:, 3:] = np.eye(3)
    grad = np.einsum("pji,pj->pi", T, rho)
    Sinv_T = la.cho_solve(L, T)
    H = np.swapaxes(T, 1, 2) @ Sinv_T
    # Σ_k ρ_k (M_ki e_j + M_kj e_i + 2 e_k e_i e_j)
    Me = np.einsum("pk,pki->pi", rho[:, :3], M)  # Σ_k ρ_k M_ki
    curv = Me[:, :, None] * e[:, None, :]
    curv = curv + np.swapaxes(curv, 1, 2)
    curv += 2.0 * np.sum(rho[:, :3] * e, axis=1)[:, None, None] * (e[:, :, None] * e[:, None, :])
    H[:, :3, :3] += curv
    return f0, grad, H, 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)


def _laplace_at(r, tA, mA, SA, tB, mB, SB):
    """Laplace step of the exact pair product in the chart at ``r`` (near the mode).

    Returns ``mean (P,6)``, ``cov (P,6,6)`` and ``log ∫ N_A N_B`` over the chart's coordinates
    (the normalizer ``Z(mean, cov)`` not included); NaN where the Hessian is not positive
    definite (the caller keeps the Gauss–Newton result there).
    """
    fa, ga, Ha, lda = _side_terms(r, tA, mA, SA)
    fb, gb, Hb, ldb = _side_terms(r, tB, mB, SB)
    H = 0.5 * ((Ha + Hb) + np.swapaxes(Ha + Hb, 1, 2))
    L = la.cholesky(H)
    g = ga + gb
    m = -la.cho_solve(L, g)
    P = la.cho_solve(L, np.broadcast_to(np.eye(6), H.shape))
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    log_det_h = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
    # Newton decrement² of the rotation (t enters exactly quadratically and is solved for):
    # the step's Mahalanobis length under the profile Hessian (P_rr)⁻¹; 0 at the mode.
    step = m[:, :3]
    decrement = np.einsum("pi,pi->p", step, la.cho_solve(la.cholesky(P[:, :3, :3]), step))
    log_mass = (
        -(fa + fb) - 0.5 * np.sum(g * m, axis=1) - 3.0 * _LOG_2PI - 0.5 * (log_det_h + lda + ldb)
    )
    return m, P, log_mass, decrement


def start_rotation(tA, mA, SA, tB, mB, SB, long_way: bool = False) -> np.ndarray:
    """First linearization point ``(P,4)``: on the geodesic between the mean rotations.

    At the fraction ``f = λ_B / (λ_A + λ_B)`` of the way from A's mean rotation to B's
    (``λ = 3 / tr Σ_rr``, a scalar precision), the short way or, with ``long_way``, the other
    way round (angle ``θ − 2π``): two PGs far apart (wide, near 180°) have a product with two
    modes, one on each arc.
    """
    qa, qb = from_chart(tA, mA[:, :3]), from_chart(tB, mB[:, :3])
    u = to_chart(qa, qb)  # Gibbs vector of qa⁻¹ qb (inf only exactly 180° apart)
    n = np.linalg.norm(u, axis=1, keepdims=True)
    axis = np.where(n > 0, u / np.where(n > 0, n, 1.0), np.array([1.0, 0.0, 0.0]))
    axis = np.where(np.isfinite(axis), axis, np.array([1.0, 0.0, 0.0]))
    theta = 2.0 * np.arctan(n)
    if long_way:
        theta = theta - 2.0 * np.pi
    lam_a = 3.0 / np.trace(SA[:, :3, :3], axis1=1, axis2=2)
    lam_b = 3.0 / np.trace(SB[:, :3, :3], axis1=1, axis2=2)
    f = (lam_b / (lam_a + lam_b))[:, None]
    return from_chart(qa, axis * np.tan(0.5 * f * theta))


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
    start: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Products of paired PGs (``P`` pairs), each in the chart at its posterior mode.

    Parameters
    ----------
    tA, mA, SA, tB, mB, SB
        Tangent points ``(P,4)``, means ``(P,6)``, covariances ``(P,6,6)`` of both sides.
    iterations
        Linearization rounds (1 = both sides linearized at A's mean rotation).
    log_prior
        ``(P,)`` log of ``w_A w_B / (Z_A Z_B)`` per pair, used only for gating.
    gate
        After the first round, pairs whose log mass (with ``log_prior``) is more than ``gate``
        nats below the best pair are dropped (mass ``-inf``): their share of the product is
        below ``e^-gate`` each, and re-linearizing them would cost most of the time.
    start
        ``(P,4)`` first linearization points; default :func:`start_rotation` (the short way).

    Returns
    -------
    tangent : (P,4)
        Chart point of each product (its last linearization point, close to the mode).
    mean : (P,6)
        Posterior mean in that chart (rotation part small, not exactly 0).
    cov : (P,6,6)
        Posterior covariance.
    log_mass : (P,)
        ``log(N(m1; m2, S1+S2) |det J_A det J_B|⁻¹ Z(m, S))`` — the pair's unnormalized log
        mass before the input weights and normalizers; ``-inf`` for gated pairs and pairs that
        cannot overlap.
    log_z : (P,)
        ``log Z`` of the posterior components (0 where the mass is ``-inf``).
    """
    n_pairs = tA.shape[0]
    tangent = tA.copy() if start is None else start.copy()
    m = mA.copy()
    P = SA.copy()
    log_mass = np.full(n_pairs, -np.inf)
    log_z = np.zeros(n_pairs)
    with np.errstate(all="ignore"):
        # Start from the data (never the identity): a given start, else between the means.
        r = start_rotation(tA, mA, SA, tB, mB, SB) if start is None else start
        m1, P1, lm1 = _product_at(r, tA, mA, SA, tB, mB, SB)
        ok = np.isfinite(lm1) & np.isfinite(m1).all(axis=1) & np.isfinite(P1).all(axis=(1, 2))
        score = lm1 + (0.0 if log_prior is None else log_prior)
        if ok.any():
            ok &= score >= np.max(score[ok]) - gate
        idx = np.nonzero(ok)[0]
        ri, mi, Pi, lmi = r[idx], m1[idx], P1[idx], lm1[idx]
        tAi, mAi, SAi, tBi, mBi, SBi = tA[idx], mA[idx], SA[idx], tB[idx], mB[idx], SB[idx]
        for _ in range(max(1, iterations) - 1):
            # Move the chart to the posterior mean and linearize both sides there again.
            if np.max(np.abs(mi[:, :3]), initial=0.0) < 1e-12:
                break  # converged: the chart is already at the mode
            ri = from_chart(ri, mi[:, :3])
            mi, Pi, lmi = _product_at(ri, tAi, mAi, SAi, tBi, mBi, SBi)
        # Gauss–Newton ignores the curvature of the chart changes weighted by the residuals
        # (each side's mean is some sd away from the mode); a Laplace step at the mode adds it.
        rl = from_chart(ri, mi[:, :3])
        for _ in range(LAPLACE_NEWTON_STEPS):  # Newton with the exact Hessian, to the mode
            ml, Pl, lml, dec = _laplace_at(rl, tAi, mAi, SAi, tBi, mBi, SBi)
            if not np.any(dec > LAPLACE_MAX_DECREMENT):
                break
            rl = np.where(np.isfinite(ml[:, :3]).all(axis=1, keepdims=True),
                          from_chart(rl, ml[:, :3]), rl)  # fmt: skip
        use = np.isfinite(lml) & np.isfinite(ml).all(axis=1) & np.isfinite(Pl).all(axis=(1, 2))
        # The step is a local correction, valid only at the mode: where Gauss–Newton has not
        # reached it (pairs many sd apart, e.g. a wrong match against the truth), the quadratic
        # extrapolation ½ gᵀH⁻¹g can add thousands of nats to a pair that has none.
        use &= dec <= LAPLACE_MAX_DECREMENT
        ri[use], mi[use], Pi[use], lmi[use] = rl[use], ml[use], Pl[use], lml[use]
        lzi = log_normalizer(mi[:, :3], Pi[:, :3, :3])
        lmi = lmi + lzi
    good = np.isfinite(lmi) & np.isfinite(mi).all(axis=1) & np.isfinite(Pi).all(axis=(1, 2))
    idx, ri, mi, Pi, lmi, lzi = idx[good], ri[good], mi[good], Pi[good], lmi[good], lzi[good]
    tangent[idx], m[idx], P[idx], log_mass[idx], log_z[idx] = ri, mi, Pi, lmi, lzi
    return tangent, m, P, log_mass, log_z


def _second_modes(sides, tp, m, P, log_mass, iterations, log_prior, gate):
    """Products of pairs whose mean rotations are more than 90° apart, started the long way.

    Two PGs far apart can have a product with two modes (near 180°: one on each arc between
    them). The long-way start is kept only where it converged to another mode than the short
    way (Mahalanobis distance of the rotations > 3 under the short way's posterior).
    Returns ``(tangent, mean, cov, log_weight)`` of the extra products, or ``None``.
    """
    tA, mA, SA, tB, mB, SB = sides
    with np.errstate(all="ignore"):
        sep = quat_distance(from_chart(tA, mA[:, :3]), from_chart(tB, mB[:, :3]))
    far = np.nonzero((sep > 0.5 * np.pi) & np.isfinite(log_mass))[0]
    if far.size == 0:
        return None
    sub = tuple(x[far] for x in sides)
    start = start_rotation(*sub, long_way=True)
    lp = None if log_prior is None else log_prior[far]
    t2, m2, P2, lm2, _ = fuse_pairs(*sub, iterations, lp, gate, start)
    with np.errstate(all="ignore"):
        x = to_chart(from_chart(tp[far], m[far, :3]), from_chart(t2, m2[:, :3]))
        d2 = np.einsum("pi,pi->p", x, np.linalg.solve(P[far, :3, :3], x[..., None])[..., 0])
    new = np.isfinite(lm2) & ~(d2 <= 9.0)
    if not new.any():
        return None
    lw2 = (0.0 if log_prior is None else lp) + lm2
    return t2[new], m2[new], P2[new], lw2[new]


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
        sides = (a.tangent[ia], a.mean[ia], a.cov[ia], b.tangent[ib], b.mean[ib], b.cov[ib])
        tp, m, P, log_mass, _ = fuse_pairs(*sides, iterations, log_prior, gate)
        parts_t.append(tp)
        parts_m.append(m)
        parts_c.append(P)
        parts_lw.append(log_prior + log_mass)
        second = _second_modes(sides, tp, m, P, log_mass, iterations, log_prior, gate)
        if second is not None:
            for part, val in zip((parts_t, parts_m, parts_c, parts_lw), second, strict=True):
                part.append(val)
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
