"""Descriptor matching: the FLANN index against exhaustive search (the independent reference)."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from mpgpose.perception.matching import FlannIndex, match_sift, ratio_match, sift_index

ROOT = Path(__file__).resolve().parents[1]


def _clustered(rng, n_centres=400, per=10, dim=128, spread=0.05):
    """Unit descriptors in tight clusters (like one feature seen from several views)."""
    c = rng.normal(size=(n_centres, dim))
    x = np.repeat(c, per, axis=0) + spread * rng.normal(size=(n_centres * per, dim))
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def test_flann_neighbours_agree_with_brute_force_and_are_reproducible():
    rng = np.random.default_rng(11)
    train = _clustered(rng)
    centres = train[::10]
    query = centres + 0.03 * rng.normal(size=centres.shape).astype(np.float32)
    d = np.linalg.norm(query[:, None, :] - train[None], axis=2)  # brute force, float64
    exact = np.argsort(d, axis=1)[:, :2]
    idx, dist = FlannIndex(train, checks=128).knn(query, 2)
    assert np.mean(idx[:, 0] == exact[:, 0]) > 0.95
    assert np.allclose(dist[:, 0], np.take_along_axis(d, idx[:, :1], 1)[:, 0], atol=1e-4)
    assert np.all(np.diff(dist, axis=1) >= 0)
    # a second build, and an unpickled copy, give the same neighbours (seeded build)
    again = FlannIndex(train, checks=128).knn(query, 2)[0]
    copy = pickle.loads(pickle.dumps(FlannIndex(train, checks=128))).knn(query, 2)[0]
    assert np.array_equal(idx, again) and np.array_equal(idx, copy)


def test_ratio_match_with_an_index_matches_the_exhaustive_one_on_a_frame():
    import cv2

    from mpgpose.objects import load_model

    model = load_model(ROOT / "models/taught/obj_000001")
    img = cv2.imread(str(ROOT / "data_samples/saltbox_rgbd/rgb/000000.png"), cv2.IMREAD_GRAYSCALE)
    if img is None:
        img = cv2.imread(
            str(ROOT / "data_samples/saltbox_rgbd/rgb/000000.jpg"), cv2.IMREAD_GRAYSCALE
        )
    _, desc = cv2.SIFT_create().detectAndCompute(img, None)
    f = model.features
    kw = {"taught_positions": f.positions, "taught_groups": f.sym_group}
    exact = match_sift(desc, f.descriptors, **kw)
    approx = match_sift(desc, sift_index(f.descriptors), **kw)
    assert len(exact) >= 20
    pairs = [set(zip(m.query, m.train, strict=True)) for m in (exact, approx)]
    same = pairs[0] & pairs[1]
    assert len(same) >= 0.9 * len(exact)
    assert len(approx) <= 1.1 * len(exact)
    assert len(ratio_match(desc[:0], f.descriptors)) == 0  # no query, no match
