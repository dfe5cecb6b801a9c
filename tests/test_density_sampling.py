"""PG/MPG densities and exact sampling against independent references."""

import numpy as np
import pytest
from engine_reference import pg_cov, ref_pg_logpdf, ref_sample_pg, rot, wxyz
from scipy.stats import norm, qmc

import mpgpose as mp
from mpgpose.errors import ValidationError
from mpgpose.geometry import from_chart, to_chart


def test_log_pdf_matches_reference():
    rng = np.random.default_rng(3)
    p = wxyz(rot(rng.standard_normal(4) / 2))
    mean = np.r_[0.1, -0.05, 0.02, 0.1, 0.2, 0.9]
    cov = pg_cov(25, 0.02, corr=0.4)
    m = mp.PG(p, mean, cov)
    q, t = ref_sample_pg(p, mean, cov, 200, rng)
    assert np.allclose(m.log_pdf(q, t), ref_pg_logpdf(q, t, p, mean, cov), atol=1e-9)
    assert np.allclose(m.log_pdf(-q, t), m.log_pdf(q, t))  # q and -q are one rotation


@pytest.mark.parametrize("rot_deg,corr", [(8, 0.0), (30, 0.5), (60, -0.3)])
def test_pdf_integrates_to_one(rot_deg, corr):
    """Quasi-Monte Carlo over the chart at a tilted tangent point, with the measure dS dt."""
    rng = np.random.default_rng(4)
    p = wxyz(rot(rng.standard_normal(4)))
    mean = np.r_[0.05, 0.0, -0.03, 0.0, 0.1, 0.7]
    cov = pg_cov(rot_deg, 0.03, corr)
    m = mp.PG(p, mean, cov)
    # Integrate in the chart of a *different* tangent point, so the test does not retrace the
    # density's own construction: ∫ pg dS dt = ∫ pg(x', t) (1+|x'|²)⁻² d³x' dt.
    p2 = from_chart(p, np.array([0.05, -0.02, 0.03]))
    prop_cov = 1.5 * cov
    prop_cov[:3, :3] += np.eye(3) * 0.01
    sob = qmc.Sobol(6, scramble=True, seed=rng).random(2**19)
    L = np.linalg.cholesky(prop_cov)
    y = norm.ppf(np.clip(sob, 1e-12, 1 - 1e-12)) @ L.T + mean
    log_q = (
        -0.5 * np.sum(np.linalg.solve(L, (y - mean).T) ** 2, axis=0)
        - np.sum(np.log(np.diag(L)))
        - 3 * np.log(2 * np.pi)
    )
    q = from_chart(p2, y[:, :3])
    w = np.exp(m.log_pdf(q, y[:, 3:]) - 2 * np.log1p(np.sum(y[:, :3] ** 2, axis=1)) - log_q)
    assert abs(w.mean() - 1) < 1e-3


def _moments(x, t):
    """Functions whose means are compared: x, x², sin²(θ/2), t, x·t."""
    s2 = np.sum(x * x, axis=1) / (1 + np.sum(x * x, axis=1))
    return np.column_stack([x, x * x, s2, t, x[:, :1] * t[:, :1]])


def test_wide_sampling_matches_importance_weighted_moments():
    rng = np.random.default_rng(5)
    p = wxyz(rot(rng.standard_normal(4)))
    mean = np.r_[0.2, 0.0, -0.1, 0.0, 0.1, 0.8]
    cov = np.diag([0.25, 0.25, 0.25, 1e-4, 1e-4, 1e-4])  # Gibbs sigma 0.5
    cov[0, 3] = cov[3, 0] = 0.5 * 0.5 * 0.01
    m = mp.PG(p, mean, cov)
    n = 100_000
    q, t, comp = m.sample(n, rng)
    assert np.all(comp == 0)
    f = _moments(to_chart(p, q), t)
    # reference: Gaussian draws weighted by (1+|x|²)⁻² (importance sampling, independent code)
    y = rng.multivariate_normal(mean, cov, size=1_000_000)
    w = (1 + np.sum(y[:, :3] ** 2, axis=1)) ** -2
    w /= w.sum()
    f_ref = _moments(y[:, :3], y[:, 3:])
    ref = w @ f_ref
    se = np.sqrt(f.var(axis=0) / n + (w @ (f_ref - ref) ** 2) * np.sum(w**2))
    assert np.all(np.abs(f.mean(axis=0) - ref) < 4 * se)
    # the test has power: naive projection of Gaussian draws fails it
    naive = _moments(y[:n, :3], y[:n, 3:]).mean(axis=0)
    assert np.any(np.abs(naive - ref) > 4 * se)


def test_mixture_samples_are_shuffled_and_hit_uniform():
    rng = np.random.default_rng(6)
    m = mp.MPG.from_weights(
        np.array([[1.0, 0, 0, 0], [0.0, 1, 0, 0]]),
        np.array([[0, 0, 0, 0, 0, 1.0], [0, 0, 0, 0, 0, 2.0]]),
        np.array([pg_cov(5, 0.01)] * 2),
        [0.45, 0.45],
        uniform_weight=0.1,
        box=([-1, -1, 0], [1, 1, 3]),
    )
    q, t, comp = m.sample(20000, rng)
    frac = np.array([(comp == k).mean() for k in (-1, 0, 1)])
    assert np.allclose(frac, [0.1, 0.45, 0.45], atol=0.015)
    # shuffled: no long runs of one component
    runs = np.count_nonzero(np.diff(comp))
    assert runs > 0.5 * len(comp)
    inside = m.box.contains(t[comp == -1])
    assert inside.all()
    # same seed, same samples
    q2, _, _ = m.sample(20000, np.random.default_rng(6))
    assert np.array_equal(q, q2)


def test_validation_names_the_field():
    good = pg_cov(5, 0.01)
    with pytest.raises(ValidationError, match=r"components\[0\].tangent_wxyz"):
        mp.PG(np.array([1.0, 0.1, 0, 0]), None, good)
    bad = good.copy()
    bad[0, 0] = -1
    with pytest.raises(ValidationError, match="positive definite"):
        mp.PG(np.array([1.0, 0, 0, 0]), None, bad)
    with pytest.raises(ValidationError, match=r"components\[1\].weight"):
        mp.MPG.from_weights(np.array([[1.0, 0, 0, 0]] * 2), np.zeros((2, 6)), [good, good], [1, -1])
    with pytest.raises(ValidationError, match="NaN"):
        mp.PG(np.array([1.0, 0, 0, 0]), np.r_[np.nan, 0, 0, 0, 0, 0], good)
