"""Quaternion, dual-quaternion and chart maths against scipy and finite differences."""

import numpy as np
import pytest
from engine_reference import quat_close, ref_gibbs, rot, wxyz

from mpgpose import geometry as g


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def rand_q(rng, n):
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_product_matches_scipy(rng):
    a, b = rand_q(rng, 50), rand_q(rng, 50)
    assert quat_close(g.qmul(a, b), wxyz(rot(a) * rot(b))).max() < 1e-12


def test_matrix_round_trip_and_scipy(rng):
    q = rand_q(rng, 200)
    R = g.quat_to_matrix(q)
    assert np.abs(R - rot(q).as_matrix()).max() < 1e-12
    assert quat_close(g.matrix_to_quat(R), q).max() < 1e-12
    # near 180 degrees (trace ≈ -1): Shepperd's pivot keeps it accurate
    q180 = g.quat_from_axis_angle(rng.standard_normal((20, 3)), np.full(20, np.pi - 1e-9))
    assert quat_close(g.matrix_to_quat(g.quat_to_matrix(q180)), q180).max() < 1e-7


def test_rotate_and_inverse(rng):
    q, v = rand_q(rng, 30), rng.standard_normal((30, 3))
    assert np.abs(g.rotate(q, v) - rot(q).apply(v)).max() < 1e-12
    assert quat_close(g.qmul(q, g.qinv(q)), np.array([1.0, 0, 0, 0])).max() < 1e-12


def test_dual_quaternion_product_is_pose_composition(rng):
    q1, q2 = rand_q(rng, 20), rand_q(rng, 20)
    t1, t2 = rng.standard_normal((20, 3)), rng.standard_normal((20, 3))
    q, t = g.dq_to_qt(g.dq_mul(g.dq_from_qt(q1, t1), g.dq_from_qt(q2, t2)))
    assert quat_close(q, wxyz(rot(q1) * rot(q2))).max() < 1e-12
    assert np.abs(t - (rot(q1).apply(t2) + t1)).max() < 1e-12
    qc, tc = g.compose_qt(q1, t1, q2, t2)
    assert np.abs(tc - t).max() < 1e-12
    qi, ti = g.inverse_qt(q1, t1)
    q0, t0 = g.compose_qt(q1, t1, qi, ti)
    assert quat_close(q0, np.array([1.0, 0, 0, 0])).max() < 1e-12 and np.abs(t0).max() < 1e-12


def test_chart_against_rotation_vectors(rng):
    p, q = rand_q(rng, 100), rand_q(rng, 100)
    x = g.to_chart(p, q)
    assert np.abs(x - ref_gibbs(p, q)).max() < 1e-9
    assert np.abs(g.to_chart(p, -q) - x).max() < 1e-12  # no hemisphere bookkeeping
    assert quat_close(g.from_chart(p, x), q).max() < 1e-12


def test_chart_change_is_exact(rng):
    pA, pB, q = rand_q(rng, 50), rand_q(rng, 50), rand_q(rng, 50)
    d = g.to_chart(pB, pA)
    xB = g.chart_change(d, g.to_chart(pA, q))
    assert np.abs(xB - g.to_chart(pB, q)).max() < 1e-8 * (1 + np.abs(xB).max())


def test_jacobians_by_finite_differences(rng):
    u, v = 0.5 * rng.standard_normal(3), 0.5 * rng.standard_normal(3)
    j_u, j_v = g.gibbs_compose_jacobians(u, v)
    e = 1e-6
    num_u = np.stack([(g.gibbs_compose(u + e * k, v) - g.gibbs_compose(u - e * k, v)) / (2 * e)
                      for k in np.eye(3)], axis=1)  # fmt: skip
    num_v = np.stack([(g.gibbs_compose(u, v + e * k) - g.gibbs_compose(u, v - e * k)) / (2 * e)
                      for k in np.eye(3)], axis=1)  # fmt: skip
    assert np.abs(num_u - j_u).max() < 1e-7 and np.abs(num_v - j_v).max() < 1e-7
    w = rng.standard_normal(3)
    R = g.gibbs_to_matrix(u)
    assert np.abs(g.gibbs_rotate(u, w) - R @ w).max() < 1e-12


def test_gibbs_matrix_matches_chart(rng):
    x = rng.standard_normal((10, 3))
    R = g.gibbs_to_matrix(x)
    assert np.abs(R - g.quat_to_matrix(g.from_chart(np.array([1.0, 0, 0, 0]), x))).max() < 1e-12


def test_logsumexp_matches_scipy_including_infinities():
    from scipy.special import logsumexp as ref

    from mpgpose.linalg import logsumexp

    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 7)) * 300
    a[1] = -np.inf
    a[2, 3] = -np.inf
    for axis in (None, 0, 1, -1):
        np.testing.assert_allclose(logsumexp(a, axis=axis), ref(a, axis=axis), rtol=1e-13)
    assert logsumexp(np.array([])) == -np.inf


@pytest.mark.parametrize("P", [5, 300])
def test_batched_cholesky_and_solves_match_numpy(P):
    from mpgpose.linalg import cho_solve, cholesky, solve_lower, solve_upper_t

    rng = np.random.default_rng(P)
    A = rng.normal(size=(P, 6, 6))
    A = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(6)
    B = rng.normal(size=(P, 6))
    L = cholesky(A)
    np.testing.assert_allclose(L, np.linalg.cholesky(A), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.einsum("pij,pj->pi", L, solve_lower(L, B)), B, atol=1e-9)
    y = solve_upper_t(L, B)
    np.testing.assert_allclose(np.einsum("pji,pj->pi", L, y), B, atol=1e-9)
    np.testing.assert_allclose(cho_solve(L, B), np.linalg.solve(A, B[..., None])[..., 0],
                               rtol=1e-8, atol=1e-9)  # fmt: skip
    # one matrix not positive definite: NaN there, the others still factored
    A[1] = -np.eye(6)
    L = cholesky(A)
    assert np.isnan(L[1]).any() and np.isfinite(L[0]).all()
    np.testing.assert_allclose(L[0], np.linalg.cholesky(A[0]), rtol=1e-10, atol=1e-12)
