"""Composition and inverse against Monte Carlo of composed samples."""

import numpy as np
import pytest
from composition_reference import lever_kl
from engine_reference import pg_cov, ref_pg_logpdf, ref_sample_pg, rot, wxyz

import mpgpose as mp
from mpgpose.geometry import compose_qt, inverse_qt, to_chart


def _kl_composed_with_exact(rot_deg, lever_m, trans_m, n, seed):
    """KL(reference || result) for X ∘ (q_Y, t_Y), X a PG, Y exactly known.

    With Y exact, T = T_X T_Y has density p_X(T T_Y⁻¹) (the measure is invariant and the
    translation shift has unit Jacobian), so the reference log density of a composed sample is
    the reference log density of the X sample it came from.
    """
    rng = np.random.default_rng(seed)
    pX = wxyz(rot(rng.standard_normal(4)))
    mX, SX = np.r_[0, 0, 0, 0.1, 0.2, 0.8], pg_cov(rot_deg, trans_m)
    X = mp.PG(pX, mX, SX)
    qY = wxyz(rot(rng.standard_normal(4)))
    tY = lever_m * np.array([0.6, 0.0, 0.8])
    C = mp.compose(X, (qY, tY))
    qx, tx = ref_sample_pg(pX, mX, SX, n, rng)
    qc, tc = compose_qt(qx, tx, qY, tY)
    d = ref_pg_logpdf(qx, tx, pX, mX, SX) - C.log_pdf(qc, tc)
    return d.mean(), d.std() / np.sqrt(n), C


def test_narrow_composition_kl():
    kl, se, C = _kl_composed_with_exact(5, 0.05, 0.01, 100_000, 21)
    assert se < 0.002 and kl <= 0.02
    assert len(C) == 1  # narrow: no splitting needed


@pytest.mark.slow  # 15,625 pieces: log_pdf of 5000 samples takes 10-40 s on a loaded machine
def test_lever_arm_of_one_metre_at_ten_degrees():
    """Issue 12 item 3: KL ≤ 0.02 up to 1 m at 10° (measured 0.005-0.007 over three geometries
    with 20,000 samples; 0.023-0.032 when the piece grid reached 2.5 sd), weight kept to 1e-12.
    5000 samples: SE ≈ 0.0025."""
    kl, se, C = lever_kl(10, 1.0, 5000, 61)
    assert se < 0.005 and kl <= 0.02
    assert abs(np.exp(C.log_weight).sum() - 1.0) <= 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("seed", [62, 63])
@pytest.mark.parametrize("rot_deg, lever_m", [(10, 1.0), (10, 0.5), (7, 1.0)])
def test_lever_arms_over_geometries(rot_deg, lever_m, seed):
    kl, se, C = lever_kl(rot_deg, lever_m, 20_000, seed)
    assert se < 0.005 and kl <= 0.02
    assert abs(np.exp(C.log_weight).sum() - 1.0) <= 1e-12


def test_wide_composition_kl():
    kl, se, C = _kl_composed_with_exact(45, 0.10, 0.01, 10_000, 22)
    assert se < 0.005 and kl <= 0.05
    assert len(C) > 1  # it had to split


def test_wide_without_splitting_would_fail():
    """The criterion has power: plain linearization of the 45°/10 cm case is far off."""
    rng = np.random.default_rng(23)
    X = mp.PG(np.array([1.0, 0, 0, 0]), np.r_[0, 0, 0, 0.1, 0.2, 0.8], pg_cov(45, 0.01))
    tY = np.array([0.1, 0, 0])
    C = mp.compose(X, (np.array([1.0, 0, 0, 0]), tY), split_tolerance=1e12)
    qx, tx = ref_sample_pg(X.tangent[0], X.mean[0], X.cov[0], 20_000, rng)
    qc, tc = compose_qt(qx, tx, np.array([1.0, 0, 0, 0]), tY)
    assert np.mean(X.log_pdf(qx, tx) - C.log_pdf(qc, tc)) > 0.5


def test_both_uncertain_moments_match_monte_carlo():
    rng = np.random.default_rng(24)
    pX, mX, SX = wxyz(rot(rng.standard_normal(4))), np.r_[0, 0, 0, 0.1, 0.2, 0.8], pg_cov(8, 0.01)
    pY, mY, SY = wxyz(rot(rng.standard_normal(4))), np.r_[0, 0, 0, 0.05, 0, 0], pg_cov(8, 0.005)
    C = mp.compose(mp.PG(pX, mX, SX), mp.PG(pY, mY, SY))
    n = 100_000
    qx, tx = ref_sample_pg(pX, mX, SX, n, rng)
    qy, ty = ref_sample_pg(pY, mY, SY, n, rng)
    qc, tc = compose_qt(qx, tx, qy, ty)
    q2, t2, _ = C.sample(n, rng)
    p = C.tangent[np.argmax(C.weights)]
    ya = np.c_[to_chart(p, qc), tc]
    yb = np.c_[to_chart(p, q2), t2]
    se = np.sqrt(ya.var(axis=0) / n + yb.var(axis=0) / n)
    assert np.all(np.abs(ya.mean(axis=0) - yb.mean(axis=0)) < 4 * se + 1e-5)
    # The rotation of a product of two uncertain PGs is not exactly a PG: with 8° spreads each
    # the covariances agree to a few percent (measured 4%).
    ca, cb = np.cov(ya.T), np.cov(yb.T)
    mc_se = np.sqrt(2.0 * np.outer(np.diag(ca), np.diag(ca)) / n)  # sampling error of a cov entry
    assert np.all(np.abs(ca - cb) <= 0.06 * np.abs(ca) + 4 * mc_se)


def test_compose_with_exact_left_pose_is_exact():
    rng = np.random.default_rng(25)
    Y = mp.PG(wxyz(rot(rng.standard_normal(4))), np.r_[0, 0, 0, 0.02, 0, 0.1], pg_cov(30, 0.02))
    qX, tX = wxyz(rot(rng.standard_normal(4))), np.array([0.1, -0.2, 0.9])
    C = mp.compose((qX, tX), Y)
    qy, ty, _ = Y.sample(2000, rng)
    qc, tc = compose_qt(qX, tX, qy, ty)
    assert np.allclose(C.log_pdf(qc, tc), Y.log_pdf(qy, ty), atol=1e-8)


@pytest.mark.parametrize("rot_deg", [5, 40])
def test_inverse_kl(rot_deg):
    rng = np.random.default_rng(26)
    pX, mX, SX = (
        wxyz(rot(rng.standard_normal(4))),
        np.r_[0, 0, 0, 0.05, 0.1, 0.2],
        pg_cov(rot_deg, 0.01),
    )
    X = mp.PG(pX, mX, SX)
    inv = X.inverse()
    qx, tx = ref_sample_pg(pX, mX, SX, 10_000, rng)
    qi, ti = inverse_qt(qx, tx)
    d = ref_pg_logpdf(qx, tx, pX, mX, SX) - inv.log_pdf(qi, ti)
    assert d.std() / np.sqrt(len(d)) < 0.005 and d.mean() <= 0.05


def test_mixture_composition_weights_are_products():
    A = mp.MPG.from_weights(
        np.array([[1.0, 0, 0, 0], [0, 0, 0, 1.0]]), np.zeros((2, 6)),
        np.array([pg_cov(3, 0.01)] * 2), [0.3, 0.7],
    )  # fmt: skip
    B = mp.MPG.from_weights(
        np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]]), np.zeros((2, 6)),
        np.array([pg_cov(3, 0.01)] * 2), [0.4, 0.6],
    )  # fmt: skip
    C = mp.compose(A, B)
    assert np.allclose(np.sort(C.weights), np.sort(np.outer([0.3, 0.7], [0.4, 0.6]).ravel()))
