"""Dense stereo (issue 15): hole filling and cost-curve confidence against brute force, and the
accuracy / sigma-honesty floors on the real Middlebury Cones and Teddy pairs."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from mpgpose.perception.stereo import StereoConfig, disparity_with_confidence
from mpgpose.perception.stereo_confidence import cost_peak_ratio, fill_holes, local_range

ROOT = Path(__file__).resolve().parents[1]
MIDD = ROOT.parent / "shared" / "realdata" / "middlebury"


def _bench():
    spec = importlib.util.spec_from_file_location("bm", ROOT / "benchmarks/stereo_middlebury.py")
    bm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bm)
    return bm


# ---------------------------------------------------------------------- brute-force references
def _fill_row_reference(row: np.ndarray, step: int, max_slope: float):
    """One row of the fill by explicit search (loops), the rule written out per pixel."""
    W = row.size
    ok = np.isfinite(row)
    out, dist = row.copy(), np.where(ok, 0.0, np.nan)
    for x in np.flatnonzero(~ok):
        lefts = [i for i in range(x) if ok[i]]
        rights = [i for i in range(x + 1, W) if ok[i]]
        cand = []
        if lefts:
            a = lefts[-1]
            b = [i for i in range(a - step + 1) if ok[i]] if a - step >= 0 else []
            s = (row[a] - row[b[-1]]) / (a - b[-1]) if b else 0.0
            cand.append((row[a], row[a] + (s if abs(s) <= max_slope else 0.0) * (x - a), x - a))
        if rights:
            a = rights[0]
            b = [i for i in range(a + step, W) if ok[i]] if a + step <= W - 1 else []
            s = (row[b[0]] - row[a]) / (b[0] - a) if b else 0.0
            cand.append((row[a], row[a] + (s if abs(s) <= max_slope else 0.0) * (x - a), a - x))
        if cand:
            _, v, dd = min(cand, key=lambda c: c[0])  # background: the smaller disparity
            out[x], dist[x] = v, dd
    return out, dist


def test_fill_holes_matches_per_pixel_search():
    rng = np.random.default_rng(3)
    H, W = 12, 60
    x = np.arange(W)
    d = (20 + 0.2 * x[None, :] + rng.normal(0, 0.05, (H, W))).astype(np.float32)
    d[:, 25:35] += 8.0  # a foreground block: its left/right edges hold occlusion holes
    d[rng.random((H, W)) < 0.3] = np.nan
    d[:, 20:25] = np.nan  # an occlusion-like gap next to the foreground
    d[:, :4] = np.nan  # the unmatchable left border
    d[5] = np.nan  # a row without data: filled along the column
    out, dist = fill_holes(d, slope_step=8, max_slope=0.3)
    for y in range(H):
        if y == 5:
            continue
        ref, rdist = _fill_row_reference(d[y].astype(np.float64), 8, 0.3)
        np.testing.assert_allclose(out[y], ref, rtol=0, atol=1e-4)
        np.testing.assert_allclose(dist[y], rdist, rtol=0, atol=1e-6)
    assert np.all(np.isfinite(out[5]))
    # the column pass takes the smaller of the rows above and below (no slope)
    np.testing.assert_allclose(out[5], np.minimum(out[4], out[6]), atol=1e-5)
    assert np.all(dist[5] == 1)


def _reflect101(i: int, n: int) -> int:
    return -i if i < 0 else 2 * (n - 1) - i if i > n - 1 else i


def test_cost_peak_ratio_matches_brute_force():
    rng = np.random.default_rng(5)
    H, W, lo, n, r = 14, 40, 2, 16, 1
    L = rng.integers(0, 256, (H, W)).astype(np.uint8)
    R = rng.integers(0, 256, (H, W)).astype(np.uint8)
    d = rng.uniform(lo, lo + n - 1, (H, W)).astype(np.float32)
    d[0, 0] = np.nan
    got = cost_peak_ratio(L, R, d, lo, n, radius=r, truncate=30)
    Lf, Rf = L.astype(float), R.astype(float)

    def cost(y, x, delta):  # mean truncated |L - R(x - delta)| over the box, edges replicated
        tot = 0.0
        for yy in range(y - r, y + r + 1):
            for xx in range(x - r, x + r + 1):
                yc, xc = _reflect101(yy, H), _reflect101(xx, W)  # cv2.blur's default border
                xr = max(xc - delta, 0)  # the right image replicated left of column 0
                tot += min(abs(Lf[yc, xc] - Rf[yc, xr]), 30.0)
        return tot / (2 * r + 1) ** 2

    for y, x in [(3, 7), (7, 20), (13, 39), (0, 5), (10, 1)]:
        di = int(np.rint(d[y, x]))
        c = {k: cost(y, x, k) for k in range(lo, lo + n)}
        c2 = min(v for k, v in c.items() if abs(k - di) >= 2)
        assert got[y, x] == pytest.approx((c2 + 1) / (c[di] + 1), rel=1e-4)
    assert np.isnan(got[0, 0])


def test_local_range_ignores_invalid_pixels():
    d = np.full((5, 7), 10.0, np.float32)
    d[2, 3] = 14.0
    d[0, 0] = np.nan
    rg = local_range(d, radius=1)
    assert rg[2, 2] == 4.0 and rg[1, 1] == 0.0 and rg[4, 6] == 0.0
    assert np.isnan(rg[0, 0]) and rg[0, 1] == 0.0


def test_filled_pixels_are_flagged_and_uncertain():
    """A textured plane with a foreground strip: occluded pixels are filled with the
    background's disparity (within 1 px) and carry the fill sd, never the matcher's."""
    import cv2

    rng = np.random.default_rng(11)
    h, w, d_bg, d_fg = 120, 260, 12.0, 30.0
    tex_bg = cv2.GaussianBlur(rng.random((h, w + 64)).astype(np.float32), (0, 0), 1.2) * 255
    tex_fg = cv2.GaussianBlur(rng.random((h, w + 64)).astype(np.float32), (0, 0), 1.2) * 255
    # left image: background, a foreground strip at x in [120, 170)
    left = tex_bg[:, 32 : 32 + w].copy()
    left[:, 120:170] = tex_fg[:, 32 + 120 : 32 + 170]
    right = tex_bg[:, 32 + int(d_bg) : 32 + int(d_bg) + w].copy()  # right(x) = bg(x + d)
    right[:, 120 - int(d_fg) : 170 - int(d_fg)] = tex_fg[:, 32 + 120 : 32 + 170]
    left, right = (np.clip(a, 0, 255).astype(np.uint8) for a in (left, right))
    cfg = StereoConfig(num_disparities=48)
    res = disparity_with_confidence(left, right, cfg)
    occl = np.zeros((h, w), bool)
    occl[:, 120 - int(d_fg - d_bg) + 2 : 118] = True  # background seen by the left camera only
    inner = occl.copy()
    inner[:4], inner[-4:] = False, False
    assert res.filled[inner].mean() > 0.9
    f = inner & res.filled
    assert np.median(np.abs(res.disparity[f] - d_bg)) < 1.0
    assert np.all(res.disparity_sd[res.filled] >= cfg.fill_sd - 1e-6)
    assert np.all(res.disparity_sd[~res.filled] < cfg.fill_sd)


# ---------------------------------------------------------------------- real pairs
@pytest.mark.realdata
@pytest.mark.skipif(not MIDD.is_dir(), reason="../shared/realdata is absent")
def test_middlebury_dense_accuracy_and_honest_sigma():
    r = _bench().evaluate_gt_sets(MIDD, ROOT / "configs" / "stereo.yaml", repeats=1)
    for name in ("Cones", "Teddy"):
        new, plain = r[name]["mpgpose"], r[name]["plain SGBM"]
        # issue 15 targets; measured Cones 1.000 / 0.094 / 0.941, Teddy 1.000 / 0.091 / 0.921
        assert new["coverage"] >= 0.90, name
        assert new["bad2"] <= 0.10, name
        assert 0.90 <= new["in_2sd"] <= 0.98, name
        # fills carry an sd that covers their errors (measured 0.93 / 0.92)
        assert new["in_2sd_filled"] >= 0.85, name
        assert new["bad2"] < 0.6 * plain["bad2"], name  # plain SGBM: 0.228 / 0.248
