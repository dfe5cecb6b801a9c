"""Closed-form normalizer against quadrature and Monte Carlo."""

import numpy as np
import pytest
from engine_reference import ref_z

import mpgpose as mp
from mpgpose.mpg.expfit import load_coefficients, sup_error


def random_cases(rng, n, max_sigma):
    cases = []
    for k in range(n):
        s = max_sigma * (k + 1) / n
        A = rng.standard_normal((3, 3))
        cov = s * s * (A @ A.T / 3 + 0.05 * np.eye(3))
        mu = rng.standard_normal(3) * s * rng.uniform(0, 2)  # off-centre means included
        cases.append((mu, cov))
    return cases


def test_closed_form_matches_quadrature_including_wide():
    rng = np.random.default_rng(7)
    cases = random_cases(rng, 24, 2.0)
    mu = np.array([c[0] for c in cases])
    cov = np.array([c[1] for c in cases])
    z = mp.normalizer(mu, cov)
    ref = np.array([ref_z(m, c) for m, c in cases])
    assert np.max(np.abs(z / ref - 1)) <= 1e-6
    # the engine's own quadrature agrees too (used by other tests)
    assert abs(mp.normalizer_quadrature(mu[-1], cov[-1]) / ref[-1] - 1) < 1e-9


def test_monte_carlo_cross_check():
    rng = np.random.default_rng(8)
    mu, cov = np.array([0.3, -0.2, 0.1]), np.diag([0.2, 0.5, 0.1])
    x = rng.multivariate_normal(mu, cov, size=2_000_000)
    f = (1 + np.sum(x * x, axis=1)) ** -2
    se = f.std() / np.sqrt(len(f))
    assert abs(mp.normalizer(mu, cov) - f.mean()) < 4 * se


def test_paper_style_two_terms_within_bound():
    fit = load_coefficients("minimax2")
    assert fit.n_terms == 2 and sup_error(fit.a, fit.b)[0] <= 7e-3
    rng = np.random.default_rng(9)
    for mu, cov in random_cases(rng, 10, 1.5):
        z2 = mp.normalizer(mu, cov, coefficients=(fit.a, fit.b))
        # |Z2 - Z| <= sup error, since Z is an expectation of the approximated function
        assert abs(z2 - ref_z(mu, cov)) <= fit.sup_error * (1 + 1e-9)


@pytest.mark.parametrize("name", ["minimax4", "minimax6"])
def test_coefficient_sets_are_selectable(name):
    fit = load_coefficients(name)
    mu, cov = np.array([0.1, 0, 0]), np.eye(3) * 0.04
    z = mp.normalizer(mu, cov, coefficients=(fit.a, fit.b))
    assert abs(z - ref_z(mu, cov)) <= fit.sup_error * (1 + 1e-9)


def test_closed_form_far_out_in_width():
    """Gibbs sd 30 .. 1000 (the default rule alone: -4.3e-6 at 30, -2.9e-3 at 1000)."""
    rng = np.random.default_rng(10)
    for s in (30.0, 100.0, 1000.0):
        A = rng.standard_normal((3, 3))
        cov = s * s * (A @ A.T / 3 + 0.05 * np.eye(3))
        mu = rng.standard_normal(3) * s
        assert abs(mp.normalizer(mu, cov) / ref_z(mu, cov) - 1) <= 1e-6


@pytest.mark.parametrize("deg", [170.0, 178.0, 179.5])
def test_closed_form_mean_far_from_tangent(deg):
    """A 1° PG whose mean is ``deg`` from its tangent point (|μ| = tan(deg/2) up to 229)."""
    r = np.tan(np.deg2rad(deg) / 2)
    sd = np.deg2rad(1.0) / 2
    mu = np.array([r, 0.0, 0.0])
    cov = np.diag([((1 + r * r) * sd) ** 2, (r * sd) ** 2, (r * sd) ** 2])
    assert abs(mp.normalizer(mu, cov) / ref_z(mu, cov) - 1) <= 1e-6
