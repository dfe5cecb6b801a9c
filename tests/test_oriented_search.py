"""Pieces of the oriented-point pose search (mpgpose.perception.oriented_search) against brute
force: farthest-point order, the pairs' partners, FPFH neighbour masks, association."""

from __future__ import annotations

import numpy as np

from mpgpose.perception.geometric import OrientedPoints
from mpgpose.perception.oriented_search import (
    associate,
    choose_pairs,
    farthest_point_order,
    fpfh_allowed,
)


def test_farthest_point_order_is_the_greedy_max_min_choice():
    """Brute force: the first point is the one nearest the centroid, each next one maximizes
    its smallest distance to those chosen before."""
    rng = np.random.default_rng(11)
    pts = rng.normal(size=(40, 3))
    order = farthest_point_order(pts, 10)
    assert len(set(order.tolist())) == 10
    assert order[0] == np.argmin([np.linalg.norm(p - pts.mean(0)) for p in pts])
    for k in range(1, 10):
        min_dist = [min(np.linalg.norm(pts[i] - pts[j]) for j in order[:k]) for i in range(40)]
        assert order[k] == int(np.argmax(min_dist))
    assert len(farthest_point_order(pts, 100)) == 40 and len(farthest_point_order(pts, 0)) == 0


def test_choose_pairs_partners_are_the_farthest_unused_points():
    rng = np.random.default_rng(12)
    pts = rng.normal(size=(30, 3))
    first, second, rings = choose_pairs(pts, 12, 4)
    assert len(first) == len(second) == 4
    used = set(first.tolist())
    for a, b in zip(first, second, strict=True):
        free = [i for i in range(len(pts)) if i not in used]
        assert b == max(free, key=lambda i: np.linalg.norm(pts[i] - pts[a]))
        used.add(int(b))
    order = farthest_point_order(pts, 12)
    assert rings.tolist() == [k for k in order if k not in used]
    # no more pairs than half the chosen points
    f2, s2, _ = choose_pairs(pts, 3, 4)
    assert len(f2) == len(s2) == 1


def test_fpfh_allowed_marks_the_k_nearest_descriptors():
    rng = np.random.default_rng(13)
    scene_f, model_f = rng.random((6, 33)), rng.random((25, 33))
    allowed = fpfh_allowed(scene_f, model_f, 4)
    for r in range(6):
        d = [np.linalg.norm(scene_f[r] - m) for m in model_f]
        assert set(np.nonzero(allowed[r])[0].tolist()) == set(np.argsort(d)[:4].tolist())


def test_associate_matches_nearest_model_points_within_tolerances():
    """Brute force over all pairs: nearest model point under the pose, within the distance
    tolerance, normals within the angle."""
    rng = np.random.default_rng(14)
    dense = OrientedPoints(rng.uniform(-0.05, 0.05, (60, 3)),
                           rng.normal(size=(60, 3)))  # fmt: skip
    dense.normals /= np.linalg.norm(dense.normals, axis=1, keepdims=True)
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    t = np.array([0.01, -0.02, 0.6])
    idx = rng.choice(60, 20, replace=False)
    noise = 0.004 * rng.normal(size=(20, 3))
    scene = OrientedPoints(dense.points[idx] @ R.T + t + noise, dense.normals[idx] @ R.T)
    si, mi, dist = associate(R, t, scene, dense, 0.006, 45.0)
    ref = []
    for i, p in enumerate(scene.points):
        p_obj = R.T @ (p - t)
        d = [np.linalg.norm(p_obj - q) for q in dense.points]
        j = int(np.argmin(d))
        if d[j] < 0.006 and (R.T @ scene.normals[i]) @ dense.normals[j] > np.cos(np.deg2rad(45)):
            ref.append((i, j, d[j]))
    assert [(int(a), int(b)) for a, b in zip(si, mi, strict=True)] == [(i, j) for i, j, _ in ref]
    np.testing.assert_allclose(dist, [d for _, _, d in ref], rtol=1e-12)
    assert 0 < len(ref) < 20  # both outcomes occur (the test's power)
