"""Reduction at scale (issue 12): the cap's merge bound, memory linear in the component count,
and the mass the budget cannot hold going to the uniform, never into a far-away mode.

References are independent of the reduction code: Monte Carlo KL between Gaussian mixtures,
Runnalls' bound from ``numpy.linalg.slogdet``, region masses estimated by sampling.
"""

import tracemalloc

import numpy as np
from engine_reference import pg_cov

import mpgpose as mp
from mpgpose.geometry import from_chart, quat_from_axis_angle
from mpgpose.mpg import reduction


def _log_gauss(y, mu, S):
    """log N(y; mu, S) for y (n,6): the test's own Gaussian density."""
    L = np.linalg.cholesky(S)
    z = np.linalg.solve(L, (y - mu).T)
    return -0.5 * np.sum(z * z, axis=0) - np.sum(np.log(np.diag(L))) - 3 * np.log(2 * np.pi)


def _random_spd(rng, scale):
    A = rng.standard_normal((6, 6)) * 0.4
    return (A @ A.T + np.eye(6)) * np.outer(scale, scale)


def _cap_cost_and_runnalls(m, mu, P):
    """Member 1 merged into seed 0 of the two-component ``m``: the cap's cost U (absolute
    weights), the weights, member 1's share f, the merged covariance and Runnalls' bound B,
    computed here from the moments."""
    U = reduction._Capper(m).bound(0)[1] * m.weights.max()  # back to absolute weights
    w = m.weights
    f = w[1] / w.sum()
    d = mu[1] - mu[0]
    P_pair = f * P[1] + (1 - f) * P[0] + f * (1 - f) * np.outer(d, d)
    ld = [np.linalg.slogdet(X)[1] for X in (P_pair, P[1], P[0])]
    B = 0.5 * (w.sum() * ld[0] - w[1] * ld[1] - w[0] * ld[2])
    return U, w, f, P_pair, B


def test_merge_bound_is_above_runnalls_and_the_true_merge_kl():
    """U(i,s) = w_i KL(N_i||N_s) (the cap's cost) is >= Runnalls' bound B(i,s), which is >= the
    KL of the actual moment-matched merge (Monte Carlo); U -> B as w_i / w_s -> 0. Both
    components share one tangent point, so the chart plays no part (plain Gaussians in R^6)."""
    rng = np.random.default_rng(81)
    scale = np.array([0.05] * 3 + [0.01] * 3)
    for trial in range(6):
        P = np.array([_random_spd(rng, scale) for _ in range(2)])
        mu = np.zeros((2, 6))
        mu[1] = rng.standard_normal(6) * scale * (0.5 + trial)  # 0.5 .. 5.5 sd apart
        ws = np.array([1.0, rng.uniform(0.05, 1.0)])  # seed 0 the heavier
        m = mp.MPG.from_weights(np.tile([1.0, 0, 0, 0], (2, 1)), mu, P, ws / ws.sum())
        U, w, f, P_pair, B = _cap_cost_and_runnalls(m, mu, P)
        assert U >= B - 1e-12
        # KL(before || after) by Monte Carlo over the two-component mixture
        n = 40_000
        k = rng.random(n) < f
        y = np.where(
            k[:, None],
            rng.multivariate_normal(mu[1], P[1], n),
            rng.multivariate_normal(mu[0], P[0], n),
        )
        before = np.logaddexp(np.log(w[1]) + _log_gauss(y, mu[1], P[1]),
                              np.log(w[0]) + _log_gauss(y, mu[0], P[0]))  # fmt: skip
        mu_pair = f * mu[1] + (1 - f) * mu[0]
        lr = before - np.log(w.sum()) - _log_gauss(y, mu_pair, P_pair)
        kl = w.sum() * lr.mean()  # the merge's KL in the unnormalized mixture's units
        se = w.sum() * lr.std() / np.sqrt(n)
        assert kl <= B + 3 * se + 1e-4
    # the light-member limit: U and B agree to first order in w_i / w_s
    P = np.array([_random_spd(rng, scale) for _ in range(2)])
    mu = np.zeros((2, 6))
    mu[1] = scale * 2.0
    m = mp.MPG.from_weights(np.tile([1.0, 0, 0, 0], (2, 1)), mu, P, [1 - 1e-4, 1e-4])
    U, w, f, P_pair, B = _cap_cost_and_runnalls(m, mu, P)
    assert abs(U / B - 1) < 1e-3


def _blob(K, rng, spread=0.3):
    """K components with tangents spread ~spread (Gibbs) around the identity, 5 cm in t."""
    t = from_chart(np.array([1.0, 0, 0, 0]), rng.normal(0, spread, (K, 3)))
    mean = np.zeros((K, 6))
    mean[:, 3:] = rng.normal(0, 0.05, (K, 3)) + [0, 0, 1]
    cov = np.array([np.diag([0.05**2] * 3 + [0.01**2] * 3)] * K)
    return mp.MPG.from_weights(t, mean, cov, rng.dirichlet(np.ones(K)))


def _peak_bytes(fn):
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_reduce_memory_is_linear_in_the_component_count_never_quadratic():
    """reduce 10,000 -> 64: peak traced memory O(N) (an N x N table of doubles would be 800 MB;
    one (N,6,6) array is 2.9 MB); doubling N at most ~doubles the peak."""
    rng = np.random.default_rng(82)
    m10, m20 = _blob(10_000, rng), _blob(20_000, rng)
    for m in (m10, m20):
        m.chol  # noqa: B018  (the inputs' own factors are part of the inputs)
    p10 = _peak_bytes(lambda: mp.reduce(m10))
    p20 = _peak_bytes(lambda: mp.reduce(m20))
    assert len(mp.reduce(m10)) <= 64
    assert p10 < 40 * 2**20
    assert p20 < 2.5 * p10


def _modes_case():
    """A heavy mode made of 200 light components (0.6 in all, 0.003 each) at the identity and
    8 single components of weight 0.05 at yaw 40°, 80°, ..., 320° (each 40° from the next: many
    sd apart). Translation 1 m ahead for all."""
    rng = np.random.default_rng(83)
    K0 = 200
    t0 = from_chart(np.array([1.0, 0, 0, 0]), rng.normal(0, 0.005, (K0, 3)))
    yaws = np.deg2rad(40.0 * np.arange(1, 9))
    t1 = quat_from_axis_angle(np.array([0, 0, 1.0]), yaws)
    tangent = np.concatenate([t0, t1])
    mean = np.zeros((K0 + 8, 6))
    mean[:, 3:] = [0, 0, 1.0]
    mean[:K0, 3:] += rng.normal(0, 0.002, (K0, 3))
    cov = np.array([pg_cov(3.4, 0.005)] * (K0 + 8))
    w = np.r_[np.full(K0, 0.6 / K0), np.full(8, 0.05)]
    centres = np.concatenate([[[1.0, 0, 0, 0]], t1])
    return mp.MPG.from_weights(tangent, mean, cov, w, box=([-1, -1, 0], [1, 1, 2])), centres


def _region_mass(m, centres, rng, n=40_000, radius_deg=12.0):
    """Fraction of n samples of m within radius_deg (rotation) of each centre ``(C,)``."""
    q, _, _ = m.sample(n, rng)
    ang = 2 * np.arccos(np.clip(np.abs(q @ centres.T), 0, 1))  # (n,C), sign-invariant
    return np.mean(ang < np.deg2rad(radius_deg), axis=0)


def test_cap_holds_the_heavy_mode_and_sends_the_rest_to_the_uniform():
    """Cap 4 on a heavy mode of 200 light components + 8 heavier far singletons: the heavy mode
    keeps its mass (a seed per component weight alone would drop it for the singletons), no
    region gains mass (nothing is merged into a far-away mode), and the mass lost from the
    regions is the uniform's gain (region masses by sampling each mixture)."""
    m, centres = _modes_case()
    r = m.reduce(max_components=4, prune_mass=0.0)
    assert len(r) <= 4
    assert np.isclose(r.weights.sum() + r.uniform_weight, 1.0, atol=1e-12)
    rng = np.random.default_rng(84)
    before = _region_mass(m, centres, rng)
    after = _region_mass(r, centres, rng)
    se = 3 * np.sqrt(0.25 / 40_000)
    assert after[0] >= before[0] - 0.01  # the heavy mode is held
    assert np.all(after <= before + se + 0.002)  # no region gains mass
    # three of the singletons are held, five go to the uniform (0.25): no merged blob
    assert np.isclose(r.uniform_weight, 0.25, atol=1e-9)
    lost = np.sum(before - after)
    assert abs(lost - r.uniform_weight) < 0.03
