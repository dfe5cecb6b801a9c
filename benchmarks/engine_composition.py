"""Composition accuracy benchmark (issue 12 items 3 and 4): wide rotations and lever arms.

Run: ``.venv/bin/python benchmarks/engine_composition.py`` (one process, seeded; output kept in
``benchmarks/engine_composition_latest.txt``).

References, independent of the code under test (tests/engine_reference.py,
tests/composition_reference.py, scipy): exact samples of each PG by rejection, composed with
scipy rotations; the exact density of a composed sample by importance sampling over the latent
second pose (or, with an exact second pose, the first PG's density at the preimage).

Rows: rms rotation angle of the result's samples over that of the exact composition (40,000
each), KL(exact ‖ result) (``n`` samples, ``M`` importance draws each, ± one standard error);
"first order" is the same process with the moment correction switched off
(``MOMENT_CORRECTION_MIN = inf``), the piece grid as now. Timings: medians in this process on a
shared machine (load varies 2-3×); the ratio compares the two settings in the same run.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from composition_reference import lever_kl, ref_composed_logpdf  # noqa: E402
from engine_reference import pg_cov, ref_sample_pg, rot, wxyz  # noqa: E402

import mpgpose as mp  # noqa: E402
from mpgpose.geometry import compose_qt  # noqa: E402
from mpgpose.mpg import composition  # noqa: E402


def _pair(deg, lever, rng):
    X = (wxyz(rot(rng.standard_normal(4))), np.zeros(6), pg_cov(deg, 0.01))
    Y = (wxyz(rot(rng.standard_normal(4))), np.r_[0, 0, 0, 0.6 * lever, 0, 0.8 * lever],
         pg_cov(deg, 0.01))  # fmt: skip
    return X, Y


def _both(fn):
    """``fn()`` with the moment correction on (now) and off (first order)."""
    old = composition.MOMENT_CORRECTION_MIN
    try:
        now = fn()
        composition.MOMENT_CORRECTION_MIN = np.inf
        return now, fn()
    finally:
        composition.MOMENT_CORRECTION_MIN = old


def rms_rows(rng):
    rows = []
    for deg in (10, 20, 30, 45):
        X, Y = _pair(deg, 0.0, rng)
        qc, _ = compose_qt(*ref_sample_pg(*X, 40_000, rng), *ref_sample_pg(*Y, 40_000, rng))
        p = rot(X[0]) * rot(Y[0])
        ref = np.sqrt(np.mean((p.inv() * rot(qc)).magnitude() ** 2))

        def ratio(X=X, Y=Y, p=p, ref=ref):
            q, _, _ = mp.compose(mp.PG(*X), mp.PG(*Y)).sample(40_000, rng)
            return np.sqrt(np.mean((p.inv() * rot(q)).magnitude() ** 2)) / ref

        now, first = _both(ratio)
        rows.append((f"rms angle ratio, {deg} deg o {deg} deg", now, first, "[0.97, 1.03]"))
    return rows


def kl_rows(rng, n=2000, M=128):
    rows = []
    for deg, lever in ((30, 0.2), (30, 0.0), (45, 0.0)):
        X, Y = _pair(deg, lever, rng)
        qy, ty = ref_sample_pg(*Y, n, rng)
        qc, tc = compose_qt(*ref_sample_pg(*X, n, rng), qy, ty)
        lp = ref_composed_logpdf(qc, tc, qy, ty, X, Y, M, rng)

        def kl(X=X, Y=Y, qc=qc, tc=tc, lp=lp):
            d = lp - mp.compose(mp.PG(*X), mp.PG(*Y)).log_pdf(qc, tc)
            return f"{d.mean():.4f} ± {d.std() / np.sqrt(n):.4f}"

        target = "<= 0.05" if lever else "(none stated)"
        now, first = _both(kl)
        rows.append((f"KL, {deg} o {deg} deg, lever {lever} m", now, first, target))
    return rows


def lever_rows(rng, n=20_000):
    """Item 3: X ∘ (q, ℓ), Y exact: the composed sample's exact density is X's at its preimage.
    The moment correction never runs here; the piece grid (25 per axis, reach 3 sd) is today's."""
    rows = []
    for deg, lever, seed in (
        (10, 1.0, 61),
        (10, 1.0, 62),
        (10, 1.0, 63),
        (10, 0.5, 62),
        (5, 0.5, 61),
    ):
        kl_mean, kl_se, C = lever_kl(deg, lever, n, seed)
        w = abs(np.exp(C.log_weight).sum() - 1.0)
        kl = f"{kl_mean:.4f} ± {kl_se:.4f}"
        rows.append((f"KL, {deg} deg, lever {lever} m (seed {seed})",
                     f"{kl} ({len(C)} pieces, |w-1| {w:.0e})", "", "<= 0.02"))  # fmt: skip
    return rows


def timing_rows(rng):
    def median(fn, k=5):
        ts = []
        for _ in range(k):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts))

    rows = []
    for deg, lever in ((30, 0.0), (30, 0.2), (6, 0.05)):
        X, Y = _pair(deg, lever, rng)
        A, B = mp.PG(*X), mp.PG(*Y)
        k = 3 if lever else 7
        now, first = _both(lambda A=A, B=B, k=k: median(lambda: mp.compose(A, B), k))
        rows.append((f"compose time, {deg} o {deg} deg, lever {lever} m (ms)",
                     f"{1e3 * now:.1f}", f"{1e3 * first:.1f}",
                     f"ratio {now / first:.2f}"))  # fmt: skip
    return rows


def main() -> None:
    rng = np.random.default_rng(2026)
    print("# mpgpose composition benchmark (issue 12 items 3, 4); seed 2026; shared 2-core machine")
    print(f"{'case':58s} | {'now':34s} | {'first order':18s} | target")
    for group in (rms_rows, kl_rows, lever_rows, timing_rows):
        for case, now, first, target in group(rng):
            fmt = lambda v: f"{v:.4f}" if isinstance(v, float) else str(v)  # noqa: E731
            print(f"{case:58s} | {fmt(now):34s} | {fmt(first):18s} | {target}", flush=True)


if __name__ == "__main__":
    main()
