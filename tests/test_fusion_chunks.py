"""Fusion of large mixtures in chunks of pairs (issue 12: 3000 × 3000 in bounded memory).

Evidence and KL against importance sampling built on ``engine_reference`` (scipy densities,
rejection sampling), memory by tracemalloc.
"""

import tracemalloc

import numpy as np
import pytest
from engine_reference import ref_pg_logpdf, ref_sample_pg

import mpgpose as mp
from mpgpose.geometry import from_chart


def _overlapping(K, rng, rot_sd=0.05):
    """K components within ~2° and 1 cm of one pose: every pair of two such mixtures overlaps,
    so the product has K² components before merging."""
    t = from_chart(np.array([1.0, 0, 0, 0]), rng.normal(0, 0.04, (K, 3)))
    mean = np.zeros((K, 6))
    mean[:, 3:] = rng.normal(0, 0.01, (K, 3)) + [0, 0, 1.0]
    cov = np.array([np.diag([rot_sd**2] * 3 + [0.01**2] * 3)] * K)
    return mp.MPG.from_weights(t, mean, cov, rng.dirichlet(np.ones(K)))


def _ref_mixture_logpdf(m, q, t):
    """``log m(q, t)`` from the scipy reference density of each component."""
    comp = [ref_pg_logpdf(q, t, m.tangent[k], m.mean[k], m.cov[k]) for k in range(len(m))]
    return np.logaddexp.reduce(np.array(comp) + m.log_weight[:, None], axis=0)


def _ref_mixture_sample(m, n, rng):
    counts = rng.multinomial(n, np.exp(m.log_weight))
    draws = [ref_sample_pg(m.tangent[k], m.mean[k], m.cov[k], c, rng)
             for k, c in enumerate(counts) if c]  # fmt: skip
    return np.concatenate([d[0] for d in draws]), np.concatenate([d[1] for d in draws])


@pytest.mark.parametrize("chunk_pairs", [50, 200])
def test_chunked_fusion_matches_importance_sampling(chunk_pairs):
    """20 × 20 overlapping components (400 pairs) in chunks of 50 (products merged while they
    accumulate) and 200: evidence within 2 % and KL(exact ‖ fused) ≤ 0.02."""
    rng = np.random.default_rng(5)
    A, B = _overlapping(20, rng), _overlapping(20, rng)
    F = mp.fuse(A, B, chunk_pairs=chunk_pairs)
    q, t = _ref_mixture_sample(A, 30_000, rng)
    la, lb = _ref_mixture_logpdf(A, q, t), _ref_mixture_logpdf(B, q, t)
    mx = lb.max()
    evidence = np.mean(np.exp(lb - mx))  # ∫ pA pB = E_A[pB], times e^-mx
    assert abs(np.exp(F.meta["log_evidence"] - mx) / evidence - 1) <= 0.02
    w = np.exp(lb - mx)
    w /= w.sum()
    assert 1.0 / np.sum(w**2) > 3000  # effective sample size of the reference
    kl = float(w @ (la + lb - mx - np.log(evidence) - F.log_pdf(q, t)))
    assert kl <= 0.02


def _peak_mb(fn):
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def test_chunked_fusion_memory_is_bounded_by_the_chunk():
    """120 × 120 overlapping (14,400 pairs, all kept by the gate): in one batch the traced peak
    is ~6 kB per pair (about 85 MB); in chunks of 1000 pairs it stays below 16 MB, with the
    same evidence (the mass is kept by merging: the gate and the evidence do not depend on
    the chunks)."""
    rng = np.random.default_rng(6)
    A, B = _overlapping(120, rng), _overlapping(120, rng)
    for m in (A, B):
        m.log_z  # noqa: B018  (the inputs' normalizers are not part of the fusion's memory)
    F1, peak1 = _peak_mb(lambda: mp.fuse(A, B))
    F2, peak2 = _peak_mb(lambda: mp.fuse(A, B, chunk_pairs=1000))
    assert peak2 < 16.0
    assert peak1 > 4 * peak2
    assert abs(F1.meta["log_evidence"] - F2.meta["log_evidence"]) < 1e-9
    assert len(F2) <= 64
