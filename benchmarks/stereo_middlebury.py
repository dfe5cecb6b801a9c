"""Stereo accuracy on the real Middlebury pairs in ../shared/realdata/middlebury (docs/stereo.md).

Usage::

    .venv/bin/python benchmarks/stereo_middlebury.py [--root DIR] [--config configs/stereo.yaml]

For Cones and Teddy (2003, quarter size, GT ``disp2.png / 4``) it prints, with the matcher's
``num_disparities`` set to 64 (GT disparities reach 55 px):

* ``bad1``/``bad2``: fraction of GT-valid pixels off by more than 1 / 2 px, missing estimates
  counted as bad (dense score; includes the leftmost 64 columns that SGBM cannot match);
* ``bad1_valid``/``bad2_valid``: the same over pixels where the estimate is valid;
* ``bad2_matchable``: dense bad2 on the columns SGBM can match (x >= 64);
* ``coverage`` (valid estimates / GT-valid pixels), ``mae`` (px, valid pixels);
* ``z_in_2sd``: fraction of valid pixels whose disparity error is within 2 predicted sd.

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
    compute_disparity,
    evaluate_disparity,
    rectify_pair,
    stereo_depth,
)


def load_config(path: Path | None, **override) -> StereoConfig:
    """StereoConfig from a YAML ``stereo:`` section (optional) with overrides."""
    d = {}
    if path is not None:
        import yaml

        d = yaml.safe_load(path.read_text())["stereo"]
    d.update(override)
    return StereoConfig(**d)


def evaluate_gt_sets(root: Path, cfg_path: Path | None = None) -> dict[str, dict]:
    """Scores of Cones and Teddy: {name: evaluate_disparity(...) + z_in_2sd + seconds}."""
    cfg = load_config(cfg_path, num_disparities=64)
    out = {}
    for name in ("Cones", "Teddy"):
        d = root / f"MiddEval2_{name}"
        left, right = cv2.imread(str(d / "imL.png")), cv2.imread(str(d / "imR.png"))
        gt = read_png_disparity(d / "disp2.png", scale=4.0)
        t0 = time.perf_counter()
        disp, sd = compute_disparity(left, right, cfg)
        dt = time.perf_counter() - t0
        r = evaluate_disparity(disp, gt)
        v = np.isfinite(disp) & np.isfinite(gt)
        cols = np.arange(gt.shape[1])[None, :] >= cfg.min_disparity + cfg.num_disparities
        r["bad2_matchable"] = evaluate_disparity(disp, gt, np.broadcast_to(cols, gt.shape))["bad2"]
        r["z_in_2sd"] = float(np.mean(np.abs(disp[v] - gt[v]) <= 2 * sd[v]))
        r["seconds"] = dt
        out[name] = r
    return out


def motorcycle_rectify_check(root: Path, cfg_path: Path | None = None) -> dict[str, float]:
    """Rectified vs direct depth on Motorcycle: median relative difference, fraction within 1%."""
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
    ok = np.isfinite(rect.depth)
    P = np.linalg.inv(rp.K_rect) @ np.stack([u[ok], v[ok], np.ones(ok.sum())]) * rect.depth[ok]
    p = rp.R_rect_left.T @ P  # rectified left -> raw left frame
    x = c.K0 @ p
    xi = np.rint(x[:2] / x[2]).astype(int)
    inb = (xi[0] >= 0) & (xi[0] < W) & (xi[1] >= 0) & (xi[1] < H)
    zd = direct.depth[xi[1][inb], xi[0][inb]]
    zr = p[2][inb]
    both = np.isfinite(zd)
    rel = np.abs(zr[both] - zd[both]) / zd[both]
    return {
        "baseline_m": rp.baseline,
        "f_rect_px": float(rp.K_rect[0, 0]),
        "coverage_direct": float(np.mean(np.isfinite(direct.depth))),
        "coverage_rectified": float(np.mean(ok)),
        "median_depth_m": float(np.nanmedian(direct.depth)),
        "median_rel_diff": float(np.median(rel)),
        "frac_within_1pct": float(np.mean(rel < 0.01)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=ROOT.parent / "shared/realdata/middlebury")
    ap.add_argument("--config", type=Path, default=ROOT / "configs/stereo.yaml")
    a = ap.parse_args(argv)
    if not a.root.is_dir():
        print(f"no Middlebury data at {a.root}", file=sys.stderr)
        return 1
    print("Middlebury 2003 quarter size, GT disp2.png / 4, num_disparities=64")
    cols = ["coverage", "bad1", "bad2", "bad2_matchable", "bad1_valid", "bad2_valid", "mae",
            "z_in_2sd", "seconds"]  # fmt: skip
    print(f"{'set':8s}" + "".join(f"{c:>15s}" for c in cols))
    for name, r in evaluate_gt_sets(a.root, a.config).items():
        print(f"{name:8s}" + "".join(f"{r[c]:15.3f}" for c in cols))
    m = motorcycle_rectify_check(a.root, a.config)
    print("Motorcycle (2014 calib.txt): rectify_pair vs direct z = f B / (d + doffs)")
    for k, v in m.items():
        print(f"  {k:20s} {v:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
