"""Engine benchmark: normalizer, fusion and composition against sampling baselines.

Run: ``.venv/bin/python benchmarks/engine.py`` (one run, prints a table; figures go in README).

(a) Z for 100k components: closed form vs Monte Carlo with 2000 samples per component (as the seed
    paper did); errors against the quadrature reference on a subset.
(b) Fusion of two 64-component mixtures (4096 pairs) vs importance-sampling fusion with 1e5
    particles (sample one input, weight by the other).
(c) Composition of two 64-component mixtures.
Timings are medians of repeated runs in this process; ratios compare runs in the same process.
"""

from __future__ import annotations

import platform
import time

import numpy as np

import mpgpose as mp
from mpgpose.geometry import canonical


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def random_mixture(K: int, rng: np.random.Generator, rot_sd=0.1, trans_sd=0.01) -> mp.MPG:
    tangent = canonical(rng.standard_normal((K, 4)))
    mean = np.zeros((K, 6))
    mean[:, 3:] = rng.normal(0, 0.05, (K, 3)) + [0, 0, 1.0]
    A = rng.standard_normal((K, 6, 6)) * 0.3
    scale = np.array([rot_sd] * 3 + [trans_sd] * 3)
    cov = (A @ np.swapaxes(A, 1, 2) + np.eye(6)) * np.outer(scale, scale)
    return mp.MPG.from_weights(tangent, mean, cov, rng.dirichlet(np.ones(K)))


def bench_normalizer(rng):
    K = 100_000
    sig = rng.uniform(0.05, 1.0, K)
    A = rng.standard_normal((K, 3, 3))
    cov = (A @ np.swapaxes(A, 1, 2) / 3 + 0.1 * np.eye(3)) * (sig**2)[:, None, None]
    mu = rng.standard_normal((K, 3)) * sig[:, None] * 0.5
    t_closed = median_time(lambda: mp.normalizer(mu, cov), 3)
    z = mp.normalizer(mu, cov)
    n_mc = 2000
    L = np.linalg.cholesky(cov)

    def mc():
        out = np.empty(K)
        for s in range(0, K, 2000):  # chunks bound memory; each chunk fully vectorized
            e = rng.standard_normal((min(2000, K - s), n_mc, 3))
            x = mu[s : s + 2000, None, :] + np.einsum("kij,knj->kni", L[s : s + 2000], e)
            out[s : s + 2000] = np.mean((1 + np.sum(x * x, axis=-1)) ** -2, axis=1)
        return out

    t0 = time.perf_counter()
    z_mc = mc()
    t_mc = time.perf_counter() - t0
    idx = rng.choice(K, 300, replace=False)
    ref = np.array([mp.normalizer_quadrature(mu[i], cov[i]) for i in idx])
    err_closed = np.sqrt(np.mean((z[idx] / ref - 1) ** 2))
    err_mc = np.sqrt(np.mean((z_mc[idx] / ref - 1) ** 2))
    return {
        "closed_s": t_closed,
        "mc_s": t_mc,
        "time_ratio": t_mc / t_closed,
        "rms_rel_err_closed": err_closed,
        "rms_rel_err_mc": err_mc,
        "error_ratio": err_mc / max(err_closed, 1e-300),
    }


def bench_fusion(rng):
    # Two independent looks at the same 64 hypotheses (e.g. a symmetric object's candidate
    # poses): B's components are A's, perturbed by about one standard deviation. Of the 4096
    # pairs, the 64 consistent ones carry the mass; the rest are gated after the first round.
    # Components of about 6 degrees and 1 cm, like single-feature hypotheses.
    A = random_mixture(64, rng, 0.05)
    B = mp.MPG.from_weights(
        canonical(A.tangent + rng.normal(0, 0.02, A.tangent.shape)),
        A.mean + np.c_[rng.normal(0, 0.05, (64, 3)), rng.normal(0, 0.005, (64, 3))],
        A.cov,
        rng.dirichlet(np.ones(64)),
    )
    for m in (A, B):
        m.log_z  # noqa: B018  (normalizers of the inputs are part of the inputs)
    t_fuse = median_time(lambda: mp.fuse(A, B, reduce=False), 20)
    t_fuse_reduce = median_time(lambda: mp.fuse(A, B), 10)

    def importance():
        q, t, _ = A.sample(100_000, rng)
        w = B.log_pdf(q, t)
        return np.exp(w - w.max())

    t_is = median_time(importance, 2)
    return {
        "fuse_4096_pairs_ms": 1e3 * t_fuse,
        "fuse_with_reduction_ms": 1e3 * t_fuse_reduce,
        "importance_1e5_ms": 1e3 * t_is,
        "speedup": t_is / t_fuse,
    }


def bench_composition(rng):
    # T_cam_feat (64 hypotheses about 1 m away) ∘ T_feat_obj (64 candidates, 5 cm lever arms).
    Y = random_mixture(64, rng, 0.02, 0.002)
    Y = mp.MPG.from_weights(Y.tangent, np.c_[Y.mean[:, :3], rng.normal(0, 0.05, (64, 3))],
                            Y.cov, Y.weights)  # fmt: skip
    out = {}
    for label, rot_sd in (("narrow_3deg", 0.025), ("wider_6deg", 0.05)):
        X = random_mixture(64, rng, rot_sd)
        for m in (X, Y):
            m.log_z  # noqa: B018
        t = median_time(lambda X=X: mp.compose(X, Y), 10)
        out[f"compose_64x64_{label}_ms"] = 1e3 * t
        out[f"components_out_{label}"] = len(mp.compose(X, Y))
    return out


def _pg_cov(rot_deg: float, trans_m: float, corr: float = 0.0) -> np.ndarray:
    s = np.tan(np.deg2rad(rot_deg) / 2)
    cov = np.diag([s * s] * 3 + [trans_m**2] * 3)
    cov[0, 3] = cov[3, 0] = corr * s * trans_m
    return cov


def _yaw(deg: float) -> np.ndarray:
    return mp.geometry.quat_from_axis_angle(np.array([0.0, 0, 1]), np.deg2rad(deg))


def bench_uniform_product(rng):
    """Issue 12 item 1: uniform x PG. Evidence over importance sampling (4e6 rejection draws of
    the PG, fraction in the box) and the fraction of fused samples inside the box; before the
    exact product both were ``1/(π² V)`` and ``P(t in box)``."""
    box = mp.Box(np.array([-0.5, -0.5, 0.5]), np.array([0.5, 0.5, 1.5]))
    U = mp.MPG.uniform(box)
    cov = _pg_cov(10, 0.02, corr=0.5)
    out = {}
    for name, tx in (("inside", 0.0), ("face", 0.5), ("outside_2sd", 0.54)):
        mean = np.r_[0, 0, 0, tx, 0, 1.0]
        F = mp.fuse(mp.PG(_yaw(30), mean, cov), U)
        y = rng.multivariate_normal(mean, cov, size=4_000_000)
        y = y[rng.random(len(y)) < (1 + np.sum(y[:, :3] ** 2, axis=1)) ** -2]
        P = box.contains(y[:, 3:]).mean()
        _, ts, _ = F.sample(20_000, rng)
        out[f"{name}_evidence_over_IS"] = float(
            np.exp(F.meta["log_evidence"]) * np.pi**2 * box.volume / P
        )
        out[f"{name}_evidence_over_IS_before"] = 1.0 / P
        out[f"{name}_samples_inside"] = float(box.contains(ts).mean())
        out[f"{name}_samples_inside_before"] = P
    F = mp.fuse(mp.PG(_yaw(30), np.r_[0, 0, 0, 5.5, 0, 1.0], cov), U)
    out["far_5m_log_evidence"] = F.meta["log_evidence"]
    out["far_5m_log_evidence_before"] = -float(np.log(np.pi**2 * box.volume))
    return out


def _product_reference(A, B, mids, n, rng):
    """Importance sampling of ``∫ pA pB`` with an equal mixture of A, B and ``mids`` (PGs at
    the midpoints of both arcs, 1.5 times the product's spread) as proposal: log evidence,
    samples, their exact normalized log density and self-normalized weights."""
    comps = [A, B, *mids]
    draws = [c.sample(n // len(comps), rng) for c in comps]
    q, t = np.concatenate([d[0] for d in draws]), np.concatenate([d[1] for d in draws])
    lc = np.stack([c.log_pdf(q, t) for c in comps])
    lw = lc[0] + lc[1] - (np.logaddexp.reduce(lc, axis=0) - np.log(len(comps)))
    w = np.exp(lw - lw.max())
    log_ev = float(np.log(np.mean(w)) + lw.max())
    return log_ev, q, t, lc[0] + lc[1] - log_ev, w / w.sum()


def _distance_case(s, sep):
    """PG pair of the fusion-distance table (``s=None``: one distribution, antipodal tangents)
    and the proposal's midpoint PGs."""
    if s is None:
        c = np.diag([0.05**2] * 3 + [0.01**2] * 3)
        A = mp.PG([1.0, 0, 0, 0], np.r_[0, 0, 1, 0, 0, 1.0], c)
        B = mp.PG([0.0, 0, 0, 1], np.r_[0, 0, -1, 0, 0, 1.0], c)
        return A, B, [mp.PG(_yaw(90), np.r_[0, 0, 0, 0, 0, 1.0], c / 2)]
    c = np.diag([s * s] * 3 + [0.01**2] * 3)
    A = mp.PG(_yaw(0), np.r_[0, 0, 0, 0, 0, 1.0], c)
    B = mp.PG(_yaw(sep), np.r_[0, 0, 0, 0, 0, 1.0], c)
    sp = min(1.0, 1.5 * s / np.sqrt(2))
    cm = np.diag([sp * sp] * 3 + [0.01**2 / 2] * 3)
    mids = [mp.PG(_yaw(sep / 2 + k), np.r_[0, 0, 0, 0, 0, 1.0], cm) for k in (0, 180)]
    return A, B, mids


def bench_fusion_distance(rng):
    """Issue 12 item 2: PG x PG with tangent points far apart. Log evidence minus importance
    sampling (2e5 draws, see _product_reference) and KL(exact || fused), before (the Laplace
    mass alone: wide_fusion's quadrature gated off) and after; printed as a table. Also the
    time of one fusion with and without the quadrature, narrow (pipeline-like, Gibbs σ 0.05)
    and wide (σ 1, 179.9°)."""
    from mpgpose.mpg import wide_fusion

    gate, out = wide_fusion.WIDE_VARIANCE, {}
    print("\n[fusion_distance table] case: nats before -> after | KL before -> after")
    cases = [("same_180", None, 180.0)] + [
        (f"s{s}_{sep}", s, sep) for s in (0.1, 0.3, 0.6, 1.0) for sep in (40.0, 120.0, 170.0, 179.9)
    ]
    for name, s, sep in cases:
        A, B, mids = _distance_case(s, sep)
        log_ev, q, t, lp, w = _product_reference(A, B, mids, 200_000, rng)
        row = {}
        for when, g in (("before", np.inf), ("after", gate)):
            wide_fusion.WIDE_VARIANCE = g
            F = mp.fuse(A, B, reduce=False)
            row[f"{name}_nats_{when}"] = F.meta["log_evidence"] - log_ev
            row[f"{name}_kl_{when}"] = float(w @ (lp - F.log_pdf(q, t)))
        wide_fusion.WIDE_VARIANCE = gate
        out.update(row)
        print(f"  {name:14s} {row[f'{name}_nats_before']:+.4f} -> {row[f'{name}_nats_after']:+.4f}"
              f" | {row[f'{name}_kl_before']:.4f} -> {row[f'{name}_kl_after']:.4f}"
              f"  (ESS {1 / np.sum(w**2):.0f})")  # fmt: skip
    for name, (s, sep) in (("narrow", (0.05, 30.0)), ("wide", (1.0, 179.9))):
        A, B, _ = _distance_case(s, sep)
        for when, g in (("before", np.inf), ("after", gate)):
            wide_fusion.WIDE_VARIANCE = g
            mp.fuse(A, B, reduce=False)
            out[f"{name}_fuse_ms_{when}"] = 1e3 * median_time(
                lambda A=A, B=B: mp.fuse(A, B, reduce=False), 31
            )
        wide_fusion.WIDE_VARIANCE = gate
    return out


def bench_lever_and_inverse(rng):
    """Issue 12 items 3 and 5. KL(exact || X ∘ (q_Y, t_Y)) for a PG X and an exact lever t_Y
    (the composed sample's exact density is X's at the sample it came from), the pieces made
    and the time; KL(m || inverse(inverse(m))) at 50 % uniform weight and the box volume over
    four inversions. Before: KL 0.104 at 5° / 0.5 m (not split), KL 2.22 and volumes
    7.2 -> 117.6 -> 610.9 -> 3174.5 -> 16495 (a covering cube per inversion)."""
    out = {}
    qY = canonical(np.array([0.3, -0.5, 0.2, 0.78]))
    for rot_deg, lever in ((5, 0.5), (10, 1.0)):
        X = mp.PG(_yaw(30), np.r_[0, 0, 0, 0.1, 0.2, 0.8], _pg_cov(rot_deg, 0.01))
        tY = lever * np.array([0.6, 0.0, 0.8])
        t0 = time.perf_counter()
        C = mp.compose(X, (qY, tY))
        out[f"compose_{rot_deg}deg_{lever}m_ms"] = 1e3 * (time.perf_counter() - t0)
        qx, tx, _ = X.sample(20_000, rng)
        qc, tc = mp.geometry.compose_qt(qx, tx, qY, tY)
        out[f"compose_{rot_deg}deg_{lever}m_kl"] = float(
            np.mean(X.log_pdf(qx, tx) - C.log_pdf(qc, tc))
        )
        out[f"compose_{rot_deg}deg_{lever}m_pieces"] = len(C)
    cov = _pg_cov(3, 0.01)
    m = mp.MPG.from_weights(
        np.stack([_yaw(20), _yaw(-60)]),
        np.array([[0, 0, 0, 0.1, 0, 0.5], [0, 0, 0, -0.2, 0.1, 0.4]]),
        np.array([cov, cov]), [0.25, 0.25], uniform_weight=0.5, box=([-1, -1, 0.2], [1, 1, 2.0]),
    )  # fmt: skip
    q, t, _ = m.sample(20_000, rng)
    out["inverse_twice_kl_50pct_uniform"] = float(
        np.mean(m.log_pdf(q, t) - m.inverse().inverse().log_pdf(q, t))
    )
    x, vols = m, []
    for _ in range(4):
        x = x.inverse()
        vols.append(x.box.volume)
    out["box_volume_after_4_inversions"] = vols[-1]
    return out


def _overlapping(K: int, rng) -> mp.MPG:
    """K components within ~2° and 1 cm of one pose (every pair of two such mixtures overlaps)."""
    t = mp.geometry.from_chart(np.array([1.0, 0, 0, 0]), rng.normal(0, 0.04, (K, 3)))
    mean = np.zeros((K, 6))
    mean[:, 3:] = rng.normal(0, 0.01, (K, 3)) + [0, 0, 1.0]
    cov = np.array([np.diag([0.05**2] * 3 + [0.01**2] * 3)] * K)
    return mp.MPG.from_weights(t, mean, cov, rng.dirichlet(np.ones(K)))


def _peak_mb(fn) -> float:
    import tracemalloc

    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def bench_scaling(rng):
    """Issue 12 scale: fuse K x K overlapping mixtures with default settings (reduction on),
    time and peak traced memory, ratio to one batched 6x6 solve of K² systems (same process),
    and the split: the pairwise fusion alone (``reduce=False``) and the reduction of its
    product alone, each as a ratio to the same solve. ``K64_reduction_kl``: KL(unreduced ||
    reduced) by Monte Carlo over the unreduced 64 x 64 product (20,000 draws).
    Before (measured once, tracemalloc): reducing the 64 x 64 product took 16.7 s with a 6.5 GB
    traced peak (the all-pairs merge table). The solve and the three timed calls alternate and
    each keeps its least time over the repeats: on the shared machine the load moves the
    batched solve by up to 10x between calls (1.3-17 ms for 4096 systems in one session), so
    medians of separate loops gave the same (unchanged) code 32x, 86x and 104x at K = 64."""
    out = {}
    for K in (1, 4, 16, 64, 128, 256):
        A, B = _overlapping(K, rng), _overlapping(K, rng)
        for m in (A, B):
            m.log_z  # noqa: B018
        S = np.array([np.eye(6) * 2 + 0.1] * (K * K))
        b = np.ones((K * K, 6, 1))
        F = mp.fuse(A, B, reduce=False)
        calls = (
            lambda S=S, b=b: np.linalg.solve(S, b),
            lambda A=A, B=B: mp.fuse(A, B),
            lambda A=A, B=B: mp.fuse(A, B, reduce=False),
            lambda F=F: mp.reduce(F),
        )
        least = [np.inf] * len(calls)
        for _ in range(5 if K <= 64 else 2):
            for i, fn in enumerate(calls):
                t0 = time.perf_counter()
                fn()
                least[i] = min(least[i], time.perf_counter() - t0)
        t_solve, t_fuse, t_pairs, t_reduce = least
        out[f"K{K}_fuse_ms"] = 1e3 * t_fuse
        out[f"K{K}_ratio_to_solve"] = t_fuse / t_solve
        out[f"K{K}_pairs_only_ratio"] = t_pairs / t_solve
        out[f"K{K}_reduce_only_ratio"] = t_reduce / t_solve
        out[f"K{K}_peak_MB"] = _peak_mb(lambda A=A, B=B: mp.fuse(A, B))
        out[f"K{K}_reduce_peak_MB"] = _peak_mb(lambda F=F: mp.reduce(F))
        if K == 64:
            q, t, _ = F.sample(20_000, rng)
            out["K64_reduction_kl"] = float(np.mean(F.log_pdf(q, t) - mp.reduce(F).log_pdf(q, t)))
    K = 10_000
    t = mp.geometry.from_chart(np.array([1.0, 0, 0, 0]), rng.normal(0, 0.3, (K, 3)))
    mean = np.zeros((K, 6))
    mean[:, 3:] = rng.normal(0, 0.05, (K, 3)) + [0, 0, 1]
    big = mp.MPG.from_weights(
        t, mean, np.array([np.diag([0.05**2] * 3 + [0.01**2] * 3)] * K), rng.dirichlet(np.ones(K))
    )
    big.chol  # noqa: B018
    out["reduce_10000_to_64_s"] = median_time(lambda: mp.reduce(big), 3)
    out["reduce_10000_peak_MB"] = _peak_mb(lambda: mp.reduce(big))
    # a continuum 64 seeds cannot cover (each holds what lies within 4 sd): the rest goes to
    # the uniform, not into a far-away seed
    out["reduce_10000_uniform_weight"] = mp.reduce(big).uniform_weight
    return out


def _min_time(fn, repeat: int) -> float:
    """Least wall time of ``repeat`` runs (after one warm-up): small calls, where the median
    mostly measures the other processes on a loaded machine."""
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.min(times))


def bench_small_fusion(rng):
    """Issue 12: the pipeline's fusions (every one 1×1 or 2×1 pairs), default settings
    (reduction on), against one LAPACK 6×6 solve in the same process (the floor a fusion of
    one pair cannot beat). PG×PG: two single-feature hypotheses 3° and 4 mm apart (2° and 5 mm
    sd). 1×1 / 2×1 with uniforms: feature mixtures as the pipeline builds them (25 % wrong-match
    uniform on a 2 m box; the 2-component side holds the hypothesis and its 180° flip).
    Before (issue 12, one process, load 1.2): PG×PG 2.4 ms. 2026-12-21, 330fc11 against the
    rank-3 Laplace step (old and new alternated in one driver run, load ~10): PG×PG
    0.82-0.94 → 0.52-0.57 ms (89-102 → 57-64 solves), 1×1 / 2×1 with uniforms 1.16-1.21 →
    0.73-0.88 ms and 1.35-1.54 → 0.90-1.11 ms."""
    cov = _pg_cov(2, 0.005)
    a = mp.PG(_yaw(0), np.r_[0, 0, 0, 0.0, 0, 1.0], cov)
    b = mp.PG(_yaw(3), np.r_[0, 0, 0, 0.004, 0, 1.0], cov)
    box = ([-1.0, -1.0, 0.0], [1.0, 1.0, 2.0])
    a1 = mp.MPG.from_weights(a.tangent, a.mean, a.cov, [0.75], 0.25, box)
    b1 = mp.MPG.from_weights(b.tangent, b.mean, b.cov, [0.75], 0.25, box)
    flip = mp.geometry.qmul(_yaw(0), mp.geometry.quat_from_axis_angle(np.r_[1.0, 0, 0], np.pi))
    a2 = mp.MPG.from_weights(np.stack([a.tangent[0], flip]), np.repeat(a.mean, 2, axis=0),
                             np.repeat(a.cov, 2, axis=0), [0.5, 0.25], 0.25, box)  # fmt: skip
    for m in (a, b, a1, b1, a2):
        m.log_z  # noqa: B018
    S = np.eye(6)[None] * 2.0 + 0.1
    rhs = np.ones((1, 6, 1))
    t_solve = _min_time(lambda: np.linalg.solve(S, rhs), 2000)
    out = {"solve_6x6_us": 1e6 * t_solve}
    for name, (x, y) in (("pgxpg", (a, b)), ("1x1_uniform", (a1, b1)),
                         ("2x1_uniform", (a2, b1))):  # fmt: skip
        t = _min_time(lambda x=x, y=y: mp.fuse(x, y), 300)
        out[f"{name}_ms"] = 1e3 * t
        out[f"{name}_ratio_to_solve"] = t / t_solve
    return out


def bench_fusion_large(rng):
    """Issue 12: fuse two 3000-component mixtures (9 million pairs) in bounded memory. Random
    mixtures as in bench_fusion (B: A's components perturbed by about one sd): pairs are gated
    in chunks (a bound from the mean rotations and translations first, then the first
    Gauss-Newton round), survivors fused in chunks of 16384 pairs. Time and traced peak
    memory of one run under tracemalloc (about 80 s of CPU on the shared machine). Before:
    MemoryError at 10 GB. Its own generator: the rows after it draw the same inputs as
    without it."""
    import tracemalloc

    rng = np.random.default_rng(3000)
    K = 3000
    A = random_mixture(K, rng, 0.05)
    B = mp.MPG.from_weights(
        canonical(A.tangent + rng.normal(0, 0.02, A.tangent.shape)),
        A.mean + np.c_[rng.normal(0, 0.05, (K, 3)), rng.normal(0, 0.005, (K, 3))],
        A.cov,
        rng.dirichlet(np.ones(K)),
    )
    for m in (A, B):
        m.log_z  # noqa: B018
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    F = mp.fuse(A, B)
    out = {"fuse_3000x3000_s": time.perf_counter() - t0,
           "fuse_3000x3000_cpu_s": time.process_time() - c0,
           "fuse_3000x3000_peak_MB": tracemalloc.get_traced_memory()[1] / 2**20,
           "components_out": len(F)}  # fmt: skip
    tracemalloc.stop()
    return out


def main() -> None:
    rng = np.random.default_rng(2026)
    print(f"# mpgpose engine benchmark — {platform.processor() or platform.machine()}, "
          f"numpy {np.__version__}")  # fmt: skip
    mp.normalizer(np.zeros((1, 3)), np.eye(3)[None])  # load coefficients before timing
    res = {"normalizer": bench_normalizer(rng), "fusion": bench_fusion(rng),
           "composition": bench_composition(rng),
           "uniform_x_pg": bench_uniform_product(rng),
           "fusion_distance": bench_fusion_distance(rng),
           "lever_and_inverse": bench_lever_and_inverse(rng),
           "small_fusion": bench_small_fusion(rng),
           "fusion_large": bench_fusion_large(rng),
           "scaling": bench_scaling(rng)}  # fmt: skip
    for group, vals in res.items():
        print(f"\n[{group}]")
        for k, v in vals.items():
            print(f"  {k:28s} {v:.4g}")


if __name__ == "__main__":
    main()
