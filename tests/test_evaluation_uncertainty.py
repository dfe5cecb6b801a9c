"""NLL and HDR coverage (mpgpose.mpg.scoring) against independent references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import multivariate_normal

from mpgpose.evaluation.metrics import symmetry_transformations
from mpgpose.geometry import from_chart, matrix_to_quat, qmul, rotate, to_chart
from mpgpose.io.bop import ModelInfo
from mpgpose.mpg.mixture import MPG, PG
from mpgpose.mpg.scoring import (
    NOMINAL_LEVELS,
    calibration_curve,
    hdr_coverage,
    nll,
    symmetrized_log_pdf,
)

P0 = np.array([0.8, 0.2, -0.4, 0.4]) / np.linalg.norm([0.8, 0.2, -0.4, 0.4])


def test_nll_of_known_pg_matches_independent_formula():
    """``−log pg = −log N([x_p(q); t]; μ, Σ) + log Z`` with Z from the exact s-integral.

    ``(1+u)⁻² = ∫ s e^{−s} e^{−su} ds`` and ``E[exp(−s|x|²)]`` for ``x ~ N(μ_r, Σ_rr)`` is
    ``det(I + 2sΣ)^{-1/2} exp(−s μᵀ(I + 2sΣ)⁻¹ μ)``: a 1-D quadrature independent of the
    engine's exponential sums.
    """
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6))
    cov = A @ A.T / 6 * np.r_[[0.05] * 3, [0.01] * 3][:, None] * np.r_[[0.05] * 3, [0.01] * 3]
    cov = 0.5 * (cov + cov.T) + 1e-6 * np.eye(6)
    mu = np.r_[0.05, -0.02, 0.03, 0.1, 0.0, 0.7]
    pg = PG(P0, mu, cov)
    S, m = cov[:3, :3], mu[:3]

    def integrand(s):
        B = np.eye(3) + 2 * s * S
        return s * np.exp(-s) * np.linalg.det(B) ** -0.5 * np.exp(-s * m @ np.linalg.solve(B, m))

    Z = quad(integrand, 0, np.inf, epsabs=0, epsrel=1e-12, limit=200)[0]
    x = np.r_[0.02, 0.01, -0.03]
    q = from_chart(P0, x)
    t = np.r_[0.11, -0.01, 0.69]
    ref = -multivariate_normal(mu, cov).logpdf(np.r_[x, t]) + np.log(Z)
    assert nll(pg, q, t)[0] == pytest.approx(ref, rel=1e-9, abs=1e-9)
    # sign of the quaternion does not matter
    assert nll(pg, -q, t)[0] == pytest.approx(ref, rel=1e-9, abs=1e-9)


def mixture(scale: float = 1.0) -> MPG:
    """Two narrow components 40° apart plus a uniform part (translation box 1 m³)."""
    sd = np.r_[[0.04] * 3, [0.01] * 3] * scale
    cov = np.diag(sd**2)
    cov[0, 3] = cov[3, 0] = 0.5 * sd[0] * sd[3]
    tan = np.stack([P0, from_chart(P0, np.r_[0.0, 0.0, np.tan(np.radians(20))])])
    mean = np.array([[0.01, 0, 0, 0.1, 0, 0.6], [0, 0.02, 0, 0.12, 0.01, 0.6]])
    return MPG.from_weights(tan, mean, np.stack([cov, cov]), [0.6, 0.35], 0.05,
                            (np.r_[-0.4, -0.5, 0.1], np.r_[0.6, 0.5, 1.1]))  # fmt: skip


def _check_calibrated(inside, n_gt, n_samples, levels):
    emp = inside.mean(axis=0)
    # binomial spread of the GT draws plus the spread of the sample-quantile's true mass
    se = np.sqrt(levels * (1 - levels) * (1 / n_gt + 1 / n_samples))
    return emp, np.abs(emp - levels) / se


def test_coverage_of_poses_drawn_from_the_mixture_is_nominal():
    m = mixture()
    rng = np.random.default_rng(7)
    n_gt, n_s = 1500, 4000
    q_gt, t_gt, _ = m.sample(n_gt, rng)
    inside, ld, thr, mass = hdr_coverage(m, q_gt, t_gt, NOMINAL_LEVELS, n_s, rng)
    emp, z = _check_calibrated(inside, n_gt, n_s, NOMINAL_LEVELS)
    assert np.all(z < 4.0), (emp, z)
    assert np.all(np.diff(thr) <= 0)  # larger regions, lower density thresholds
    # the HDR mass at the GT is uniform on [0, 1] (Kolmogorov-Smirnov)
    from scipy.stats import kstest

    assert kstest(mass, "uniform").pvalue > 1e-3
    cal = calibration_curve(inside)
    np.testing.assert_allclose(cal["empirical"], emp)
    assert cal["n"] == n_gt and cal["observed"] is cal["empirical"]


def test_coverage_detects_an_overconfident_mixture():
    """GT from a 2× wider mixture than the one scored: coverage must fall clearly short."""
    rng = np.random.default_rng(8)
    wide = mixture(scale=2.0)
    q_gt, t_gt, comp = wide.sample(800, rng)
    keep = comp >= 0  # outliers from the uniform part would blur the comparison
    inside, *_ = hdr_coverage(mixture(), q_gt[keep], t_gt[keep], NOMINAL_LEVELS, 2000, rng)
    emp, z = _check_calibrated(inside, keep.sum(), 2000, NOMINAL_LEVELS)
    j = list(NOMINAL_LEVELS).index(0.5)
    assert emp[j] < 0.3 and z[j] > 4.0


def test_symmetrized_density_is_invariant_and_calibrated():
    info = ModelInfo(0.1, np.zeros(3), np.ones(3),
                     [np.diag([-1.0, -1.0, 1.0, 1.0])],  # 180° about z
                     [])  # fmt: skip
    Rs, ts = symmetry_transformations(info)
    m = mixture()
    rng = np.random.default_rng(9)
    q, t, _ = m.sample(300, rng)
    qs = matrix_to_quat(Rs)
    q2 = qmul(q, qs[1])
    t2 = rotate(q, ts[1]) + t
    np.testing.assert_allclose(
        symmetrized_log_pdf(m, q2, t2, Rs, ts), symmetrized_log_pdf(m, q, t, Rs, ts), rtol=1e-10
    )
    # plain density at a symmetric pose differs; symmetrized NLL <= plain NLL + log 2
    nl_sym = nll(m, q, t, Rs, ts)
    nl = nll(m, q, t)
    assert np.all(nl_sym <= nl + np.log(2) + 1e-9)
    # GT drawn from p, then a random symmetry applied: still calibrated under p̄
    n_gt = 1000
    qg, tg, _ = m.sample(n_gt, rng)
    flip = rng.random(n_gt) < 0.5
    qg[flip] = qmul(qg[flip], qs[1])
    tg[flip] = rotate(qg[flip], ts[1]) + tg[flip]  # ts[1] = 0 here
    inside, *_ = hdr_coverage(m, qg, tg, NOMINAL_LEVELS, 3000, rng, Rs, ts)
    _, z = _check_calibrated(inside, n_gt, 3000, NOMINAL_LEVELS)
    assert np.all(z < 4.0)
    # ... whereas the plain density fails for the flipped half
    inside_plain, *_ = hdr_coverage(m, qg, tg, [0.9], 3000, rng)
    assert inside_plain.mean() < 0.6


def test_hdr_coverage_needs_a_generator_and_sane_levels():
    m = mixture()
    q, t = P0, np.r_[0.1, 0, 0.6]
    with pytest.raises(ValueError):
        hdr_coverage(m, q, t, [0.5], 100, None)
    with pytest.raises(ValueError):
        hdr_coverage(m, q, t, [1.0], 100, np.random.default_rng(0))
    a = hdr_coverage(m, q, t, [0.5], 200, np.random.default_rng(3))
    b = hdr_coverage(m, q, t, [0.5], 200, np.random.default_rng(3))
    assert np.array_equal(a[2], b[2])  # seeded: reproducible
    assert to_chart(P0, q).shape == (3,)
