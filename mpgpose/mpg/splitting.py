"""Splitting wide projected Gaussians into narrower ones along rotation axes.

Linearized composition and inversion are accurate only while the rotation spread times the lever
arm is small against the translation spread. A wide component is written as a mixture of
narrower ones: along an eigen-axis ``e`` of ``Σ_rr`` (variance ``λ``) the joint Gaussian is
``y = μ + v z + r`` with ``v = Σ[:, :3] e / sqrt(λ)``, ``z ~ N(0, 1)`` and ``r`` independent of
``z`` with covariance ``Σ − v vᵀ``. Splitting ``z`` into ``Σ_j α_j N(m_j, σ²)`` (a Gauss grid of
spacing ``σ`` on ``N(0, 1 − σ²)``, rescaled so the variance is exactly 1) gives pieces with means
``μ + Σ_axes v m_j`` and covariance ``Σ − Σ_axes (1 − σ²) v vᵀ``. The pieces' weights carry their
own normalizers: ``w_j ∝ w α_j Z_j / Z`` (the Haar factor ``(1+|x|²)⁻²`` is shared), rescaled so
that each parent's pieces carry exactly its weight.
"""

from __future__ import annotations

import itertools

import numpy as np

from ..linalg import logsumexp
from .normalization import log_normalizer

# Pieces per split axis at most, and how far (in standard deviations of the piece means'
# spread) the grid of piece means reaches. The reach bounds the tails: at 2.5 sd a 10° rotation
# sd with a 1 m lever stayed at KL 0.023-0.032 over three geometries however fine the pieces
# (finer pieces thin the tails further: 0.039-0.048 at 25 per axis), at 3 sd it is 0.005-0.007.
# 3 sd needs 25 per axis where 21 sufficed at 2.5 sd (a 40° rotation sd with a 0.23 m lever
# inverts at KL 0.033; 21 at 3 sd: 0.081; 21 at 2.5 sd: 0.040; 15 at 2.5 sd: 0.19).
MAX_PIECES_PER_AXIS = 25
COVERAGE_SD = 3.0


def split_grid(sigma: float) -> tuple[np.ndarray, np.ndarray, float]:
    """1-D split of ``N(0,1)``: means ``m (M,)``, weights ``α (M,)`` and the piece std used.

    The piece std is ``sigma`` unless the piece cap forces wider pieces; callers must shrink
    the covariance with the returned std (not the requested one), or the pieces leave gaps.
    """
    if sigma >= 1.0:
        return np.zeros(1), np.ones(1), 1.0
    half_max = (MAX_PIECES_PER_AXIS - 1) // 2
    # A grid of spacing sigma must reach COVERAGE_SD standard deviations of the means' spread;
    # with the piece cap reached, widen the pieces instead of leaving gaps between them.
    while COVERAGE_SD * np.sqrt(1.0 - sigma**2) / sigma > half_max + 1e-9:
        sigma = min(1.0, sigma * 1.02)
    s_means = np.sqrt(1.0 - sigma**2)
    half = min(int(np.ceil(COVERAGE_SD * s_means / sigma)), half_max)
    if half == 0:
        return np.zeros(1), np.ones(1), 1.0
    m = sigma * np.arange(-half, half + 1)
    alpha = np.exp(-0.5 * m**2 / s_means**2)
    alpha /= alpha.sum()
    var = alpha @ m**2
    m = m * s_means / np.sqrt(var)  # exact total variance 1
    return m, alpha, float(sigma)


def pieces_for_ratio(rho: np.ndarray, tolerance: float) -> np.ndarray:
    """Piece std factor per axis so that the curvature ratio falls to ``tolerance``."""
    with np.errstate(divide="ignore", over="ignore"):
        return np.clip(np.sqrt(tolerance / np.maximum(rho, 1e-300)), 0.15, 1.0)


def split_components(
    mean: np.ndarray,
    cov: np.ndarray,
    log_weight: np.ndarray,
    sigma_axes: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split components along the eigen-axes of their rotation covariance.

    Parameters
    ----------
    mean, cov, log_weight
        ``(K,6)``, ``(K,6,6)``, ``(K,)`` in each component's own chart.
    sigma_axes
        ``(K,3)`` piece std factors per eigen-axis (ascending eigenvalue order); ``1`` = no split.

    Returns
    -------
    mean, cov, log_weight, parent
        The pieces (still in their parent's chart, not re-centred) and the parent index ``(N,)``.
    """
    K = mean.shape[0]
    lam, U = np.linalg.eigh(cov[:, :3, :3])
    grids = {}
    # Quantize sigma so components share split patterns: groups are vectorized.
    sig_q = np.where(sigma_axes >= 1.0, 1.0, np.round(sigma_axes, 2))
    keys = [tuple(row) for row in sig_q]
    out_m, out_c, out_lw, out_p = [], [], [], []
    log_z_parent = log_normalizer(mean[:, :3], cov[:, :3, :3])
    for key in sorted(set(keys)):
        idx = np.array([k for k in range(K) if keys[k] == key])
        per_axis = []
        for s in key:
            if s not in grids:
                grids[s] = split_grid(s)
            per_axis.append(grids[s])
        combos = list(itertools.product(*[range(len(g[0])) for g in per_axis]))
        zmat = np.array([[per_axis[a][0][c[a]] for a in range(3)] for c in combos])  # (M,3)
        la = np.array([sum(np.log(per_axis[a][1][c[a]]) for a in range(3)) for c in combos])
        sig = np.array([g[2] for g in per_axis])  # the std each grid really used
        # v_a = Σ[:, :3] e_a / sqrt(λ_a) for the group's components: (G,3 axes,6)
        E = U[idx]  # (G,3,3) columns = axes
        V = np.einsum("gij,gja->gai", cov[idx][:, :, :3], E) / np.sqrt(lam[idx])[:, :, None]
        shrink = (1.0 - sig**2)[None, :, None, None] * (V[:, :, :, None] * V[:, :, None, :])
        c_new = cov[idx] - shrink.sum(axis=1)  # (G,6,6)
        m_new = mean[idx][:, None, :] + np.einsum("ma,gai->gmi", zmat, V)  # (G,M,6)
        G, M = len(idx), zmat.shape[0]
        c_rep = np.repeat(c_new[:, None], M, axis=1).reshape(G * M, 6, 6)
        m_rep = m_new.reshape(G * M, 6)
        lz = log_normalizer(m_rep[:, :3], c_rep[:, :3, :3]).reshape(G, M)
        lw = la[None, :] + lz - log_z_parent[idx][:, None]
        # Σ_j α_j Z_j / Z is 1 only up to the grid's approximation of N(0, 1) (~1e-3): each
        # parent's pieces are rescaled to carry exactly its weight.
        lw = log_weight[idx][:, None] + lw - logsumexp(lw, axis=1)[:, None]
        out_m.append(m_rep)
        out_c.append(0.5 * (c_rep + np.swapaxes(c_rep, 1, 2)))
        out_lw.append(lw.reshape(-1))
        out_p.append(np.repeat(idx, M))
    return (
        np.concatenate(out_m),
        np.concatenate(out_c),
        np.concatenate(out_lw),
        np.concatenate(out_p),
    )


def lever_split_factors(
    cov: np.ndarray, lever: np.ndarray, trans_sd: np.ndarray, tolerance: float
) -> np.ndarray:
    """Split factors ``(K,3)`` for rotations that swing a lever arm.

    The second-order (curvature) displacement of a lever ``ℓ`` rotated about eigen-axis ``e`` by
    one standard deviation (angle ``≈ 2 sqrt(λ)``) is ``≈ 2 λ |e × ℓ|``; its ratio to the smallest
    translation standard deviation ``trans_sd`` must not exceed ``tolerance``.
    """
    lam, U = np.linalg.eigh(cov[:, :3, :3])
    # The full lever length, not only its part perpendicular to the axis: rotations about the
    # other axes couple in at second order (x×(x×v) mixes the axes).
    perp = np.broadcast_to(np.linalg.norm(lever, axis=-1)[:, None], lam.shape)
    rho = 2.0 * np.maximum(lam, 0.0) * perp / np.maximum(trans_sd, 1e-12)[:, None]
    return pieces_for_ratio(rho, tolerance)
