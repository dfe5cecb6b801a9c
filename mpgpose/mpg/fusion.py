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
   two modes, one on each arc; the second is kept where it is a different mode (not searched
   where a bound from the angle alone puts the pair's whole product ``gate`` nats below the
   heaviest part: the pipeline's wrong matches, see :func:`_mass_bound`).
6. Re-center the result on its mode; the uniform component multiplies like any proper density:
   ``u_A · pg_j`` is ``pg_j`` restricted to A's box, mass ``w0 w_j P_j(t ∈ box) / (π² V_A)``,
   written as pieces cut at the box faces where the box cuts the component
   (:mod:`mpgpose.mpg.truncation`); ``u_A · u_B`` is uniform on the box intersection.

``log Σ c`` is the log evidence ``log ∫ p_A p_B dS dt``, stored in ``meta["log_evidence"]``.
"""

from __future__ import annotations

import math

import numpy as np

from .. import linalg as la
from ..errors import ValidationError
from ..linalg import logsumexp
from .fastchart import CONJ_LEFT, from_chart_fast, skew_fast, to_chart_fast
from .mixture import LOG_PI2, MPG, Box
from .normalization import log_normalizer
from .recenter import recenter_arrays
from .truncation import truncate_to_box
from .wide_fusion import refine_wide

_LOG_2PI = float(np.log(2.0 * np.pi))
DEFAULT_GATE = 25.0
# Most pairs fused in one batch (about 6 kB each: 380 MB traced peak for 256 × 256); larger
# products go in chunks of this many pairs.
DEFAULT_CHUNK_PAIRS = 1 << 16
# Largest Newton decrement² (gᵀH⁻¹g, nats ×2) at which the Laplace step is taken (see fuse_pairs).
LAPLACE_MAX_DECREMENT = 0.1
LAPLACE_NEWTON_STEPS = 4


# The pipeline fuses 1×1 and 2×1 pairs, so every numpy call counts, not the flops: the geometry
# is a few matmuls (mpgpose.mpg.fastchart), LAPACK is called through its bare gufuncs
# (mpgpose.linalg.cholesky_nan / inv_nan / det_nan), and the whole call runs under one
# np.errstate. Coordinates are [x; t] throughout (rotation first, as everywhere else).
_I3 = np.eye(3)
_sum = np.add.reduce  # ndarray.sum adds a Python-level wrapper: a third of its cost here
# Gauss–Newton has converged once every pair's rotation step is below this decrement² (0.001 sd).
# Every evaluation gives the Laplace step at the same linearization too (a rank-3 correction of
# the Gauss–Newton product, see _gn_product): where Gauss–Newton has converged (or the Laplace
# step's own decrement is below this), the Newton steps to the Laplace mode start there, and no
# further evaluation is needed.
_GN_DECREMENT = 1e-6


def _sides(tA, mA, SA, tB, mB, SB, pairs=None):
    """What every linearization of both sides needs, computed once per call of fuse_pairs.

    Side axis first (``0``: A, ``1``: B), coordinates ``[x; t]``: ``L(t*) (2,P,4,4)``, ``μ
    (2,P,6)``, the rotation rows of ``Σ⁻¹`` (``(2,P,3,6)``), those rows times ``−μ``
    (``(2,P,3)``, the residual's part that does not move with the chart) and ``Σ (2,P,6,6)``.
    ``pairs``: ``(cov_A (K_A,6,6), cov_B (K_B,6,6), i_A (P,), i_B (P,))`` when the pairs are
    all pairs of two mixtures: ``Σ⁻¹`` is then inverted per component, not per pair.
    """
    P = tA.shape[0]
    t, mu, S = np.empty((2, P, 4)), np.empty((2, P, 6)), np.empty((2, P, 6, 6))
    t[0], t[1], mu[0], mu[1], S[0], S[1] = tA, tB, mA, mB, SA, SB
    if pairs is None:
        s_inv_x = la.inv_nan(S)[:, :, :3]
    else:
        s_inv_x = np.empty((2, P, 3, 6))
        s_inv_x[0] = la.inv_nan(pairs[0])[:, :3][pairs[2]]
        s_inv_x[1] = la.inv_nan(pairs[1])[:, :3][pairs[3]]
    rho0 = -(s_inv_x @ mu[..., None])[..., 0]
    lc = (t @ CONJ_LEFT).reshape(2, P, 4, 4)
    return lc, mu, s_inv_x, rho0, S


def _subset(pre, idx):
    """The pairs ``idx`` of :func:`_sides`' arrays."""
    return tuple(x[:, idx] for x in pre)


# Pairs evaluated per pass of _gn_batch: a 1024-pair pass keeps its ~40 temporaries
# ((2,P,6,6) float64: 0.6 MB each) in cache; one pass over all 65,536 pairs of a 256 × 256
# product (75 MB each) took 2.7 s against 1.6 s in passes of 1024 (2.0 s in passes of 4096;
# one run, load average 12), memory bandwidth and page faults being the limit.
_EVAL_CHUNK = 1024


def _gn_product(r, pre, exact: bool = False):
    """:func:`_gn_batch` in passes of at most ``_EVAL_CHUNK`` pairs (same results)."""
    n = r.shape[0]
    if n <= _EVAL_CHUNK:
        return _gn_batch(r, pre, exact)
    outs = [_gn_batch(r[s : s + _EVAL_CHUNK], tuple(x[:, s : s + _EVAL_CHUNK] for x in pre),
                      exact) for s in range(0, n, _EVAL_CHUNK)]  # fmt: skip
    gn = tuple(np.concatenate([o[0][i] for o in outs]) for i in range(4))
    lap = tuple(np.concatenate([o[1][i] for o in outs]) for i in range(4)) if exact else None
    return gn, lap


def _gn_batch(r, pre, exact: bool = False):
    """Gauss–Newton product of both sides linearized at ``r (P,4)``, in covariance form, and
    (``exact``) the Laplace step at the same linearization.

    ``x_S = ψ(x) = g(e, x)``, ``e = x_S(r)``, is ``e + J x`` at ``x = 0``, ``J⁻¹ = (I −
    [e]×)/(1+|e|²)`` and ``|det J| = (1+|e|²)²``: side ``S`` is ``|det J|⁻¹ N(y; [J⁻¹(μ_x −
    e); μ_t], T Σ Tᵀ)``, ``T = blkdiag(J⁻¹, I₃)``, and the product ``N(m1; m2, S1+S2) N(y; m,
    P)``. (The information form loses everything to cancellation where ``r`` is near 180° from
    a tangent point, ``|e|`` ~ 1e5, as a start rotation can be; this form does not.)

    The exact Hessian adds ``C = Σ_S Σ_k ρ_k ∇²ψ_k`` to the rotation block of ``P⁻¹``, ``ρ =
    Σ⁻¹ (y_S(0) − μ)``, ``∂²ψ_k/∂x_i∂x_j = M_ki
    e_j + M_kj e_i + 2 e_k e_i e_j``, ``M = I + [e]×``: the chart changes' curvature weighted
    by the residuals, which Gauss–Newton drops. (``ρ`` is taken at ``y = 0``, ``t = 0``
    included, as before; see the note in the code.)
    A rank-3 update: with ``Q = P_xx⁻¹`` and ``M = Q + C`` (the exact Hessian's Schur
    complement on the rotation; not positive definite → NaN), ``A = P_{·x} Q`` and ``g = Q
    m_x``, the exact step has rotation covariance ``M⁻¹``, mean ``m + A (M⁻¹ g − m_x)``,
    covariance ``P + A (M⁻¹ − P_xx) Aᵀ``, decrement² ``gᵀ M⁻¹ g`` and log mass ``lm − ½ (gᵀ
    m_x − gᵀ M⁻¹ g) − ½ log det(M P_xx)`` (Woodbury and the determinant lemma).

    Returns ``(mean (P,6), cov (P,6,6), log mass (no Z), decrement²)`` of the Gauss–Newton
    product (decrement² ``m_xᵀ P_xx⁻¹ m_x``) and the same four for the Laplace step, or
    ``None`` without ``exact``.
    """
    lc, mu0, s_inv_x, rho0, S = pre
    u = (lc @ r[:, :, None])[..., 0]  # t_S* ⊗ r, (2,P,4)
    e = u[..., 1:] / u[..., :1]  # x_S(r), (2,P,3)
    n2 = 1.0 + _sum(e * e, axis=-1)
    sk = skew_fast(e)
    j_inv = (_I3 - sk) / n2[..., None, None]
    mu = mu0.copy()
    mu[..., :3] = (j_inv @ (mu0[..., :3] - e)[..., None])[..., 0]
    T = np.zeros(S.shape)
    T[..., :3, :3] = j_inv
    T[..., 3:, 3:] = _I3
    SS = T @ S @ T.swapaxes(-1, -2)
    S1, d = SS[0], mu[1] - mu[0]
    St_inv, det_st = la.inv_det(S1 + SS[1])
    K = S1 @ St_inv
    m = mu[0] + (K @ d[:, :, None])[:, :, 0]
    P = S1 - K @ S1
    quad = _sum(d * (St_inv @ d[:, :, None])[:, :, 0], axis=1)
    # log N(m1; m2, S1+S2) |det J_A det J_B|⁻¹ (det St > 0: a sum of two PD matrices)
    log_mass = -0.5 * (np.log(det_st) + quad) - 3.0 * _LOG_2PI - 2.0 * _sum(np.log(n2), axis=0)
    P_xx, mx = P[:, :3, :3], m[:, :3]
    Q, det_pxx = la.inv_det(P_xx)
    g = (Q @ mx[:, :, None])[:, :, 0]
    dec = _sum(mx * g, axis=1)
    gn = (m, P, log_mass, dec)
    if not exact:
        return gn, None
    A = P[:, :, :3] @ Q
    # Residuals at the chart point y = 0 (x = 0, t = 0), as the information form before it took
    # them. The mode's translation t̂ = m_t − A_t m_x is the right point (at t = 0 a side whose
    # rotation and translation correlate puts its lever arm into C; see docs/reasoning.md §7),
    # but it moves two saltbox_rgbd poses by 0.5-1° (not yet re-validated): kept as it was.
    rho = rho0 + (s_inv_x[..., :3] @ e[..., None])[..., 0]  # (Σ⁻¹ (y_S(0) − μ))_x, (2,P,3)
    me = rho + (rho[..., None, :] @ sk)[..., 0, :]  # Σ_k ρ_k M_ki
    c = me[..., :, None] * e[..., None, :]
    c = (
        c
        + c.swapaxes(-1, -2)
        + (2.0 * _sum(rho * e, axis=-1))[..., None, None] * (e[..., :, None] * e[..., None, :])
    )
    M = Q + c[0] + c[1]
    M_inv, log_det_m = la.inv_logdet_pd(M)  # NaN where the exact Hessian is not PD
    h = (M_inv @ g[:, :, None])[:, :, 0]  # the exact step's rotation mean
    dec_e = _sum(g * h, axis=1)
    me_ = m + (A @ (h - mx)[:, :, None])[:, :, 0]
    Pe = P + A @ (M_inv - P_xx) @ A.swapaxes(1, 2)
    log_det = log_det_m + np.log(det_pxx)
    lm_e = log_mass - 0.5 * (dec - dec_e + log_det)
    return gn, (me_, Pe, lm_e, dec_e)


def _finite(m, P, lm):
    """Pairs whose mean, covariance and mass are all finite (one sum: NaN and inf propagate)."""
    return np.isfinite(lm + _sum(m, axis=1) + _sum(P, axis=(1, 2)))


def _mean_rotation(t, m):
    """``from_chart(t, m[:, :3])``; ``t`` itself for re-centred components (exactly equal)."""
    return from_chart_fast(t, m[:, :3]) if np.count_nonzero(m[:, :3]) else t


def _mean_rotations(tA, mA, SA, tB, mB, SB):
    """Mean rotations ``qa, qb (P,4)``, the Gibbs vector ``u`` of ``qa⁻¹ qb`` (inf only
    exactly 180° apart), their angle ``θ ∈ [0, π]`` and the fraction ``λ_B / (λ_A + λ_B)``."""
    qa, qb = _mean_rotation(tA, mA), _mean_rotation(tB, mB)
    u = to_chart_fast(qa, qb)
    theta = 2.0 * np.arctan(np.sqrt(_sum(u * u, axis=1)))
    # λ = 3 / tr Σ_rr: λ_B / (λ_A + λ_B) = tr_A / (tr_A + tr_B)
    tr_a = SA[:, :3, :3].trace(axis1=1, axis2=2)
    return qa, u, theta, tr_a / (tr_a + SB[:, :3, :3].trace(axis1=1, axis2=2))


def _start_from(qa, u, theta, frac, long_way: bool) -> np.ndarray:
    """The point ``frac`` of the way along the geodesic from ``qa`` (see start_rotation)."""
    angle = theta - 2.0 * np.pi if long_way else theta
    s = np.tan(0.5 * frac * angle)
    # axis · tan(fθ/2) = u · tan(fθ/2) / |u| (|u| = tan(θ/2)); at |u| = 0 or ∞ the axis is x
    x = u * (s / np.tan(0.5 * theta))[:, None]
    if not np.isfinite(_sum(x, axis=None)):
        bad = ~np.isfinite(_sum(x, axis=1))
        x[bad] = 0.0
        x[bad, 0] = s[bad]
    return from_chart_fast(qa, x)


def start_rotation(tA, mA, SA, tB, mB, SB, long_way: bool = False) -> np.ndarray:
    """First linearization point ``(P,4)``: on the geodesic between the mean rotations.

    At the fraction ``f = λ_B / (λ_A + λ_B)`` of the way from A's mean rotation to B's
    (``λ = 3 / tr Σ_rr``, a scalar precision), the short way or, with ``long_way``, the other
    way round (angle ``θ − 2π``): two PGs far apart (wide, near 180°) have a product with two
    modes, one on each arc.
    """
    with np.errstate(all="ignore"):
        return _start_from(*_mean_rotations(tA, mA, SA, tB, mB, SB), long_way)


def _converged(gn, lap):
    """Pairs whose Gauss–Newton step, or the Laplace step at the same point, is below
    ``_GN_DECREMENT`` (the chart is at the mode; another round changes nothing)."""
    return np.minimum(gn[3], lap[3]) <= _GN_DECREMENT  # (NaN: not converged)


def _gauss_newton(r, pre, iterations, log_prior, gate):
    """Gauss–Newton rounds from ``r``; pairs gated after the first (see fuse_pairs).

    Every round also gives the Laplace step at its linearization (see :func:`_gn_product`).
    Returns the kept pairs' indices and :func:`_sides` arrays, the last chart point, the
    Gauss–Newton product there ``(m, P, log_mass, dec)`` and the Laplace step there (``None``
    where some pair has not converged: :func:`_laplace` then starts one move further).
    """
    gn, lap = _gn_product(r, pre, exact=True)
    ok = _finite(*gn[:3])
    if len(ok) > 1 or not ok[0]:
        score = gn[2] + (0.0 if log_prior is None else log_prior)
        if ok.any():
            ok &= score >= np.max(score[ok]) - gate
    idx = np.nonzero(ok)[0]
    if idx.size < len(ok):
        r, pre = r[idx], _subset(pre, idx)
        gn, lap = tuple(x[idx] for x in gn), tuple(x[idx] for x in lap)
    if idx.size == 0:
        return idx, pre, r, gn, None
    done = _converged(gn, lap)
    for _ in range(max(1, iterations) - 1):
        if np.count_nonzero(done) == len(done):
            return idx, pre, r, gn, lap
        # Move the chart to the posterior mean and linearize both sides there again.
        r = from_chart_fast(r, gn[0][:, :3])
        gn, lap = _gn_product(r, pre, exact=True)
        done = _converged(gn, lap)
    return idx, pre, r, gn, (lap if np.count_nonzero(done) == len(done) else None)


def _laplace(r, gn, lap, pre):
    """Newton steps with the exact Hessian, and the Laplace approximation where they converged
    (decrement² ≤ LAPLACE_MAX_DECREMENT); the Gauss–Newton product ``gn`` at ``r`` elsewhere.

    ``lap``: the Laplace step already evaluated at ``r`` (else it starts at the Gauss–Newton
    mean). Gauss–Newton ignores the curvature of the chart changes weighted by the residuals
    (each side's mean is some sd away from the mode); the Laplace step at the mode adds it.
    Where Gauss–Newton has not reached the mode (pairs many sd apart, e.g. a wrong match
    against the truth) the quadratic extrapolation ½ gᵀH⁻¹g can add thousands of nats to a
    pair that has none: the Gauss–Newton result is kept there.
    """
    rl = r
    if lap is None:
        rl = from_chart_fast(r, gn[0][:, :3])
        lap = _gn_product(rl, pre, exact=True)[1]
    ml, Pl, lml, dec = lap
    for _ in range(LAPLACE_NEWTON_STEPS - 1):
        if not np.count_nonzero(dec > LAPLACE_MAX_DECREMENT):
            break
        rl = np.where(np.isfinite(ml[:, :3]).all(axis=1, keepdims=True),
                      from_chart_fast(rl, ml[:, :3]), rl)  # fmt: skip
        ml, Pl, lml, dec = _gn_product(rl, pre, exact=True)[1]
    use = _finite(ml, Pl, lml) & (dec <= LAPLACE_MAX_DECREMENT)
    if use.all():
        return rl, ml, Pl, lml
    r, m, P, lm = r.copy(), gn[0].copy(), gn[1].copy(), gn[2].copy()
    r[use], m[use], P[use], lm[use] = rl[use], ml[use], Pl[use], lml[use]
    return r, m, P, lm


def _fuse_pairs(tA, mA, SA, tB, mB, SB, iterations, log_prior, gate, start, pre=None,
                z_rows=None):  # fmt: skip
    """:func:`fuse_pairs` without its error state (the caller sets all="ignore").

    ``pre``: :func:`_sides` of these pairs, if already computed. ``z_rows``: ``(mean_r (n,3),
    cov_rr (n,3,3))`` of other components whose ``log Z`` is wanted too: they join the
    posterior's in one :func:`log_normalizer` call (on 1-pair batches each call costs as much
    as a Gauss–Newton round) and come back as a sixth result ``(n,)``.
    """
    n_pairs = tA.shape[0]
    # Start from the data (never the identity): a given start, else between the means.
    if start is None:
        start = _start_from(*_mean_rotations(tA, mA, SA, tB, mB, SB), long_way=False)
    pre = _sides(tA, mA, SA, tB, mB, SB) if pre is None else pre
    idx, pre, r, gn, lap = _gauss_newton(start, pre, iterations, log_prior, gate)
    if idx.size:
        r, m, P, lm = _laplace(r, gn, lap, pre)
        rows = (
            (m[:, :3], P[:, :3, :3])
            if z_rows is None
            else (np.concatenate([m[:, :3], z_rows[0]]), np.concatenate([P[:, :3, :3], z_rows[1]]))
        )
        lz = log_normalizer(*rows)
        z_extra, lz = lz[len(m) :], lz[: len(m)]
        lm = lm + lz
        P = 0.5 * (P + P.swapaxes(1, 2))
        good = _finite(m, P, lm)
        if idx.size == n_pairs and good.all():  # every pair kept: no scatter
            out = r, m, P, lm, lz
            return out if z_rows is None else (*out, z_extra)
    tangent = start.copy()
    mean, cov = mA.copy(), SA.copy()
    log_mass, log_z = np.full(n_pairs, -np.inf), np.zeros(n_pairs)
    if idx.size:
        idx = idx[good]
        tangent[idx], mean[idx], cov[idx] = r[good], m[good], P[good]
        log_mass[idx], log_z[idx] = lm[good], lz[good]
    elif z_rows is not None:
        z_extra = log_normalizer(*z_rows)
    out = tangent, mean, cov, log_mass, log_z
    return out if z_rows is None else (*out, z_extra)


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
        Most Gauss–Newton linearization rounds (1 = both sides linearized at the start
        only); they stop once every pair's step is below 0.001 sd.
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
        ``log(∫ N_A N_B Z(m, S))`` over the chart — the pair's unnormalized log mass before
        the input weights and normalizers; ``-inf`` for gated pairs and pairs that cannot
        overlap.
    log_z : (P,)
        ``log Z`` of the posterior components (0 where the mass is ``-inf``).
    """
    with np.errstate(all="ignore"):
        return _fuse_pairs(tA, mA, SA, tB, mB, SB, iterations, log_prior, gate, start)


# Pairs probed first by _gate_pairs (the best bounded): their scores set the gate's floor.
_GATE_PROBE = 1024
# Split points tried by _mass_bound: fractions of the angle between the two means.
_BOUND_SPLITS = np.linspace(0.0, 1.0, 17)


def _mass_bound(sides, theta, log_prior, far):
    """Upper bound on ``log(w_A w_B ∫ pg_A pg_B)`` of the pairs ``far`` (bool, ``(P,)``), all
    modes of the product together, from the angle ``θ`` between the mean rotations alone.

    For any ``α ∈ [0, 1]`` every rotation is at least ``αθ`` from A's mean or ``(1 − α)θ``
    from B's, so ``∫ pg_A pg_B ≤ s_A(αθ) + s_B((1 − α)θ)``, ``s(δ)`` the largest value of the
    PG at least ``δ`` from its mean: at most ``(2π)⁻³ |Σ|^(−½) exp(−ρ² / (2 λ)) / Z``
    (``λ`` the largest eigenvalue of ``Σ_rr``) with ``ρ`` the least chart distance
    ``|x − μ_r|`` of such a rotation: at least ``δ/2`` (the Gibbs chart stretches rotation
    angles by at most 2) and at least ``tan((δ − γ)/2) − |μ_r|``, ``γ = 2 atan|μ_r|`` the angle
    between the tangent point and the mean (``tan(δ/2)`` for a re-centred PG). The least
    bound over ``α`` (a grid) is returned, ``(n,)``; ``log_prior`` holds
    ``log(w_A w_B / (Z_A Z_B))`` (dividing each term by both ``Z ≤ 1`` only loosens it).
    """
    ca = _bound_constants(sides[1][far], sides[2][far])
    cb = _bound_constants(sides[4][far], sides[5][far])
    return _bound_from(theta[far], log_prior[far], ca, cb)


def _bound_constants(mean, cov):
    """Per component, what :func:`_mass_bound` needs: ``log|Σ|``, the largest eigenvalue of
    ``Σ_rr`` and ``|μ_r|``, each ``(n,)``."""
    log_det = 2.0 * np.log(la.cholesky_nan(cov).diagonal(axis1=1, axis2=2)).sum(axis=1)
    lam = np.linalg.eigvalsh(cov[:, :3, :3])[:, -1]  # far pairs are rare: one call
    return log_det, lam, np.sqrt((mean[:, :3] ** 2).sum(axis=1))


def _translation_bound(theta, dist, log_prior, ca, cb, lt_a, lt_b):
    """A second bound like :func:`_bound_from`, with the translations too: every pose is at
    least ``αθ`` from A's mean rotation or ``(1 − α)θ`` from B's, and at least ``βD`` from A's
    mean translation or ``(1 − β)D`` from B's (``D = dist``), so the four regions each bound
    the product by one side's largest value there (``yᵀΣ⁻¹y`` is at least each block's
    ``|y_r|²/λ_r``, ``|y_t|²/λ_t``; ``lt``: largest eigenvalues of ``Σ_tt``). ``α``, ``β``
    balance the two sides' spreads. Returns ``(n,)``.
    """
    (da, ra, mua), (db, rb, mub) = ca, cb
    al = np.sqrt(ra) / (np.sqrt(ra) + np.sqrt(rb))
    be = np.sqrt(lt_a) / (np.sqrt(lt_a) + np.sqrt(lt_b))
    qa, qb = [], []
    for lam, mu, delta, out in ((ra, mua, al * theta, qa), (rb, mub, (1.0 - al) * theta, qb)):
        far_p = np.clip(delta - 2.0 * np.arctan(mu), 0.0, np.pi)
        rho = np.maximum(0.5 * delta, np.tan(0.5 * far_p) - mu)
        out.append(0.5 * rho**2 / lam)
    qa.append(0.5 * (be * dist) ** 2 / lt_a)
    qb.append(0.5 * ((1.0 - be) * dist) ** 2 / lt_b)
    ca0, cb0 = -0.5 * da, -0.5 * db
    regions = np.stack([ca0 - np.maximum(*qa), cb0 - np.maximum(*qb),
                        np.minimum(ca0 - qa[0], cb0 - qb[1]),
                        np.minimum(cb0 - qb[0], ca0 - qa[1])])  # fmt: skip
    return log_prior - 3.0 * _LOG_2PI + logsumexp(regions, axis=0)


def _bound_from(theta, log_prior, ca, cb):
    """:func:`_mass_bound` from the angles ``θ (n,)``, the log priors and both sides'
    :func:`_bound_constants` (gathered per pair)."""
    th = theta[:, None] * _BOUND_SPLITS  # (n, G) angle from A's mean
    terms = []
    for (log_det, lam, mu), delta in ((ca, th), (cb, theta[:, None] - th)):
        mu = mu[:, None]
        far_p = np.clip(delta - 2.0 * np.arctan(mu), 0.0, np.pi)  # least angle from the tangent
        rho = np.maximum(0.5 * delta, np.tan(0.5 * far_p) - mu)
        terms.append(-0.5 * log_det[:, None] - 0.5 * rho**2 / lam[:, None])
    return log_prior - 3.0 * _LOG_2PI + np.logaddexp(*terms).min(axis=1)


def _second_modes(sides, geo, tp, m, P, log_mass, iterations, log_prior, gate, pre, best):
    """Products of pairs whose mean rotations are more than 90° apart, started the long way.

    Two PGs far apart can have a product with two modes (near 180°: one on each arc between
    them). The long-way start is kept only where it converged to another mode than the short
    way (Mahalanobis distance of the rotations > 3 under the short way's posterior).
    ``geo``: :func:`_mean_rotations` of ``sides``; ``pre``: their :func:`_sides`. Pairs whose
    whole product is bounded (:func:`_mass_bound`) more than ``gate`` nats below ``best`` (the
    heaviest part of the fusion so far, log weight) are not searched: like gated pairs, they
    hold less than ``e^-gate`` of it (the pipeline's wrong matches, 10⁴ nats below). Returns
    ``(tangent, mean, cov, log_weight)`` of the extra products, or ``None``. Runs under the
    caller's ``np.errstate(all="ignore")``.
    """
    far = (geo[2] > 0.5 * np.pi) & np.isfinite(log_mass)
    if np.count_nonzero(far):
        far[far] = _mass_bound(sides, geo[2], log_prior, far) >= best - gate
    far = np.nonzero(far)[0]
    if far.size == 0:
        return None
    sub = tuple(x[far] for x in sides)
    start = _start_from(*(x[far] for x in geo), long_way=True)
    lp = None if log_prior is None else log_prior[far]
    t2, m2, P2, lm2, _ = _fuse_pairs(*sub, iterations, lp, gate, start, _subset(pre, far))
    x = to_chart_fast(from_chart_fast(tp[far], m[far, :3]), from_chart_fast(t2, m2[:, :3]))
    d2 = np.einsum("pi,pi->p", x, (la.inv_nan(P[far, :3, :3]) @ x[..., None])[..., 0])
    new = np.isfinite(lm2) & ~(d2 <= 9.0)
    if not new.any():
        return None
    lw2 = (0.0 if log_prior is None else lp) + lm2
    return t2[new], m2[new], P2[new], lw2[new]


def _pair_parts(a: MPG, b: MPG, iterations: int, gate: float, floor: float = -np.inf) -> list:
    """Products of every component pair (and second modes): ``[(t, m, c, lw), ...]``.

    ``floor``: the largest log weight of the fusion's other parts (the uniform products),
    which gates the search for second modes. Runs under the caller's
    ``np.errstate(all="ignore")``."""
    KA, KB = len(a), len(b)
    if KA == 0 or KB == 0:
        return []
    if KA == 1 and KB == 1:  # the pipeline's common case: no gather
        sides = (a.tangent, a.mean, a.cov, b.tangent, b.mean, b.cov)
    else:
        _input_log_z(a, b)
        ia, ib = np.divmod(np.arange(KA * KB), KB)  # pair k is (k // K_B, k % K_B)
        sides = (a.tangent[ia], a.mean[ia], a.cov[ia], b.tangent[ib], b.mean[ib], b.cov[ib])
    geo = _mean_rotations(*sides)
    start = _start_from(*geo, long_way=False)
    pre = _sides(*sides) if KA == 1 and KB == 1 else _sides(*sides, pairs=(a.cov, b.cov, ia, ib))
    if KA == 1 and KB == 1:
        # One pair: the gate cannot drop it, so the prior is not needed before the product, and
        # the inputs' normalizers (when not known yet) join the posterior's in one call.
        rows = [m for m in (a, b) if "log_z" not in m._cache]
        z_rows = None
        if rows:
            z_rows = (np.concatenate([m.mean[:, :3] for m in rows]),
                      np.concatenate([m.cov[:, :3, :3] for m in rows]))  # fmt: skip
        res = _fuse_pairs(*sides, iterations, None, gate, start, pre, z_rows)
        tp, m, P, log_mass = res[:4]
        for k, mix in enumerate(rows):
            mix._cache["log_z"] = res[5][k : k + 1]
        log_prior = a.log_weight + b.log_weight - a.log_z - b.log_z
    else:
        log_prior = a.log_weight[ia] + b.log_weight[ib] - a.log_z[ia] - b.log_z[ib]
        tp, m, P, log_mass, _ = _fuse_pairs(*sides, iterations, log_prior, gate, start, pre)
    lw = log_prior + log_mass
    best = max(floor, float(lw.max()))
    parts = [(tp, m, P, lw)]
    second = _second_modes(sides, geo, tp, m, P, log_mass, iterations, log_prior, gate, pre, best)
    if second is not None:
        parts.append(second)
    return refine_wide(parts, sides, log_prior)  # wide pairs' masses by quadrature


def _chunk_sides(a: MPG, b: MPG, k: np.ndarray) -> tuple:
    """Both sides of the flat pair indices ``k`` (pair ``k`` is ``(k // K_B, k % K_B)``), their
    log prior ``log(w_A w_B / (Z_A Z_B))`` and :func:`_mean_rotations`."""
    ia, ib = np.divmod(k, len(b))
    sides = (a.tangent[ia], a.mean[ia], a.cov[ia], b.tangent[ib], b.mean[ib], b.cov[ib])
    log_prior = a.log_weight[ia] + b.log_weight[ib] - a.log_z[ia] - b.log_z[ib]
    return sides, log_prior, _mean_rotations(*sides)


def _first_round_scores(a: MPG, b: MPG, k: np.ndarray, chunk: int) -> np.ndarray:
    """Gating scores of the flat pairs ``k`` after the first Gauss–Newton round (log mass with
    the prior, ``-inf`` where not finite), the number :func:`_gauss_newton` gates on,
    computed ``chunk`` pairs at a time."""
    score = np.empty(len(k))
    for s in range(0, len(k), chunk):
        sides, log_prior, geo = _chunk_sides(a, b, k[s : s + chunk])
        (m, P, lm, _), _ = _gn_product(_start_from(*geo, long_way=False), _sides(*sides))
        score[s : s + len(lm)] = np.where(_finite(m, P, lm), lm + log_prior, -np.inf)
    return score


def _gate_pairs(a: MPG, b: MPG, gate: float, chunk: int) -> tuple[np.ndarray, float]:
    """The flat pairs that pass the gate as in one batch, and the best first-round score.

    Every pair's whole product is bounded first from the angle between its mean rotations
    (:func:`_bound_from`, a few flops per pair): the first-round scores of the 1024 best
    bounded pairs give a floor for the best score, and only pairs whose bound reaches that
    floor − ``gate`` get a first round (two random 3000-component mixtures: a few thousand of
    9 million). Returns ``(keep, top)``; ``top = -inf`` when no pair is finite.
    """
    n = len(a) * len(b)
    ca, cb = _bound_constants(a.mean, a.cov), _bound_constants(b.mean, b.cov)
    lt_a, lt_b = (np.linalg.eigvalsh(m.cov[:, 3:, 3:])[:, -1] for m in (a, b))
    qa, qb = _mean_rotation(a.tangent, a.mean), _mean_rotation(b.tangent, b.mean)
    lpa, lpb = a.log_weight - a.log_z, b.log_weight - b.log_z
    bound = np.empty(n)
    for s in range(0, n, chunk):
        ia, ib = np.divmod(np.arange(s, min(n, s + chunk)), len(b))
        cos = np.abs((qa[ia] * qb[ib]).sum(axis=1))
        theta = 2.0 * np.arccos(np.minimum(cos, 1.0))
        dist = np.sqrt(((a.mean[ia, 3:] - b.mean[ib, 3:]) ** 2).sum(axis=1))
        sa, sb, lp = [c[ia] for c in ca], [c[ib] for c in cb], lpa[ia] + lpb[ib]
        bound[s : s + len(ia)] = np.minimum(
            _bound_from(theta, lp, sa, sb),
            _translation_bound(theta, dist, lp, sa, sb, lt_a[ia], lt_b[ib]),
        )
    bound = np.where(np.isnan(bound), np.inf, bound)  # no bound: a first round decides
    n_first = min(n, _GATE_PROBE)
    first = np.argpartition(-bound, n_first - 1)[:n_first]
    score0 = _first_round_scores(a, b, first, chunk)
    top = float(np.max(score0, initial=-np.inf))
    cand = np.union1d(np.nonzero(bound >= top - gate)[0], first[np.isfinite(score0)])
    del bound
    score = _first_round_scores(a, b, cand, chunk)
    top = float(np.max(score, initial=top))
    return cand[score >= top - gate], top


def _shrink(parts: list, reduce_kw: dict) -> tuple[list, float, Box | None]:
    """Merge accumulated pair products (``[(t, m, c, lw), ...]``, absolute log weights) with
    the reduction's merge and cap, no pruning (the weights are not normalized yet): mass is
    kept, in the components or, for the cap's far-away ones, as uniform mass. Returns the
    merged parts, that uniform mass (log) and the box the reduction gave it."""
    from .reduction import reduce as reduce_fn

    t, m, c, lw = (np.concatenate(col) for col in zip(*parts, strict=True))
    keep = np.isfinite(lw)
    t, m, c = recenter_arrays(t[keep], m[keep], c[keep])  # as fuse does before reducing
    lw = lw[keep]
    total = float(logsumexp(lw))
    kw = {**reduce_kw, "prune_mass": 0.0, "min_weight": 0.0}
    r = reduce_fn(MPG(t, m, c, lw - total, -np.inf, None, {}), **kw)
    merged = [(r.tangent, r.mean, r.cov, r.log_weight + total)]
    return merged, r.uniform_log_weight + total, r.box


def _chunked_pair_parts(a, b, iterations, gate, floor, chunk, reduce_kw):
    """:func:`_pair_parts` ``chunk`` pairs at a time, for products too large for one batch.

    The pairs that survive the gate in one batch survive it here (:func:`_gate_pairs`), and
    each chunk of survivors is fused as in one batch; second modes are searched against the
    best first-round score. Whenever more than ``chunk`` products have accumulated they are
    merged (:func:`_shrink`), so memory stays bounded by the chunk (and a float per pair).
    Returns the parts, the log mass moved to the uniform by merging (``-inf`` if none) and
    its box (or ``None``).
    """
    _input_log_z(a, b)
    keep, top = _gate_pairs(a, b, gate, chunk)
    if top == -np.inf:
        return [], -np.inf, None
    best = max(floor, top)
    parts, n_parts, lu_extra, box_extra = [], 0, -np.inf, None
    for s in range(0, len(keep), chunk):
        sides, log_prior, geo = _chunk_sides(a, b, keep[s : s + chunk])
        pre = _sides(*sides)
        start = _start_from(*geo, long_way=False)
        tp, m, P, log_mass, _ = _fuse_pairs(*sides, iterations, log_prior, np.inf, start, pre)
        parts.append((tp, m, P, log_prior + log_mass))
        second = _second_modes(sides, geo, tp, m, P, log_mass, iterations, log_prior, gate, pre,
                               best)  # fmt: skip
        if second is not None:
            parts.append(second)
        n_parts += len(tp) + (0 if second is None else len(second[3]))
        if n_parts > chunk:
            parts, lu_s, box_s = _shrink(parts, reduce_kw)
            n_parts = len(parts[0][3])
            if lu_s > -np.inf:
                lu_extra = float(np.logaddexp(lu_extra, lu_s))
                box_extra = (
                    box_s
                    if box_extra is None
                    else Box(np.minimum(box_extra.lo, box_s.lo), np.maximum(box_extra.hi, box_s.hi))
                )
    return parts, lu_extra, box_extra


def _input_log_z(a: MPG, b: MPG) -> None:
    """Cache ``log Z`` of both inputs, computed in one :func:`log_normalizer` call."""
    rows = [m for m in (a, b) if "log_z" not in m._cache and len(m)]
    if len(rows) == 2:
        lz = log_normalizer(np.concatenate([a.mean[:, :3], b.mean[:, :3]]),
                            np.concatenate([a.cov[:, :3, :3], b.cov[:, :3, :3]]))  # fmt: skip
        a._cache["log_z"], b._cache["log_z"] = lz[: len(a)], lz[len(a) :]


def _log_volume(m: MPG) -> float:
    """``log V`` of the uniform's box (``nan`` without a uniform component)."""
    return float(np.log(m.box.volume)) if m.uniform_log_weight > -np.inf else np.nan


def _uniform_parts(a: MPG, b: MPG, log_v: tuple) -> list:
    """Uniform of one side times the components of the other: the components restricted to
    that side's box (exact mass, pieces cut at the faces; see mpgpose.mpg.truncation).
    ``log_v``: :func:`_log_volume` of ``a`` and ``b``."""
    parts = []
    for u_side, c_side, lv in ((a, b, log_v[0]), (b, a, log_v[1])):
        if u_side.uniform_log_weight > -np.inf and len(c_side):
            lw_u = u_side.uniform_log_weight - LOG_PI2 - lv
            parts.append(truncate_to_box(
                c_side.tangent, c_side.mean, c_side.cov, c_side.log_weight + lw_u, u_side.box,
                c_side._cache.get("log_z"),  # computed there only if the box cuts
            ))  # fmt: skip
    return parts


def _uniform_uniform(a: MPG, b: MPG, log_v: tuple) -> tuple[float, Box | None]:
    """``u_A · u_B``: log weight and box of the uniform on the boxes' intersection."""
    if a.uniform_log_weight == -np.inf or b.uniform_log_weight == -np.inf:
        return -np.inf, None
    box = a.box.intersect(b.box)
    if not np.all(box.hi > box.lo):
        return -np.inf, None
    lu = (a.uniform_log_weight + b.uniform_log_weight + np.log(box.volume)
          - log_v[0] - log_v[1] - LOG_PI2)  # fmt: skip
    return float(lu), box


def _collect(parts: list, lu: float) -> tuple:
    """The parts ``[(t, m, c, lw), ...]`` as one set of arrays without the ``-inf`` weights,
    and the log evidence ``log(Σ e^lw + e^lu)`` (``-inf`` when nothing overlaps)."""
    if len(parts) == 1:  # one pair product, no uniforms: the pipeline's PG x PG
        tangent, mean, cov, lw = parts[0]
    elif parts:
        tangent, mean, cov, lw = (np.concatenate(col) for col in zip(*parts, strict=True))
    else:
        tangent, mean, cov, lw = (np.zeros((0, *s)) for s in ((4,), (6,), (6, 6), ()))
    if not np.isfinite(np.add.reduce(lw)):  # (one call where all are finite)
        keep = np.isfinite(lw)
        tangent, mean, cov, lw = tangent[keep], mean[keep], cov[keep], lw[keep]
    top = max(float(lw.max()), lu) if len(lw) else lu
    log_evidence = -np.inf
    if top > -np.inf:
        log_evidence = top + math.log(float(np.exp(lw - top).sum()) + math.exp(lu - top))
    return tangent, mean, cov, lw, log_evidence


def fuse(
    a: MPG,
    b: MPG,
    *,
    iterations: int = 3,
    reduce: bool | dict = True,
    gate: float = DEFAULT_GATE,
    chunk_pairs: int = DEFAULT_CHUNK_PAIRS,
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
        all pair products (up to ``chunk_pairs / 4`` of them in chunked products, see there).
    chunk_pairs
        Most component pairs fused in one batch (memory about 6 kB per pair: 380 MB at the
        default 65536, two 256-component mixtures). Larger products are fused in chunks of
        a quarter of this many pairs (below 512 MB traced at the default), every pair gated
        as in one batch; whenever more than that many products have accumulated they are
        merged and capped as the reduction does (its settings, no pruning: the mass is
        kept, the cap's far-away products go to the uniform), so ``reduce=False`` keeps all
        products only up to that many.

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
    log_v = _log_volume(a), _log_volume(b)
    lu, box = _uniform_uniform(a, b, log_v)
    with np.errstate(all="ignore"):
        u_parts = _uniform_parts(a, b, log_v)
        floor = max([lu] + [float(np.max(p[3])) for p in u_parts if len(p[3])])
        if len(a) * len(b) <= chunk_pairs:
            parts = _pair_parts(a, b, iterations, gate, floor) + u_parts
        else:
            reduce_kw = reduce if isinstance(reduce, dict) else {}
            parts, lu_extra, box_extra = _chunked_pair_parts(
                a, b, iterations, gate, floor, max(1, int(chunk_pairs) // 4), reduce_kw
            )
            parts += u_parts
            if lu_extra > -np.inf:
                lu = float(np.logaddexp(lu, lu_extra))
                box = box_extra if box is None else box
    tangent, mean, cov, lw, log_evidence = _collect(parts, lu)
    if not np.isfinite(log_evidence):
        raise ValidationError("the two mixtures do not overlap: their product is zero everywhere")
    if len(tangent):
        tangent, mean, cov = recenter_arrays(tangent, mean, cov)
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
