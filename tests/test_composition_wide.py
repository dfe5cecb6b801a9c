"""Wide rotation ∘ wide rotation (issue 12 item 4), against Monte Carlo of the exact composition.

References: exact samples of both inputs by rejection (tests/engine_reference.py, scipy), composed
with scipy rotations; the exact composed density by importance sampling over the latent second
pose (tests/composition_reference.py). Every generator is seeded.
"""

import numpy as np
import pytest
from composition_reference import ref_composed_logpdf
from engine_reference import pg_cov, ref_sample_pg, rot, wxyz
from scipy.spatial.transform import Rotation

import mpgpose as mp
from mpgpose.geometry import compose_qt
from mpgpose.mpg import composition
from mpgpose.mpg.rotation_moments import _B, _LOG_A, compose_moments, quaternion_moment


def _pair(deg, lever, rng, trans_m=0.01):
    X = (wxyz(rot(rng.standard_normal(4))), np.zeros(6), pg_cov(deg, trans_m))
    Y = (wxyz(rot(rng.standard_normal(4))), np.r_[0, 0, 0, 0.6 * lever, 0, 0.8 * lever],
         pg_cov(deg, trans_m))  # fmt: skip
    return X, Y


def _rms_angle(q, p):
    """Root mean square angle (rad) of the rotations ``q (n,4)`` from ``p (4,)`` (scipy)."""
    return np.sqrt(np.mean((rot(p).inv() * rot(q)).magnitude() ** 2))


def _rms_ratio(deg, n, seed):
    rng = np.random.default_rng(seed)
    X, Y = _pair(deg, 0.0, rng)
    C = mp.compose(mp.PG(*X), mp.PG(*Y))
    qc, _ = compose_qt(*ref_sample_pg(*X, n, rng), *ref_sample_pg(*Y, n, rng))
    q2, _, _ = C.sample(n, rng)
    p = wxyz(rot(X[0]) * rot(Y[0]))
    return _rms_angle(q2, p) / _rms_angle(qc, p)


@pytest.mark.parametrize("deg", [10, 20, 30, 45])
def test_rms_angle_of_wide_compositions(deg):
    """Issue 12 item 4: rms angle / Monte Carlo within [0.97, 1.03] up to 45° per axis (before:
    0.975, 0.934, 0.899, 0.861; measured now 0.9999, 0.998, 0.993, 0.980). The ratio of two
    rms estimates from 40,000 draws each has a relative standard error of about 0.4 %."""
    ratio = _rms_ratio(deg, 40_000, 70 + deg)
    assert 0.97 <= ratio <= 1.03


def test_rms_test_has_power():
    """Without the moment correction the 30° case fails the same test (0.90)."""
    old = composition.MOMENT_CORRECTION_MIN
    composition.MOMENT_CORRECTION_MIN = np.inf
    try:
        assert _rms_ratio(30, 40_000, 100) < 0.95
    finally:
        composition.MOMENT_CORRECTION_MIN = old


def test_quaternion_moments_compose_exactly():
    """E[q qᵀ] of each PG and of the product of independent draws, against sample moments
    (100,000 draws: entries' standard error below 1.6e-3, so 6e-3 is over 3.7 SE)."""
    rng = np.random.default_rng(71)
    A = rng.standard_normal((3, 3))
    mu1, S1 = np.array([0.1, -0.2, 0.05]), A @ A.T * 0.05
    mu2, S2 = np.array([0.0, 0.1, -0.1]), np.diag([0.1, 0.05, 0.2])
    samples, moments = [], []
    for mu, S in ((mu1, S1), (mu2, S2)):
        cov = np.eye(6)
        cov[:3, :3] = S
        q, _ = ref_sample_pg(np.array([1.0, 0, 0, 0]), np.r_[mu, 0, 0, 0], cov, 100_000, rng)
        samples.append(q)
        moments.append(quaternion_moment(mu[None], S[None])[0])
        assert np.allclose(moments[-1], q.T @ q / len(q), atol=6e-3)
    qc = wxyz(rot(samples[0]) * rot(samples[1]))
    M = compose_moments(moments[0][None], moments[1][None])[0]
    assert np.allclose(M, qc.T @ qc / len(qc), atol=6e-3)
    assert abs(np.trace(M) - 1.0) < 1e-12


def test_exponential_sum_of_the_moment_weight():
    """The rule behind the closed forms: Σ a_i e^(−b_i u) against (1+u)⁻³ on [0, 1e4]."""
    u = np.logspace(-8, 4, 3000)
    g = np.exp(_LOG_A[None, :] - _B[None, :] * u[:, None]).sum(axis=1)
    assert np.max(np.abs(g * (1 + u) ** 3 - 1)) < 4e-6


def _kl_wide(deg, lever, n, M, seed):
    rng = np.random.default_rng(seed)
    X, Y = _pair(deg, lever, rng)
    C = mp.compose(mp.PG(*X), mp.PG(*Y))
    qy, ty = ref_sample_pg(*Y, n, rng)
    qc, tc = compose_qt(*ref_sample_pg(*X, n, rng), qy, ty)
    d = ref_composed_logpdf(qc, tc, qy, ty, X, Y, M, rng) - C.log_pdf(qc, tc)
    return d.mean(), d.std() / np.sqrt(n), C


def test_reference_density_is_unbiased_enough():
    """The importance-sampling reference on a narrow pair, where the composition is accurate:
    KL estimates near 0 (its log is biased low by ~var/2M; M = 128 keeps that under 0.01)."""
    kl, se, _ = _kl_wide(3, 0.05, 500, 128, 72)
    assert abs(kl) < 0.01 + 3 * se


@pytest.mark.slow
def test_kl_of_wide_composition_with_a_lever():
    """Issue 12 item 4: 30° ∘ 30° (per axis), 1 cm translation spreads, 20 cm lever on Y:
    KL(exact ‖ result) ≤ 0.05 (before 0.094 ± 0.013; measured now 0.026 ± 0.007 with 2000
    samples, 128 importance draws each). 1500 samples here: SE ≈ 0.009."""
    kl, se, C = _kl_wide(30, 0.2, 1500, 128, 73)
    assert se < 0.015 and kl <= 0.05
    assert abs(np.exp(C.log_weight).sum() - 1.0) <= 1e-12


@pytest.mark.slow
def test_kl_of_wide_rotations_alone():
    """30° ∘ 30°, no lever: KL(exact ‖ result) 0.03-0.06 over seeds (SE 0.01-0.02, the tail
    near 180° dominating it), not reliably under the 0.05 stated for the lever case; the paired
    difference to the first-order result on the same samples (0.12 before) shows the gain. At
    45° ∘ 45° the estimate is dominated by the few composed rotations near 180°, where a PG's
    density vanishes and the exact one does not (0.9 ± 0.5 nats, 1.9 ± 0.9 before): no finite
    KL target is meaningful there; the rms test covers it."""
    rng = np.random.default_rng(74)
    X, Y = _pair(30, 0.0, rng)
    qy, ty = ref_sample_pg(*Y, 1500, rng)
    qc, tc = compose_qt(*ref_sample_pg(*X, 1500, rng), qy, ty)
    lp = ref_composed_logpdf(qc, tc, qy, ty, X, Y, 128, rng)
    new = mp.compose(mp.PG(*X), mp.PG(*Y)).log_pdf(qc, tc)
    old = composition.MOMENT_CORRECTION_MIN
    composition.MOMENT_CORRECTION_MIN = np.inf
    try:
        first_order = mp.compose(mp.PG(*X), mp.PG(*Y)).log_pdf(qc, tc)
    finally:
        composition.MOMENT_CORRECTION_MIN = old
    gain = new - first_order
    assert np.mean(lp - new) <= 0.08
    assert gain.mean() > 0.04 and gain.mean() > 4 * gain.std() / np.sqrt(len(gain))


def test_one_exact_side_is_untouched():
    """The correction never runs when a side is exactly known (the pipeline's feature ∘
    feature-to-object transform): the result is X rotated, its density X's at the preimage."""
    rng = np.random.default_rng(75)
    X = mp.PG(wxyz(rot(rng.standard_normal(4))), np.r_[0, 0, 0, 0.02, 0, 0.1], pg_cov(40, 0.02))
    qY = wxyz(Rotation.from_rotvec([0.3, -0.2, 0.1]))
    C = mp.compose(X, (qY, np.zeros(3)))
    qx, tx, _ = X.sample(1000, rng)
    qc, tc = compose_qt(qx, tx, qY, np.zeros(3))
    assert np.allclose(C.log_pdf(qc, tc), X.log_pdf(qx, tx), atol=1e-8)
