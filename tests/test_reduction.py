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
    assert r.uniform_weight == 0.0  # capping merges: nothing was thrown away
    assert np.isclose(np.sort(r.weights)[0], 1.0 / K)  # the three singles became two groups
