"""The fast paths of fusion (issue 12, scale): the Laplace step as a rank-3 update of the
Gauss–Newton product, the closed-form inverses of large batches, and the per-component inverses
of all-pairs products, each against an independent reference (finite differences of the exact
objective, numpy.linalg, one pair at a time through LAPACK)."""

import numpy as np

from mpgpose import linalg as la
from mpgpose.geometry import canonical, from_chart, quat_from_axis_angle, to_chart
from mpgpose.mpg import fusion


def _yaw(deg):
    return quat_from_axis_angle(np.array([0.0, 0, 1]), np.deg2rad(deg))


def _correlated_cov(rng, rot_sd, trans_sd):
    """A covariance whose rotation and translation correlate (a lever arm), as the pipeline's."""
    A = np.eye(6)
    A[3:, :3] = rng.normal(0, 0.1, (3, 3))
    D = np.diag([rot_sd**2] * 3 + [trans_sd**2] * 3)
    return A @ D @ A.T


def _objective(r, sides, y):
    """``Σ_S ½ (y_S − μ_S)ᵀ Σ_S⁻¹ (y_S − μ_S)`` at ``y = [x; t]`` in the chart at ``r``, with
    the exact chart change (mpgpose.geometry, not the fast matmul forms)."""
    q = from_chart(r, y[:3])
    total = 0.0
    for t, mu, S in sides:
        d = np.r_[to_chart(t, q), y[3:]] - mu
        total += 0.5 * d @ np.linalg.solve(S, d)
    return total


def test_laplace_step_matches_finite_difference_hessian():
    """The rank-3 (Woodbury) Laplace step equals Newton's step with the exact objective's
    Hessian and gradient at the chart point (central differences)."""
    rng = np.random.default_rng(12)
    SA, SB = _correlated_cov(rng, 0.05, 0.004), _correlated_cov(rng, 0.08, 0.006)
    mA = np.r_[0.01, -0.02, 0.0, 0.0, 0.0, 0.0]
    mB = np.r_[0.0, 0.01, 0.02, 0.003, -0.002, 0.001]
    tA, tB = _yaw(0.0), canonical(np.array([0.99, 0.05, -0.03, 0.1]))
    sides = [(tA, mA, SA), (tB, mB, SB)]
    arrays = tuple(np.asarray(x)[None] for x in (tA, mA, SA, tB, mB, SB))
    with np.errstate(all="ignore"):
        r = fusion.start_rotation(*arrays)
        _, lap = fusion._gn_product(r, fusion._sides(*arrays), exact=True)
    h = np.r_[[1e-4] * 3, [1e-5] * 3]
    g, H = np.zeros(6), np.zeros((6, 6))
    for i in range(6):
        ei = np.eye(6)[i] * h[i]
        g[i] = (_objective(r[0], sides, ei) - _objective(r[0], sides, -ei)) / (2 * h[i])
        for j in range(6):
            ej = np.eye(6)[j] * h[j]
            H[i, j] = (
                _objective(r[0], sides, ei + ej) - _objective(r[0], sides, ei - ej)
                - _objective(r[0], sides, ej - ei) + _objective(r[0], sides, -ei - ej)
            ) / (4 * h[i] * h[j])  # fmt: skip
    step = -np.linalg.solve(H, g)
    H_model = np.linalg.inv(lap[1][0])
    assert np.allclose(H_model, H, rtol=2e-4, atol=1e-4 * np.abs(H).max())
    assert np.allclose(lap[0][0], step, rtol=1e-4, atol=1e-8)
    # decrement² of the rotation step: m_xᵀ (Schur complement of H on x) m_x
    schur = H[:3, :3] - H[:3, 3:] @ np.linalg.solve(H[3:, 3:], H[3:, :3])
    assert np.isclose(lap[3][0], step[:3] @ schur @ step[:3], rtol=1e-3)


def test_closed_form_inverses_match_numpy():
    """inv_det / inv_logdet_pd of large batches (closed forms) against numpy.linalg; singular
    and indefinite matrices are flagged, not silently inverted."""
    rng = np.random.default_rng(3)
    n_batch = la.CLOSED_FORM_MIN + 5
    for n in (3, 6):
        B = rng.standard_normal((n_batch, n, n))
        S = B @ B.swapaxes(1, 2) + 0.01 * np.eye(n)
        inv, det = la.inv_det(S)
        assert np.allclose(inv, np.linalg.inv(S), rtol=1e-9, atol=1e-9 * np.abs(inv).max())
        assert np.allclose(det, np.linalg.det(S), rtol=1e-9)
        S[0] = 0.0
        with np.errstate(all="ignore"):
            inv, det = la.inv_det(S)
        assert not det[0] > 0 and not np.isfinite(inv[0]).all()  # 0 or NaN: never used
    B = rng.standard_normal((n_batch, 3, 3))
    M = B + B.swapaxes(1, 2)
    pd = np.linalg.eigvalsh(M)[:, 0] > 0
    for rows in (slice(None), slice(0, 10)):  # closed form and LAPACK paths
        with np.errstate(invalid="ignore"):
            inv, log_det = la.inv_logdet_pd(M[rows])
        assert np.array_equal(np.isfinite(log_det), pd[rows])
        assert np.allclose(log_det[pd[rows]], np.log(np.linalg.det(M[rows][pd[rows]])))
        assert np.allclose(inv, np.linalg.inv(M[rows]))


def test_batch_kernels_equal_pairs_one_at_a_time():
    """One evaluation of 70 pairs (closed-form inverses, Σ⁻¹ per component of an all-pairs
    product) gives every pair the Gauss–Newton product and Laplace step it gets alone (LAPACK,
    Σ⁻¹ per pair)."""
    rng = np.random.default_rng(7)
    K = 70
    tA = canonical(_yaw(0.0) + rng.normal(0, 0.05, (K, 4)))
    mA = np.c_[rng.normal(0, 0.02, (K, 3)), rng.normal(0, 0.01, (K, 3)) + [0, 0, 1.0]]
    SA = np.array([_correlated_cov(rng, 0.05, 0.005) for _ in range(K)])
    tB, mB = _yaw(2.0)[None], np.r_[0, 0, 0, 0.002, 0, 1.0][None]
    SB = _correlated_cov(rng, 0.04, 0.004)[None]
    ib = np.zeros(K, dtype=int)
    sides = (tA, mA, SA, tB[ib], mB[ib], SB[ib])
    with np.errstate(all="ignore"):
        r = fusion.start_rotation(*sides)
        pre = fusion._sides(*sides, pairs=(SA, SB, np.arange(K), ib))
        gn, lap = fusion._gn_product(r, pre, exact=True)
        for k in range(K):
            one = tuple(x[k : k + 1] for x in sides)
            gn1, lap1 = fusion._gn_product(r[k : k + 1], fusion._sides(*one), exact=True)
            for x, x1 in zip(gn + lap, gn1 + lap1, strict=True):
                assert np.allclose(x[k], x1[0], rtol=1e-7, atol=1e-9 * np.abs(x1).max())


def test_evaluation_in_passes_equals_one_batch(monkeypatch):
    """Large batches are evaluated ``_EVAL_CHUNK`` pairs at a time: the same numbers."""
    rng = np.random.default_rng(9)
    K = 40
    tA = canonical(_yaw(0.0) + rng.normal(0, 0.05, (K, 4)))
    mA = np.c_[rng.normal(0, 0.02, (K, 3)), rng.normal(0, 0.01, (K, 3)) + [0, 0, 1.0]]
    SA = np.array([_correlated_cov(rng, 0.05, 0.005) for _ in range(K)])
    sides = (tA, mA, SA, tA[::-1], mA[::-1], SA[::-1])
    with np.errstate(all="ignore"):
        r = fusion.start_rotation(*sides)
        pre = fusion._sides(*sides)
        whole = fusion._gn_product(r, pre, exact=True)
        monkeypatch.setattr(fusion, "_EVAL_CHUNK", 7)
        parts = fusion._gn_product(r, pre, exact=True)
    for x, y in zip(whole[0] + whole[1], parts[0] + parts[1], strict=True):
        assert np.allclose(x, y, rtol=1e-12, atol=0.0)
