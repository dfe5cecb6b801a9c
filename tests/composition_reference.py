"""Independent reference for composing two uncertain poses (scipy and plain numpy only).

The exact density of ``T = T_X ∘ T_Y`` (X, Y independent projected Gaussians) is the convolution

    p(T) = ∫ p_Y(R_Y, t_Y) p_X(R R_Yᵀ, t − R R_Yᵀ t_Y) dS(R_Y) dt_Y

(the map ``(R_Y, t_Y) -> (R_X, t_X)`` at fixed ``T`` keeps the measure ``dS dt``). It is estimated
per composed sample by importance sampling over ``(R_Y, t_Y)`` with a Gaussian proposal in the
right chart at the latent ``T_Y`` that generated the sample (any proposal keeps the estimate of
``p`` unbiased), centred at the posterior mode found by Gauss–Newton from that latent, its
covariance ``1.3²`` times the Gauss–Newton posterior covariance (finite differences). ``log`` of the
estimate is biased low by about ``var/(2 M)``; callers state ``M`` and can double it to check.
"""

from __future__ import annotations

import numpy as np
from engine_reference import pg_cov, ref_pg_logpdf, ref_sample_pg, rot, wxyz
from scipy.spatial.transform import Rotation


def _gibbs_rot(e: np.ndarray) -> Rotation:
    """Rotation with Gibbs vector ``e`` (rotation vector ``2 atan|e|`` along ``e``)."""
    n = np.linalg.norm(e, axis=-1, keepdims=True)
    rv = np.where(n > 0, e / np.where(n > 0, n, 1.0) * 2.0 * np.arctan(n), 0.0)
    return Rotation.from_rotvec(rv)


def _apply(qc, tc, qy0, ty0, theta):
    """``T_Y = T_Y0 ∘ (gibbs θ_r, ·)`` (t_Y0 + θ_t) and ``T_X = T T_Y⁻¹``, batched ``(N, ·)``."""
    Ry = rot(qy0) * _gibbs_rot(theta[:, :3])
    ty = ty0 + theta[:, 3:]
    Rx = rot(qc) * Ry.inv()
    tx = tc - Rx.apply(ty)
    return wxyz(Ry), ty, wxyz(Rx), tx


def _log_joint(qc, tc, qy0, ty0, theta, X, Y):
    qy, ty, qx, tx = _apply(qc, tc, qy0, ty0, theta)
    return ref_pg_logpdf(qx, tx, *X) + ref_pg_logpdf(qy, ty, *Y)


def _whitened_residual(qc, tc, qy0, ty0, theta, X, Y):
    """Both PGs' Gaussian coordinates, whitened: ``(N, 12)`` (Gauss–Newton residual)."""
    from engine_reference import ref_gibbs

    qy, ty, qx, tx = _apply(qc, tc, qy0, ty0, theta)
    out = []
    for (p, mean, cov), q, t in ((X, qx, tx), (Y, qy, ty)):
        y = np.concatenate([ref_gibbs(np.broadcast_to(p, q.shape), q), t], axis=-1) - mean
        out.append(np.linalg.solve(np.linalg.cholesky(cov), y.T).T)
    return np.concatenate(out, axis=1)


def _residual_and_jacobian(qc, tc, qy0, ty0, theta, X, Y, h=1e-6):
    r0 = _whitened_residual(qc, tc, qy0, ty0, theta, X, Y)
    J = np.empty((len(qc), 12, 6))
    for k in range(6):
        d = theta.copy()
        d[:, k] += h
        J[:, :, k] = (_whitened_residual(qc, tc, qy0, ty0, d, X, Y) - r0) / h
    return r0, J


# Proposal std over the Gauss–Newton posterior std: wide enough for the curvature the
# linearization misses (relative variance of the weights ~ (s²/sqrt(2s²-1))^6 - 1 = 0.2 at 1.3).
SCALE = 1.3


def ref_composed_logpdf(qc, tc, qy0, ty0, X, Y, M: int, rng: np.random.Generator):
    """Estimated ``log p(T)`` of the exact composition at ``(qc (n,4), tc (n,3))``.

    ``X``, ``Y``: ``(tangent (4,), mean (6,), cov (6,6))``; ``qy0, ty0``: the latent ``T_Y`` each
    sample was made from; ``M`` importance draws per sample.
    """
    n = len(qc)
    center = np.zeros((n, 6))
    for _ in range(3):  # Gauss–Newton steps from the latent towards the posterior mode
        r0, J = _residual_and_jacobian(qc, tc, qy0, ty0, center, X, Y)
        P = np.einsum("nri,nrj->nij", J, J)
        center = center - np.linalg.solve(P, np.einsum("nri,nr->ni", J, r0)[..., None])[..., 0]
    L = np.linalg.cholesky(SCALE**2 * np.linalg.inv(P))
    z = rng.standard_normal((n, M, 6))
    theta = center[:, None, :] + np.einsum("nij,nmj->nmi", L, z)
    # Proposal density w.r.t. dS dt: Gaussian in the chart times (1+|θ_r|²)², the inverse of
    # the Haar factor dS = (1+|θ_r|²)⁻² d³θ_r.
    log_det = np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
    log_q = (
        -0.5 * np.sum(z * z, axis=2) - log_det[:, None] - 3.0 * np.log(2 * np.pi)
        + 2.0 * np.log1p(np.sum(theta[:, :, :3] ** 2, axis=2))
    )  # fmt: skip
    rep = np.repeat
    lj = _log_joint(
        rep(qc, M, 0), rep(tc, M, 0), rep(qy0, M, 0), rep(ty0, M, 0), theta.reshape(-1, 6), X, Y
    ).reshape(n, M)
    lw = lj - log_q
    top = lw.max(axis=1)
    return top + np.log(np.mean(np.exp(lw - top[:, None]), axis=1))


def lever_kl(rot_deg: float, lever_m: float, n: int, seed: int):
    """KL(exact ‖ X ∘ (q_Y, t_Y)) with Y exact, X a PG of ``rot_deg`` rotation sd and 1 cm
    translation sd, the lever along (0.6, 0, 0.8) (m): ``(kl, its standard error, the composed
    MPG)``. The composed sample's exact log density is the reference log density of the X sample
    it came from (invariant measure, unit Jacobian), so no importance sampling is needed."""
    import mpgpose as mp
    from mpgpose.geometry import compose_qt

    rng = np.random.default_rng(seed)
    pX, mX, SX = (
        wxyz(rot(rng.standard_normal(4))),
        np.r_[0, 0, 0, 0.1, 0.2, 0.8],
        pg_cov(rot_deg, 0.01),
    )
    qY, tY = wxyz(rot(rng.standard_normal(4))), lever_m * np.array([0.6, 0.0, 0.8])
    C = mp.compose(mp.PG(pX, mX, SX), (qY, tY))
    qx, tx = ref_sample_pg(pX, mX, SX, n, rng)
    qc, tc = compose_qt(qx, tx, qY, tY)
    d = ref_pg_logpdf(qx, tx, pX, mX, SX) - C.log_pdf(qc, tc)
    return d.mean(), d.std() / np.sqrt(n), C
