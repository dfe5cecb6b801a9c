"""Reduction: weight conservation, pruned weight onto the uniform component, merging, cap."""

import numpy as np
from engine_reference import pg_cov

import mpgpose as mp
from mpgpose.geometry import quat_from_axis_angle


def _mixture(weights, uniform=0.0, spacing_deg=30.0):
    K = len(weights)
    tangent = quat_from_axis_angle(np.array([0, 0, 1.0]), np.deg2rad(spacing_deg * np.arange(K)))
    return mp.MPG.from_weights(
        tangent, np.tile(np.r_[0, 0, 0, 0, 0, 1.0], (K, 1)), np.array([pg_cov(3, 0.01)] * K),
        weights, uniform_weight=uniform, box=([-1, -1, 0], [1, 1, 2]),
    )  # fmt: skip


def test_pruned_weight_lands_on_uniform_exactly():
    w = np.array([0.5, 0.3, 0.15, 0.03, 0.012, 0.008])
    m = _mixture(w * 0.9, uniform=0.1)
    r = m.reduce(prune_mass=0.019, merge_distance=0.0)
    rep = r.meta["reduction"]
    assert rep["pruned"] == 2
    assert np.isclose(rep["pruned_weight"], 0.9 * 0.02, rtol=1e-12)
    assert np.isclose(r.uniform_weight, 0.1 + 0.9 * 0.02, rtol=1e-12)
    assert np.isclose(r.weights.sum() + r.uniform_weight, 1.0, atol=1e-14)


def test_merge_and_cap_conserve_weight():
    # pairs of near-coincident components (0.5 degrees apart) merge; cap prunes the rest
    tangent = quat_from_axis_angle(
        np.array([0, 0, 1.0]), np.deg2rad([0, 0.5, 60, 60.5, 120, 180, 240])
    )
    K = len(tangent)
    m = mp.MPG.from_weights(
        tangent, np.tile(np.r_[0, 0, 0, 0, 0, 1.0], (K, 1)), np.array([pg_cov(5, 0.01)] * K),
        np.full(K, 1.0 / K),
    )  # fmt: skip
    r = m.reduce(prune_mass=0.0, max_components=4)
    rep = r.meta["reduction"]
    assert rep["merged"] == 2 and rep["capped"] == 1 and len(r) == 4
    assert np.isclose(r.weights.sum() + r.uniform_weight, 1.0, atol=1e-14)
    # the single the cap cannot hold is 60° from every kept mode: its weight goes to the
    # uniform (issue 12: never into a far-away mode), exactly
    assert np.isclose(r.uniform_weight, 1.0 / K, rtol=1e-12)
    assert np.isclose(np.sort(r.weights)[0], 1.0 / K)  # two singles and two merged pairs


def _overlapping(K, rng):
    from mpgpose.geometry import from_chart

    t = from_chart(np.array([1.0, 0, 0, 0]), rng.normal(0, 0.04, (K, 3)))
    mean = np.zeros((K, 6))
    mean[:, 3:] = rng.normal(0, 0.01, (K, 3)) + [0, 0, 1.0]
    cov = np.array([np.diag([0.05**2] * 3 + [0.01**2] * 3)] * K)
    return mp.MPG.from_weights(t, mean, cov, rng.dirichlet(np.ones(K)))


def test_default_reduction_of_an_overlapping_64x64_fusion_is_close():
    """4096 overlapping pair products -> 64 (Runnalls-seeded cap, O(K·cap)): KL(unreduced ||
    reduced) by Monte Carlo over the unreduced mixture (0.16 nats before, per issue 12)."""
    rng = np.random.default_rng(71)
    F = mp.fuse(_overlapping(64, rng), _overlapping(64, rng), reduce=False)
    assert len(F) == 4096
    R = F.reduce()
    assert len(R) <= 64
    assert np.isclose(R.weights.sum() + R.uniform_weight, 1.0, atol=1e-12)
    q, t, _ = F.sample(20_000, rng)
    d = F.log_pdf(q, t) - R.log_pdf(q, t)
    assert d.std() / np.sqrt(len(d)) < 0.005
    assert d.mean() <= 0.02


def test_cap_sends_far_modes_to_the_uniform_not_into_a_far_mode():
    """100 separated modes, cap 10: what the budget cannot hold goes to the uniform; no kept
    component is a moment-matched blob spanning several modes."""
    rng = np.random.default_rng(72)
    tang = quat_from_axis_angle(rng.standard_normal((100, 3)), rng.uniform(0, np.pi, 100))
    cov = np.diag([0.03**2] * 3 + [0.005**2] * 3)
    m = mp.MPG.from_weights(
        tang, np.tile(np.r_[0, 0, 0, 0, 0, 1.0], (100, 1)), np.array([cov] * 100), np.ones(100)
    )
    r = m.reduce(max_components=10, prune_mass=0.0)
    assert len(r) <= 10
    assert r.uniform_weight >= 0.4
    assert np.isclose(r.weights.sum() + r.uniform_weight, 1.0, atol=1e-12)
    # every kept component is at most a little wider than one mode (sd ratio <= 3)
    assert np.max(np.linalg.eigvalsh(r.cov[:, :3, :3])) <= 9 * 0.03**2
