"""The engine at its edges (issue 12), each case against an independent reference.

References come from ``engine_reference`` (scipy rotations, multivariate normals, quadrature,
rejection sampling): never from the code under test.
"""

import numpy as np
import pytest
from composition_reference import lever_kl
from engine_reference import pg_cov, ref_pg_logpdf, ref_sample_pg

import mpgpose as mp
from mpgpose.geometry import quat_from_axis_angle

Z_AXIS = np.array([0.0, 0.0, 1.0])
BOX = ([-0.5, -0.5, 0.5], [0.5, 0.5, 1.5])


def yaw(deg):
    return quat_from_axis_angle(Z_AXIS, np.deg2rad(deg))


# ----------------------------------------------------------------------------- 1. uniform x PG
def _box_mass(mean, cov, box, rng, n=4_000_000):
    """``P(t in box)`` under the PG by rejection sampling (Gaussian draws kept with probability
    ``(1+|x|²)⁻²``); relative standard error below 0.5 % for ``P >= 0.02``."""
    y = rng.multivariate_normal(mean, cov, size=n)
    keep = rng.random(n) < (1.0 + np.sum(y[:, :3] ** 2, axis=1)) ** -2
    inside = box.contains(y[keep, 3:])
    assert inside.sum() > 20_000
    return inside.mean()


@pytest.mark.parametrize(
    "name, t_mean",
    [
        ("inside", (0.0, 0.0, 1.0)),
        ("face", (0.5, 0.0, 1.0)),  # centred on the face x = 0.5
        ("outside", (0.54, 0.0, 1.0)),  # 2 sd outside the face
        ("edge", (0.5, -0.5, 1.0)),  # two faces cut
    ],
)
def test_uniform_times_pg_is_the_truncated_product(name, t_mean):
    """Evidence within 5 % of importance sampling, >= 99 % of fused samples inside the box and
    KL(exact || fused) small; rotation and translation correlated so the Haar factor matters."""
    rng = np.random.default_rng(31)
    p, mean, cov = yaw(30), np.r_[0, 0, 0, t_mean], pg_cov(10, 0.02, corr=0.5)
    U = mp.MPG.uniform(BOX)
    F = mp.fuse(mp.PG(p, mean, cov), U, reduce=False)
    q, t = ref_sample_pg(p, mean, cov, 200_000, rng)
    inside = U.box.contains(t)
    P = _box_mass(mean, cov, U.box, rng)
    log_ev = np.log(P) - np.log(np.pi**2 * U.box.volume)  # ∫ pg u = P(t in box) / (π² V)
    assert abs(np.exp(F.meta["log_evidence"] - log_ev) - 1) <= 0.05
    _, ts, _ = F.sample(20_000, rng)
    assert U.box.contains(ts).mean() >= 0.99
    # exact posterior = pg restricted to the box / P; its samples are the reference's inside ones
    lp = ref_pg_logpdf(q[inside], t[inside], p, mean, cov) - np.log(P)
    kl = float(np.mean(lp - F.log_pdf(q[inside], t[inside])))
    assert kl <= 0.03


@pytest.mark.parametrize("reduce", [True, False])
def test_uniform_times_far_pg_has_negligible_evidence(reduce):
    """A PG 5 m outside the box: the product is a thin layer at the face, mass ~ e^-31268
    (the Gaussian tail, log_ndtr); before, it scored log 1/(π² V) = -2.29 as if inside."""
    rng = np.random.default_rng(32)
    p, mean, cov = yaw(30), np.r_[0, 0, 0, 5.5, 0, 1.0], pg_cov(10, 0.02, corr=0.5)
    U = mp.MPG.uniform(BOX)
    F = mp.fuse(mp.PG(p, mean, cov), U, reduce=reduce)
    # the translation marginal along x is N(5.5, 0.02²) (correlation only with rotation x)
    from scipy.special import log_ndtr

    expected = log_ndtr((0.5 - 5.5) / 0.02) - np.log(np.pi**2 * U.box.volume)
    assert abs(F.meta["log_evidence"] - expected) <= 1e-3 * abs(expected)
    _, ts, _ = F.sample(20_000, rng)
    assert U.box.contains(ts).mean() >= 0.99


def test_uniform_mixture_times_mixture_weights_follow_the_box():
    """A two-mode mixture with a uniform, fused with a mixture whose uniform box holds one mode
    only: the mode outside that box gets (almost) nothing from the uniform product."""
    B = mp.MPG.from_weights(
        np.stack([yaw(0), yaw(90)]),
        np.array([[0, 0, 0, 0, 0, 1.0], [0, 0, 0, 3.0, 0, 1.0]]),
        np.array([pg_cov(5, 0.01)] * 2),
        [0.5, 0.5],
    )
    U = mp.MPG.uniform(BOX)
    F = mp.fuse(U, B, reduce=False)
    far = F.mean[:, 3] > 1.0  # recentred pieces keep their translation mean
    assert F.weights[far].sum() < 1e-12
    assert np.isclose(F.meta["log_evidence"], np.log(0.5) - np.log(np.pi**2 * U.box.volume))


# ------------------------------------------------------------- 2. fusion at any tangent distance
def _fusion_reference(pA, mA, SA, pB, mB, SB, n, rng):
    """Log evidence ``log ∫ pA pB`` and samples + log density of the normalized product, by
    importance sampling with the defensive proposal ½ pA + ½ pB (scipy references only)."""
    qa, ta = ref_sample_pg(pA, mA, SA, n // 2, rng)
    qb, tb = ref_sample_pg(pB, mB, SB, n - n // 2, rng)
    q, t = np.concatenate([qa, qb]), np.concatenate([ta, tb])
    la, lb = ref_pg_logpdf(q, t, pA, mA, SA), ref_pg_logpdf(q, t, pB, mB, SB)
    log_prop = np.logaddexp(la, lb) - np.log(2.0)
    lw = la + lb - log_prop
    mx = lw.max()
    w = np.exp(lw - mx)
    log_ev = np.log(w.mean()) + mx
    w /= w.sum()
    return log_ev, q, t, la + lb - log_ev, w


def _yaw_pg(deg, rot_sd_gibbs, t=(0.0, 0.0, 1.0)):
    cov = np.diag([rot_sd_gibbs**2] * 3 + [0.01**2] * 3)
    return yaw(deg), np.r_[0, 0, 0, t], cov


@pytest.mark.parametrize(
    "case, max_nats, max_kl",
    [
        ("same_180", 0.02, 0.02),  # one distribution written with tangents 180° apart
        ("same_179.9", 0.02, 0.02),
        ("s0.3_40", 0.02, 0.02),
        ("s0.3_120", 0.02, 0.02),  # Laplace alone 0.033 nats; with the wide-pair quadrature -0.003
        # target 0.05 nats (Laplace alone 0.17); KL 0.06 remains: one Gaussian per mode
        ("s1.0_179.9", 0.05, 0.1),
    ],
)
def test_fusion_at_any_tangent_distance(case, max_nats, max_kl):
    from mpgpose.geometry import to_chart

    rng = np.random.default_rng(41)
    if case == "same_180":  # exactly antipodal tangents (w = 0): "do not overlap" before
        pA, pB, mode = np.array([1.0, 0, 0, 0]), np.array([0.0, 0, 0, 1]), yaw(90)
    elif case.startswith("same"):
        sep = float(case.split("_")[1])
        pA, pB, mode = yaw(-sep / 2), yaw(sep / 2), yaw(0)
    if case.startswith("same"):
        cov = np.diag([0.05**2] * 3 + [0.01**2] * 3)
        mA = np.r_[to_chart(pA, mode), 0, 0, 1.0]
        mB = np.r_[to_chart(pB, mode), 0, 0, 1.0]
        SA = SB = cov
    else:
        s, sep = (float(v) for v in case[1:].split("_"))
        pA, mA, SA = _yaw_pg(0, s)
        pB, mB, SB = _yaw_pg(sep, s)
    F = mp.fuse(mp.PG(pA, mA, SA), mp.PG(pB, mB, SB), reduce=False)
    log_ev, q, t, lp, w = _fusion_reference(pA, mA, SA, pB, mB, SB, 300_000, rng)
    assert 1.0 / np.sum(w**2) > 2000  # effective sample size of the reference
    assert abs(F.meta["log_evidence"] - log_ev) <= max_nats
    kl = float(w @ (lp - F.log_pdf(q, t)))
    assert kl <= max_kl


# ------------------------------------------------------------------ 7. inputs of the Python API
def _raises_input_error(fn, field_part):
    with pytest.raises(mp.errors.InputError) as info:
        fn()
    assert field_part in str(info.value)


def test_normalizer_rejects_bad_covariances():
    _raises_input_error(lambda: mp.normalizer(np.zeros(3), np.diag([1.0, 1.0, -1.0])), "positive")
    _raises_input_error(lambda: mp.normalizer(np.zeros(3), np.full((3, 3), np.nan)), "NaN")
    _raises_input_error(lambda: mp.normalizer(np.zeros(3), np.ones((2, 2))), "cov_rr")
    bad = np.eye(3)
    bad[0, 1] = 0.5
    _raises_input_error(lambda: mp.normalizer(np.zeros(3), bad), "symmetric")


def test_mixture_inputs_raise_the_library_errors():
    cov = pg_cov(5, 0.01)
    _raises_input_error(lambda: mp.PG(yaw(0), np.zeros(5), cov), "components.mean")
    _raises_input_error(lambda: mp.MPG.uniform(([-1, -1, -np.inf], [1, 1, 1])), "box_min")
    _raises_input_error(lambda: mp.MPG.uniform(([-1, -1, 0], [1, 1, np.inf])), "box_max")
    A = mp.PG(yaw(0), np.r_[0, 0, 0, 0, 0, 1.0], cov)
    rng = np.random.default_rng(0)
    _raises_input_error(lambda: A.sample(2.5, rng), "n")
    _raises_input_error(lambda: A.sample(-1, rng), "n")
    _raises_input_error(lambda: A.log_pdf([[np.nan, 0, 0, 1]], [[0, 0, 1]]), "q[0]")
    _raises_input_error(lambda: A.log_pdf([[1, 0, 0, 0]], [[0, np.nan, 1]]), "t[0]")
    _raises_input_error(lambda: A.log_pdf([[1, 0, 0, 0]] * 2, [[0, 0, 1]]), "t")
    shear = np.eye(4)
    shear[0, 1] = 0.3
    _raises_input_error(lambda: mp.compose(A, shear), "rigid")
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])
    _raises_input_error(lambda: mp.compose(mirror, A), "rigid")
    _raises_input_error(lambda: mp.compose(A, ([1, 0, 0, np.nan], [0, 0, 0])), "pose")


def test_hand_typed_quaternions_are_normalized():
    """A quaternion typed to 4 decimals (norm off by ~1e-5) is a rotation, not an error."""
    q = np.array([0.7071, 0.0, 0.0, 0.7071])  # norm 0.99999
    A = mp.PG(q, np.r_[0, 0, 0, 0, 0, 1.0], pg_cov(5, 0.01))
    assert abs(np.linalg.norm(A.tangent[0]) - 1.0) < 1e-15
    assert np.allclose(A.tangent[0], q / np.linalg.norm(q))
    with pytest.raises(mp.errors.InputError):
        mp.PG([1.1, 0, 0, 0], np.zeros(6), pg_cov(5, 0.01))  # not near a unit quaternion


# -------------------------------------------------------------- 5. inverse with a uniform part
def test_inverse_twice_gives_back_a_half_uniform_mixture():
    """KL(m || inverse(inverse(m))) at 50 % uniform weight, by Monte Carlo over m with the
    reference densities (scipy) for m; the box is the same after 4 inversions."""
    rng = np.random.default_rng(51)
    comps = [(yaw(20), np.r_[0, 0, 0, 0.1, 0.0, 0.5]), (yaw(-60), np.r_[0, 0, 0, -0.2, 0.1, 0.4])]
    cov = pg_cov(3, 0.01)
    box = ([-1.0, -1.0, 0.2], [1.0, 1.0, 2.0])
    m = mp.MPG.from_weights(
        np.stack([c[0] for c in comps]), np.stack([c[1] for c in comps]),
        np.array([cov, cov]), [0.25, 0.25], uniform_weight=0.5, box=box,
    )  # fmt: skip
    m2 = m.inverse().inverse()
    q, t, _ = m.sample(20_000, rng)
    V = np.prod(np.subtract(box[1], box[0]))
    terms = [np.log(0.25) + ref_pg_logpdf(q, t, p, mu, cov) for p, mu in comps]
    inside = np.all((t >= box[0]) & (t <= box[1]), axis=1)
    terms.append(np.where(inside, np.log(0.5) - np.log(np.pi**2 * V), -np.inf))
    log_m = np.logaddexp.reduce(np.stack(terms), axis=0)
    kl = float(np.mean(log_m - m2.log_pdf(q, t)))
    assert kl <= 0.02
    boxes = [m.box]
    for _ in range(4):
        boxes.append(m.inverse().box if len(boxes) % 2 else m2.box)
    vols = [b.volume for b in boxes]
    assert np.allclose(vols, vols[0], rtol=1e-12)
    assert np.allclose(m2.box.lo, box[0]) and np.allclose(m2.box.hi, box[1])


# -------------------------------------------------------------- 3. composition with a lever arm
@pytest.mark.parametrize(
    "rot_deg, lever_m, max_kl",
    [
        (4, 0.5, 0.02),
        (5, 0.5, 0.02),
        # the edge (10 deg, up to 1 m): 60-85 s each on 2 cores, so in the slow run
        pytest.param(10, 0.5, 0.02, marks=pytest.mark.slow),
        # measured 0.005-0.007 (grid to 3 sd, 25 pieces per axis)
        pytest.param(10, 1.0, 0.02, marks=pytest.mark.slow),
    ],
)
def test_composition_with_a_lever_arm(rot_deg, lever_m, max_kl):
    kl, se, C = lever_kl(rot_deg, lever_m, 20_000, 61)
    assert se < 0.005 and kl <= max_kl
    assert abs(np.exp(C.log_weight).sum() - 1.0) <= 1e-12


def test_inverse_with_a_lever_arm():
    from engine_reference import rot, wxyz

    from mpgpose.geometry import inverse_qt

    rng = np.random.default_rng(62)
    pX, mX, SX = wxyz(rot(rng.standard_normal(4))), np.r_[0, 0, 0, 0.6, 0.0, 0.8], pg_cov(5, 0.01)
    inv = mp.PG(pX, mX, SX).inverse()
    qx, tx = ref_sample_pg(pX, mX, SX, 20_000, rng)
    qi, ti = inverse_qt(qx, tx)
    d = ref_pg_logpdf(qx, tx, pX, mX, SX) - inv.log_pdf(qi, ti)
    assert d.std() / np.sqrt(len(d)) < 0.005 and d.mean() <= 0.02


@pytest.mark.parametrize("sigma", [0.1, 0.2, 0.5])  # 0.1 and 0.2 hit the per-axis piece cap
def test_split_pieces_keep_weight_and_moments(sigma):
    """The pieces of a split carry exactly the parent's weight and, as a mixture, its mean and
    covariance (moments computed here from the pieces, not taken from the splitter)."""
    from mpgpose.mpg.splitting import split_components

    rng = np.random.default_rng(63)
    A = rng.standard_normal((6, 6))
    cov = (A @ A.T / 6 + 0.1 * np.eye(6)) * 0.01
    mean = np.r_[0.01, -0.02, 0.03, 0.1, 0.2, 0.8]
    m, c, lw, parent = split_components(
        mean[None], cov[None], np.log([0.3]), np.full((1, 3), sigma)
    )
    assert len(m) > 1 and np.all(parent == 0)
    w = np.exp(lw)
    assert abs(w.sum() - 0.3) <= 1e-12
    # Moments of the Gaussian mixture (the Haar-weighted Z_j reweighting is a separate factor:
    # compare the plain Gaussian parts with weights α_j = w_j Z / Z_j).
    # (Z by the closed form, checked against quadrature in test_normalizer.py)
    alpha = w / mp.normalizer(m[:, :3], c[:, :3, :3])
    alpha /= alpha.sum()
    mu = alpha @ m
    dev = m - mu
    mix_cov = np.einsum("k,kij->ij", alpha, c) + np.einsum("k,ki,kj->ij", alpha, dev, dev)
    assert np.allclose(mu, mean, atol=1e-9)
    assert np.allclose(mix_cov, cov, rtol=1e-6, atol=1e-12)
