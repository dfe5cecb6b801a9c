"""Fusion of wide PGs far apart (issue 12, item 2), against importance sampling.

The reference is built from ``engine_reference`` only (scipy rotations, multivariate normals,
quadrature normalizers, rejection sampling): the log evidence ``log ∫ pA pB dS dt`` and
KL(exact ‖ fused) by importance sampling with a defensive proposal, an equal mixture of A, B
and PGs at the midpoints of both arcs between the means (1.5 times the product's rotation
spread), so that narrow pairs far apart (product between the two, many sd from each) are
covered as well as the two-mode products near 180°.
"""

import numpy as np
import pytest
from engine_reference import ref_pg_logpdf, ref_sample_pg, ref_z, rot, wxyz
from scipy.spatial.transform import Rotation
from scipy.stats import multivariate_normal

import mpgpose as mp
from mpgpose.geometry import quat_from_axis_angle, to_chart
from mpgpose.mpg import wide_fusion

Z_AXIS = np.array([0.0, 0.0, 1.0])
T_SD = 0.01


def yaw(deg):
    return quat_from_axis_angle(Z_AXIS, np.deg2rad(deg))


def _midpoints(pA, pB):
    """Rotations halfway along the short and the long arc from pA to pB (scipy)."""
    rv = (rot(pA).inv() * rot(pB)).as_rotvec()
    th = np.linalg.norm(rv)
    axis = rv / th if th > 0 else Z_AXIS
    short = rot(pA) * Rotation.from_rotvec(0.5 * rv)
    long_ = rot(pA) * Rotation.from_rotvec(0.5 * (th - 2 * np.pi) * axis)
    return wxyz(short), wxyz(long_)


def _reference(pgs_a, pgs_b, n, rng, spread):
    """Importance sampling of the product of two PGs ``(p, mean, cov)``: log evidence,
    samples, their exact normalized log density and self-normalized weights."""
    (pA, mA, SA), (pB, mB, SB) = pgs_a, pgs_b
    qm_short, qm_long = _midpoints(pA, pB)
    cm = np.diag([spread**2] * 3 + [T_SD**2 / 2] * 3)
    tm = 0.5 * (mA[3:] + mB[3:])
    comps = [(pA, mA, SA), (pB, mB, SB), (qm_short, np.r_[0, 0, 0, tm], cm),
             (qm_long, np.r_[0, 0, 0, tm], cm)]  # fmt: skip
    qs, ts = zip(*(ref_sample_pg(p, m, c, n // 4, rng) for p, m, c in comps), strict=True)
    q, t = np.concatenate(qs), np.concatenate(ts)
    lc = np.stack([ref_pg_logpdf(q, t, p, m, c) for p, m, c in comps])
    log_prop = np.logaddexp.reduce(lc, axis=0) - np.log(len(comps))
    lw = lc[0] + lc[1] - log_prop
    mx = lw.max()
    w = np.exp(lw - mx)
    log_ev = float(np.log(w.mean()) + mx)
    w /= w.sum()
    return log_ev, q, t, lc[0] + lc[1] - log_ev, w


def _yaw_pg(deg, s, t=(0.0, 0.0, 1.0)):
    return yaw(deg), np.r_[0, 0, 0, t], np.diag([s * s] * 3 + [T_SD**2] * 3)


def _check(pgs_a, pgs_b, s, n, seed, max_nats, max_kl):
    rng = np.random.default_rng(seed)
    F = mp.fuse(mp.PG(*pgs_a), mp.PG(*pgs_b), reduce=False)
    log_ev, q, t, lp, w = _reference(pgs_a, pgs_b, n, rng, min(1.0, 1.5 * s / np.sqrt(2)))
    assert 1.0 / np.sum(w**2) > 2000  # effective sample size of the reference
    err = F.meta["log_evidence"] - log_ev
    kl = float(w @ (lp - F.log_pdf(q, t)))
    assert abs(err) <= max_nats, (err, kl)
    assert kl <= max_kl, (err, kl)


# Targets (issue 12): 0.02 nats and KL <= 0.02 at Gibbs σ <= 0.3 for any separation, 0.05 nats
# up to σ 1. KL above σ 0.3 has no target: measured 0.02 (σ 0.6) and 0.065 (σ 1, 170-179.9°),
# the single Gaussian per mode in its chart; the bound here only guards against regressions.
def _limits(s):
    return (0.02, 0.02) if s <= 0.3 else (0.05, 0.03 if s <= 0.6 else 0.08)


@pytest.mark.parametrize("s, sep", [(0.3, 179.9), (1.0, 120.0), (0.1, 170.0)])
def test_wide_pairs_far_apart(s, sep):
    _check(_yaw_pg(0, s), _yaw_pg(sep, s), s, 120_000, 71, *_limits(s))


@pytest.mark.slow
@pytest.mark.parametrize("s", [0.1, 0.3, 0.6, 1.0])
@pytest.mark.parametrize("sep", [40.0, 120.0, 170.0, 179.9])
def test_wide_pairs_grid(s, sep):
    _check(_yaw_pg(0, s), _yaw_pg(sep, s), s, 400_000, 72, *_limits(s))


def test_one_distribution_with_antipodal_tangents():
    """One distribution written with tangents exactly 180° apart fuses to its square."""
    pA, pB, mode = np.array([1.0, 0, 0, 0]), np.array([0.0, 0, 0, 1]), yaw(90)
    cov = np.diag([0.05**2] * 3 + [T_SD**2] * 3)
    a = (pA, np.r_[to_chart(pA, mode), 0, 0, 1.0], cov)
    b = (pB, np.r_[to_chart(pB, mode), 0, 0, 1.0], cov)
    _check(a, b, 0.05, 80_000, 73, 0.02, 0.02)


def test_quadrature_against_the_gaussian_product_in_one_chart():
    """Both sides in one chart (same tangent): the product is exactly Gaussian, its mass
    ``N(μA; μB, ΣA + ΣB) Z(m, S)`` with ``Z`` by scipy quadrature; wide, correlated sides."""
    rng = np.random.default_rng(74)
    p = yaw(30)
    for s in (0.3, 1.0):
        covs = []
        for _ in range(2):
            G = rng.normal(size=(6, 6)) * 0.2
            c = np.diag([s * s] * 3 + [0.02**2] * 3)
            c = c + np.sqrt(np.outer(np.diag(c), np.diag(c))) * (G @ G.T) / 6
            covs.append(c)
        mA, mB = np.r_[0.2 * s, 0, -0.1, 0, 0, 1], np.r_[-0.3 * s, 0.1, 0, 0.01, 0, 1]
        SA, SB = covs
        S = np.linalg.inv(np.linalg.inv(SA) + np.linalg.inv(SB))
        m = S @ (np.linalg.solve(SA, mA) + np.linalg.solve(SB, mB))
        expect = multivariate_normal(mB, SA + SB).logpdf(mA) + np.log(ref_z(m[:3], S[:3, :3]))
        sides = tuple(x[None] for x in (p, mA, SA, p, mB, SB))
        got = wide_fusion.part_masses(sides, np.zeros(1, int), p[None], m[None], S[None],
                                      np.zeros(1))  # fmt: skip
        assert abs(got[0] - expect) <= 1e-4


@pytest.mark.slow
def test_mixture_pairs_share_their_modes():
    """A 2-component mixture (wide, 180° and 120° from B) times B: both pairs have a second
    mode, each attributed to its own pair; the evidence is the sum over pairs of each pair's
    importance-sampling evidence."""
    rng = np.random.default_rng(75)
    s = 0.6
    comps = [_yaw_pg(0, s), _yaw_pg(60, s)]
    b = _yaw_pg(179.9, s)
    weights = np.array([0.3, 0.7])
    A = mp.MPG.from_weights(np.stack([c[0] for c in comps]), np.stack([c[1] for c in comps]),
                            np.stack([c[2] for c in comps]), weights)  # fmt: skip
    F = mp.fuse(A, mp.PG(*b), reduce=False)
    evs = [_reference(c, b, 200_000, rng, min(1.0, 1.5 * s / np.sqrt(2)))[0] for c in comps]
    expect = float(np.logaddexp.reduce(np.log(weights) + np.array(evs)))
    assert len(F) >= 3  # the second modes are there
    assert abs(F.meta["log_evidence"] - expect) <= 0.05


def test_narrow_pairs_are_left_as_they_are():
    """The pipeline's fusions (rotation sd below Gibbs 0.15): the parts come back untouched."""
    p, m, c = _yaw_pg(0, 0.1)
    sides = tuple(x[None] for x in (p, m, c, p, m, c))
    parts = [(p[None], m[None], c[None], np.zeros(1))]
    assert wide_fusion.refine_wide(parts, sides, np.zeros(1)) is parts


# The table of docs/reasoning.md section 7: .venv/bin/python tests/test_fusion_wide.py
if __name__ == "__main__":
    n = 400_000
    print(f"Gibbs sigma, separation: nats, KL with the Laplace mass -> with the quadrature "
          f"(reference as in the tests, {n} draws, seed 72)")  # fmt: skip
    for s in (0.1, 0.3, 0.6, 1.0):
        for sep in (40.0, 120.0, 170.0, 179.9):
            a, b = _yaw_pg(0, s), _yaw_pg(sep, s)
            rng = np.random.default_rng(72)
            log_ev, q, t, lp, w = _reference(a, b, n, rng, min(1.0, 1.5 * s / np.sqrt(2)))
            row, gate = [], wide_fusion.WIDE_VARIANCE
            for g in (np.inf, gate):
                wide_fusion.WIDE_VARIANCE = g
                F = mp.fuse(mp.PG(*a), mp.PG(*b), reduce=False)
                row += [F.meta["log_evidence"] - log_ev, float(w @ (lp - F.log_pdf(q, t)))]
            wide_fusion.WIDE_VARIANCE = gate
            print(f"{s:4} {sep:6.1f}: {row[0]:+.4f} {row[1]:.4f} -> {row[2]:+.4f} {row[3]:.4f}"
                  f"  (ESS {1 / np.sum(w**2):.0f})")  # fmt: skip
