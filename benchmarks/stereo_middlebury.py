"""Stereo accuracy on the real Middlebury pairs in ../shared/realdata/middlebury (docs/stereo.md).

Usage::

    .venv/bin/python benchmarks/stereo_middlebury.py [--root DIR] [--config configs/stereo.yaml]

For Cones and Teddy (2003, quarter size, GT ``disp2.png / 4``), with ``num_disparities = 64``
(GT disparities reach 55 px), over all GT-known pixels, for plain OpenCV SGBM, mpgpose without
hole filling and mpgpose (defaults), all timed in the same process:

* ``coverage``: density, valid estimates / GT pixels; ``filled``: fraction that is hole fill;
* ``bad2``: fraction of GT pixels off by more than 2 px, missing estimates counted as bad;
* ``bad2_matched``: the same over matched (not filled) valid pixels only;
* ``in_2sd`` (``_matched``, ``_filled``): fraction of valid (matched, filled) pixels whose
  disparity error is within 2 predicted sd (sigma honesty; plain SGBM has no sd);
* ``seconds``: best of 3 runs, and its ratio to plain SGBM.

Motorcycle (2014, no GT here) exercises :func:`rectify_pair` on the real ``calib.txt`` (cameras
with different principal points): depth from the rectified pair, mapped back to the raw left
image, is compared with depth from the unrectified pair and ``z = f B / (d + doffs)``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mpgpose.io.middlebury import read_middlebury_calib, read_png_disparity  # noqa: E402
from mpgpose.perception.stereo import (  # noqa: E402
    StereoCalibration,
    StereoConfig,
    disparity_with_confidence,
    evaluate_disparity,
    rectify_pair,
    stereo_depth,
)


def load_config(path: Path | None, **override) -> StereoConfig:
    """StereoConfig from a YAML ``stereo:`` section (optional) with overrides."""
    d = {}
    if path is not None:
        import yaml

        d = yaml.safe_load(path.read_text())["stereo"] or {}
    d.update(override)
    return StereoConfig(**d)


def load_pair(root: Path, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left, right (BGR uint8) and GT disparity (px, NaN unknown) of a 2003 quarter-size pair."""
    d = root / f"MiddEval2_{name}"
    left, right = cv2.imread(str(d / "imL.png")), cv2.imread(str(d / "imR.png"))
    return left, right, read_png_disparity(d / "disp2.png", scale=4.0)


def plain_sgbm(left: np.ndarray, right: np.ndarray, num_disparities: int = 64) -> np.ndarray:
    """Plain OpenCV SGBM (MODE_HH, block 5, P1/P2 = 8/32 x 25, speckle filter, OpenCV's own
    integer left-right check), the reference row of the table: (H, W) px, NaN invalid."""
    m = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num_disparities, blockSize=5,
                              P1=8 * 25, P2=32 * 25, disp12MaxDiff=1, uniquenessRatio=10,
                              speckleWindowSize=100, speckleRange=2, preFilterCap=63,
                              mode=cv2.STEREO_SGBM_MODE_HH)  # fmt: skip
    gl, gr = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY), cv2.cvtColor(right, cv2.COLOR_BGR2GRAY)
    raw = m.compute(gl, gr)
    d = raw.astype(np.float32) / 16.0
    d[raw < 0] = np.nan
    return d


def score(disp: np.ndarray, sd: np.ndarray | None, filled: np.ndarray, gt: np.ndarray) -> dict:
    """Table row: density, bad2 (holes bad), bad2 of matched pixels, sigma honesty."""
    r = evaluate_disparity(disp, gt)
    v = np.isfinite(disp) & np.isfinite(gt)
    err = np.abs(disp - gt)
    matched = v & ~filled
    r["bad2_matched"] = float(np.mean(err[matched] > 2)) if matched.any() else float("nan")
    r["filled"] = float(np.mean(filled[np.isfinite(gt)]))
    for key, m in (("in_2sd", v), ("in_2sd_matched", matched), ("in_2sd_filled", v & filled)):
        ok = m.any() and sd is not None
        r[key] = float(np.mean(err[m] <= 2 * sd[m])) if ok else float("nan")
    return r


def evaluate_gt_sets(
    root: Path, cfg_path: Path | None = None, repeats: int = 3, **override
) -> dict[str, dict]:
    """Scores of Cones and Teddy for plain SGBM, mpgpose without filling and mpgpose (default).

    Returns ``{pair: {method: score(...) + seconds}}`` (seconds: best of ``repeats`` runs, all
    methods timed in this process, so their ratios hold on a loaded machine).
    """
    out = {}
    cfg = load_config(cfg_path, num_disparities=64, **override)
    sparse = load_config(cfg_path, num_disparities=64, **{**override, "fill_holes": False})
    for name in ("Cones", "Teddy"):
        left, right, gt = load_pair(root, name)
        rows = {}
        for method, c in (("plain SGBM", None), ("mpgpose no fill", sparse), ("mpgpose", cfg)):
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                if c is None:
                    disp, sd, filled = plain_sgbm(left, right), None, None
                else:
                    disp, sd, filled = disparity_with_confidence(left, right, c)
                ts.append(time.perf_counter() - t0)
            filled = np.zeros(gt.shape, bool) if filled is None else filled
            rows[method] = {**score(disp, sd, filled, gt), "seconds": min(ts)}
        out[name] = rows
    return out


def motorcycle_rectify_check(root: Path, cfg_path: Path | None = None) -> dict[str, float]:
    """Rectified vs direct depth on Motorcycle: median relative difference, fraction within 1%.

    Only matched pixels are compared (coverages too): filled pixels are guesses with a large sd.
    """
    d = root / "MiddEval3_trainingQ_Motorcycle"
    c = read_middlebury_calib(d / "calib.txt")
    left, right = cv2.imread(str(d / "im0.png")), cv2.imread(str(d / "im1.png"))
    nd = int(np.ceil(c.extra.get("ndisp", 70) / 16.0) * 16)
    direct = stereo_depth(left, right, c.K0, c.baseline, load_config(cfg_path, num_disparities=nd),
                          doffs=c.doffs)  # fmt: skip
    cal = StereoCalibration(K1=c.K0, D1=[], K2=c.K1, D2=[], R=np.eye(3),
                            T=np.array([-c.baseline, 0.0, 0.0]))  # fmt: skip
    rp = rectify_pair(left, right, cal)
    # disparities grow by about doffs after rectification to a common principal point
    lo = int(np.floor((c.doffs * rp.K_rect[0, 0] / c.K0[0, 0]) / 16.0) * 16)
    rect = stereo_depth(rp.left, rp.right, rp.K_rect, rp.baseline,
                        load_config(cfg_path, min_disparity=lo, num_disparities=nd))  # fmt: skip
    H, W = left.shape[:2]
    v, u = np.mgrid[0:H, 0:W]
    ok = np.isfinite(rect.depth) & ~rect.filled  # matched pixels only: a fill is a guess
    P = np.linalg.inv(rp.K_rect) @ np.stack([u[ok], v[ok], np.ones(ok.sum())]) * rect.depth[ok]
    p = rp.R_rect_left.T @ P  # rectified left -> raw left frame
    x = c.K0 @ p
    xi = np.rint(x[:2] / x[2]).astype(int)
    inb = (xi[0] >= 0) & (xi[0] < W) & (xi[1] >= 0) & (xi[1] < H)
    zd = np.where(direct.filled, np.nan, direct.depth)[xi[1][inb], xi[0][inb]]
    zr = p[2][inb]
    both = np.isfinite(zd)
    rel = np.abs(zr[both] - zd[both]) / zd[both]
    return {
        "baseline_m": rp.baseline,
        "f_rect_px": float(rp.K_rect[0, 0]),
        "coverage_direct": float(np.mean(np.isfinite(direct.depth) & ~direct.filled)),
        "coverage_rectified": float(np.mean(ok)),
        "median_depth_m": float(np.nanmedian(np.where(direct.filled, np.nan, direct.depth))),
        "median_rel_diff": float(np.median(rel)),
        "frac_within_1pct": float(np.mean(rel < 0.01)),
    }


COLS = ["coverage", "bad2", "bad2_matched", "filled", "in_2sd", "in_2sd_matched",
        "in_2sd_filled", "seconds"]  # fmt: skip


def print_table(res: dict[str, dict]) -> None:
    """One row per pair and method; seconds also as a ratio to plain SGBM (same process)."""
    print(f"{'set':7s}{'method':17s}" + "".join(f"{c:>15s}" for c in COLS) + f"{'x plain':>9s}")
    for name, rows in res.items():
        base = rows["plain SGBM"]["seconds"]
        for method, r in rows.items():
            cells = "".join(f"{r[c]:15.3f}" for c in COLS)
            print(f"{name:7s}{method:17s}{cells}{r['seconds'] / base:9.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=ROOT.parent / "shared/realdata/middlebury")
    ap.add_argument("--config", type=Path, default=ROOT / "configs/stereo.yaml")
    a = ap.parse_args(argv)
    if not a.root.is_dir():
        print(f"no Middlebury data at {a.root}", file=sys.stderr)
        return 1
    print("Middlebury 2003 quarter size, GT disp2.png / 4, num_disparities=64, all GT pixels;")
    print("bad2: |d - gt| > 2 px with holes counted bad; in_2sd: |d - gt| <= 2 sd of valid pixels")
    print_table(evaluate_gt_sets(a.root, a.config))
    m = motorcycle_rectify_check(a.root, a.config)
    print("Motorcycle (2014 calib.txt): rectify_pair vs direct z = f B / (d + doffs)")
    for k, v in m.items():
        print(f"  {k:20s} {v:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
