"""The shortcuts of the small-fusion path (issue 12): the bound that skips the second-mode search
holds against importance sampling, and skipping changes nothing the result can show."""

import numpy as np
import pytest
from engine_reference import gibbs_sigma, ref_pg_logpdf, ref_sample_pg, ref_z

import mpgpose as mp
from mpgpose.geometry import quat_from_axis_angle
from mpgpose.mpg import fusion


def _yaw(deg):
    return quat_from_axis_angle(np.array([0.0, 0, 1]), np.deg2rad(deg))


def _log_evidence_is(pA, mA, SA, pB, mB, SB, n, rng):
    """``log ∫ pg_A pg_B`` by importance sampling from ½ pg_A + ½ pg_B (scipy references)."""
    qa, ta = ref_sample_pg(pA, mA, SA, n // 2, rng)
    qb, tb = ref_sample_pg(pB, mB, SB, n - n // 2, rng)
    q, t = np.concatenate([qa, qb]), np.concatenate([ta, tb])
    la, lb = ref_pg_logpdf(q, t, pA, mA, SA), ref_pg_logpdf(q, t, pB, mB, SB)
    lw = la + lb - (np.logaddexp(la, lb) - np.log(2.0))
    return float(np.log(np.mean(np.exp(lw - lw.max()))) + lw.max())


@pytest.mark.parametrize(
    "sd_a, sd_b, sep, mean_ra, dt",
    [
        (0.3, 0.3, 120.0, 0.0, 0.01),  # wide, re-centred
        (0.5, 0.2, 150.0, 0.0, 0.05),
        (0.4, 0.4, 100.0, 0.3, 0.03),  # A's mean 33° from its tangent point
        (0.6, 0.3, 170.0, -0.5, 0.0),
        (0.2, 0.2, 40.0, 0.0, 0.06),  # close in rotation, 3 sd apart in translation
    ],
)
def test_mass_bound_holds_against_importance_sampling(sd_a, sd_b, sep, mean_ra, dt):
    """Both bounds (rotation alone; rotation and translation) against importance sampling."""
    rng = np.random.default_rng(int(sep))
    pA, pB = _yaw(0.0), _yaw(sep)
    # A's mean rotation is at yaw(2 atan(mean_ra)) written in the chart at pA; keep the mean
    # rotations sep apart by moving pA the other way
    pA = _yaw(-np.rad2deg(2 * np.arctan(mean_ra)))
    mA = np.r_[0, 0, mean_ra, 0, 0, 1.0]
    mB = np.r_[0, 0, 0, dt, 0, 1.0]
    SA = np.diag([sd_a**2] * 3 + [0.02**2] * 3)
    SB = np.diag([sd_b**2] * 3 + [0.02**2] * 3)
    log_ev = _log_evidence_is(pA, mA, SA, pB, mB, SB, 200_000, rng)
    sides = tuple(np.asarray(x)[None] for x in (pA, mA, SA, pB, mB, SB))
    theta = np.array([np.deg2rad(sep)])
    lz = np.log(ref_z(mA[:3], SA[:3, :3])) + np.log(ref_z(mB[:3], SB[:3, :3]))
    with np.errstate(all="ignore"):
        bound = fusion._mass_bound(sides, theta, np.array([-lz]), np.array([True]))
        ca, cb = (
            fusion._bound_constants(mA[None], SA[None]),
            fusion._bound_constants(mB[None], SB[None]),
        )
        lt = [np.linalg.eigvalsh(S[3:, 3:])[-1:] for S in (SA, SB)]
        bound_t = fusion._translation_bound(theta, np.array([dt]), np.array([-lz]), ca, cb, *lt)
    assert bound[0] >= log_ev  # weights 1: the bound is on log ∫ pg_A pg_B itself
    assert bound_t[0] >= log_ev


def test_mass_bound_is_tight_enough_to_skip_wrong_matches():
    """A 2° PG 150° from an 8° one: the whole product is below e^-100 (bound; -169 measured),
    so a fusion with a uniform part does not search the long way round (one product, not two)."""
    mean = np.r_[0, 0, 0, 0, 0, 1.0]
    a = mp.PG(_yaw(0.0), mean, np.diag([gibbs_sigma(2) ** 2] * 3 + [1e-4] * 3))
    b = mp.PG(_yaw(150.0), mean, np.diag([gibbs_sigma(8) ** 2] * 3 + [1e-4] * 3))
    sides = (a.tangent, a.mean, a.cov, b.tangent, b.mean, b.cov)
    with np.errstate(all="ignore"):
        bound = fusion._mass_bound(sides, np.array([np.deg2rad(150)]), -a.log_z - b.log_z,
                                   np.array([True]))  # fmt: skip
    assert bound[0] < -100
    box = ([-1.0, -1, 0], [1.0, 1, 2])
    am = mp.MPG.from_weights(a.tangent, a.mean, a.cov, [0.75], 0.25, box)
    bm = mp.MPG.from_weights(b.tangent, b.mean, b.cov, [0.75], 0.25, box)
    calls = []
    orig = fusion._fuse_pairs

    def counting(*args, **kwargs):
        calls.append(1)
        return orig(*args, **kwargs)

    fusion._fuse_pairs = counting
    try:
        F = mp.fuse(am, bm, reduce=False)
    finally:
        fusion._fuse_pairs = orig
    assert len(calls) == 1
    # the PG products carry the mass the box gives them; the pair product none
    assert np.isfinite(F.meta["log_evidence"])
