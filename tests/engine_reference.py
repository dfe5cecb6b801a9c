"""Independent reference implementations for the engine tests.

Built on scipy (``Rotation``, ``multivariate_normal``, ``quad``) and plain numpy, never on the
code under test, so the tests compare two separate computations.
"""

from __future__ import annotations

import numpy as np
from scipy import integrate
from scipy.spatial.transform import Rotation
from scipy.stats import multivariate_normal


def rot(q_wxyz: np.ndarray) -> Rotation:
    q = np.asarray(q_wxyz, dtype=float)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def wxyz(r: Rotation) -> np.ndarray:
    return r.as_quat()[..., [3, 0, 1, 2]]


def gibbs_sigma(deg: float) -> float:
    """Gibbs-coordinate standard deviation of a rotation spread of ``deg`` degrees per axis."""
    return float(np.tan(np.deg2rad(deg) / 2.0))


def pg_cov(rot_deg: float, trans_m: float, corr: float = 0.0) -> np.ndarray:
    s = gibbs_sigma(rot_deg)
    cov = np.diag([s * s] * 3 + [trans_m**2] * 3)
    cov[0, 3] = cov[3, 0] = corr * s * trans_m
    return cov


def ref_gibbs(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Gibbs vector of p⁻¹ q via rotation vectors: tan(θ/2) along the axis."""
    rv = (rot(p).inv() * rot(q)).as_rotvec()
    theta = np.linalg.norm(rv, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = np.where(theta > 0, rv / np.where(theta > 0, theta, 1.0), 0.0)
    return axis * np.tan(theta / 2.0)


def ref_z(mean_r: np.ndarray, cov_rr: np.ndarray) -> float:
    """Z = E[(1+|x|²)⁻²] by 1-D quadrature over the Gaussian Laplace transform."""
    lam, U = np.linalg.eigh(cov_rr)
    nu2 = (U.T @ mean_r) ** 2

    def f(s: float) -> float:
        op = 1.0 + 2.0 * s * lam
        return s * np.exp(-s) * np.prod(op) ** -0.5 * np.exp(-s * np.sum(nu2 / op))

    return integrate.quad(f, 0.0, np.inf, limit=400, epsabs=0, epsrel=1e-12)[0]


def ref_pg_logpdf(q, t, p, mean, cov) -> np.ndarray:
    """log pg(q, t) w.r.t. dS dt, computed with scipy."""
    x = ref_gibbs(np.broadcast_to(p, np.shape(q)), q)
    y = np.concatenate([x, t], axis=-1)
    return multivariate_normal(mean, cov).logpdf(y) - np.log(ref_z(mean[:3], cov[:3, :3]))


def ref_sample_pg(p, mean, cov, n: int, rng: np.random.Generator):
    """Exact samples by rejection: Gaussian draws accepted with probability (1+|x|²)⁻²."""
    out_x, out_t, got = [], [], 0
    while got < n:
        y = rng.multivariate_normal(mean, cov, size=2 * n)
        acc = rng.random(2 * n) < (1.0 + np.sum(y[:, :3] ** 2, axis=1)) ** -2
        out_x.append(y[acc, :3])
        out_t.append(y[acc, 3:])
        got += int(acc.sum())
    x = np.concatenate(out_x)[:n]
    t = np.concatenate(out_t)[:n]
    # q = p ⊗ (1, x)/norm via scipy: relative rotation with rotvec 2 atan|x| along x.
    nx = np.linalg.norm(x, axis=1, keepdims=True)
    rv = np.where(nx > 0, x / np.where(nx > 0, nx, 1) * 2 * np.arctan(nx), 0.0)
    q = wxyz(rot(p) * Rotation.from_rotvec(rv))
    return q, t


def quat_close(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sign-tolerant distance ``min(|a-b|, |a+b|)``."""
    return np.minimum(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))
