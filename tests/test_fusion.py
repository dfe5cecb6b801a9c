"""Fusion against an importance-sampling reference of the normalized product."""

import numpy as np
from engine_reference import pg_cov, quat_close, ref_pg_logpdf, ref_sample_pg

import mpgpose as mp
from mpgpose.geometry import quat_distance, quat_from_axis_angle

Z_AXIS = np.array([0.0, 0.0, 1.0])


def yaw(deg):
    return quat_from_axis_angle(Z_AXIS, np.deg2rad(deg))


def test_fusion_kl_and_evidence_against_importance_sampling():
    rng = np.random.default_rng(11)
    pA, mA, SA = yaw(0), np.r_[0, 0, 0, 0, 0, 1.0], pg_cov(10, 0.01)
    pB, mB, SB = yaw(20), np.r_[0, 0, 0, 0.005, 0, 1.0], pg_cov(10, 0.01)
    A, B = mp.PG(pA, mA, SA), mp.PG(pB, mB, SB)
    F = mp.fuse(A, B)
    q, t = ref_sample_pg(pA, mA, SA, 400_000, rng)
    la = ref_pg_logpdf(q, t, pA, mA, SA)
    lb = ref_pg_logpdf(q, t, pB, mB, SB)
    evidence = np.mean(np.exp(lb))  # ∫ pA pB = E_A[pB]
    se_ev = np.std(np.exp(lb)) / np.sqrt(len(lb))
    assert se_ev < 0.005 * evidence
    assert abs(np.exp(F.meta["log_evidence"]) / evidence - 1) <= 0.02
    w = np.exp(lb - lb.max())
    w /= w.sum()
    terms = la + lb - np.log(evidence) - F.log_pdf(q, t)
    kl = float(w @ terms)
    se = np.sqrt(w @ (terms - kl) ** 2 * np.sum(w**2))
    assert se < 0.002
    assert kl <= 0.02
    # the posterior sits between the inputs (about 10 degrees each way)
    assert abs(np.rad2deg(quat_distance(F.tangent[0], yaw(10)))) < 1.0


def test_yaw_wraparound_fuses_to_180():
    A = mp.PG(yaw(179), None, pg_cov(5, 0.01))
    B = mp.PG(yaw(-179), None, pg_cov(5, 0.01))
    F = mp.fuse(A, B)
    assert quat_close(F.tangent[0], yaw(180)) < 1e-6
    assert np.abs(F.mean[0, :3]).max() < 1e-9


def test_uniform_alone_leaves_pg_unchanged():
    rng = np.random.default_rng(12)
    A = mp.PG(yaw(30), np.r_[0, 0, 0, 0.1, 0, 0.8], pg_cov(12, 0.02))
    U = mp.MPG.uniform(([-2, -2, -2], [2, 2, 3]))
    F = mp.fuse(A, U)
    q, t, _ = A.sample(500, rng)
    assert np.allclose(F.log_pdf(q, t), A.log_pdf(q, t), atol=1e-9)
    assert np.isclose(F.meta["log_evidence"], -np.log(np.pi**2 * U.box.volume))


def test_wrong_hypothesis_loses_its_mass():
    # A: two hypotheses (right at yaw 0, wrong at yaw 90); B is consistent with the right one.
    A = mp.MPG.from_weights(
        np.stack([yaw(0), yaw(90)]),
        np.array([[0, 0, 0, 0, 0, 1.0]] * 2),
        np.array([pg_cov(10, 0.01)] * 2),
        [0.5, 0.5],
    )
    B = mp.PG(yaw(5), np.r_[0, 0, 0, 0.002, 0, 1.0], pg_cov(10, 0.01))
    F = mp.fuse(A, B)
    near = np.rad2deg(quat_distance(F.tangent, yaw(2.5))) < 10
    assert F.weights[near].sum() >= 0.9


def test_iterated_linearization_improves_far_apart_evidence():
    """Inputs 30° apart with 20° spreads: 3 rounds beat 1 and land within 2% of Monte Carlo."""
    rng = np.random.default_rng(13)
    pA, mA, SA = yaw(0), np.r_[0, 0, 0, 0, 0, 1.0], pg_cov(20, 0.01)
    pB, mB, SB = yaw(30), np.r_[0, 0, 0, 0, 0, 1.0], pg_cov(20, 0.01)
    q, t = ref_sample_pg(pA, mA, SA, 200_000, rng)
    ev = np.mean(np.exp(ref_pg_logpdf(q, t, pB, mB, SB)))
    errs = {}
    for it in (1, 3):
        F = mp.fuse(mp.PG(pA, mA, SA), mp.PG(pB, mB, SB), iterations=it)
        errs[it] = abs(np.exp(F.meta["log_evidence"]) / ev - 1)
    assert errs[3] <= 0.02 and errs[3] <= errs[1]


def test_fuse_many_and_mixture_pairs():
    comps = [yaw(d) for d in (0, 120, 240)]
    A = mp.MPG.from_weights(
        np.stack(comps), np.tile(np.r_[0, 0, 0, 0, 0, 1.0], (3, 1)),
        np.array([pg_cov(8, 0.01)] * 3), [1 / 3] * 3, uniform_weight=0.1,
        box=([-1, -1, 0], [1, 1, 2]),
    )  # fmt: skip
    B = mp.PG(yaw(118), np.r_[0, 0, 0, 0, 0, 1.0], pg_cov(8, 0.01))
    F = mp.fuse_many([A, B, B])
    assert np.isclose(F.weights.sum() + F.uniform_weight, 1.0)
    best = np.argmax(F.weights)
    assert np.rad2deg(quat_distance(F.tangent[best], yaw(118))) < 3
    assert F.weights[best] > 0.95


def test_fast_chart_maps_and_nan_linalg_match_references():
    """The few-call chart maps of fusion against mpgpose.geometry, the bare LAPACK gufuncs
    against numpy.linalg (NaN exactly where a matrix is not PD / singular)."""
    from mpgpose import linalg as la
    from mpgpose.geometry import canonical, from_chart, skew, to_chart
    from mpgpose.mpg.fastchart import from_chart_fast, skew_fast, to_chart_fast

    rng = np.random.default_rng(14)
    p, q = canonical(rng.standard_normal((7, 4))), canonical(rng.standard_normal((7, 4)))
    x = rng.standard_normal((7, 3))
    assert np.allclose(from_chart_fast(p, x), from_chart(p, x), rtol=0, atol=1e-14)
    assert np.allclose(to_chart_fast(p, q), to_chart(p, q), rtol=1e-12, atol=1e-12)
    assert np.array_equal(skew_fast(x), skew(x))
    A = rng.standard_normal((4, 6, 6))
    S = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(6)
    S[2] = -S[2]  # not positive definite
    with np.errstate(invalid="ignore"):
        L, inv = la.cholesky_nan(S), la.inv_nan(np.concatenate([S, np.zeros((1, 6, 6))]))
    ok = [0, 1, 3]
    assert np.isnan(L[2]).all() and np.allclose(L[ok], np.linalg.cholesky(S[ok]))
    assert np.allclose(inv[:4], np.linalg.inv(S)) and np.isnan(inv[4]).all()
    assert np.isnan(la.cholesky(S)[2]).all()
