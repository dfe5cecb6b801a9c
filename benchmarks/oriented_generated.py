"""Depth-only oriented points on generated frames: accuracy and calibration, with known truth.

Run: ``.venv/bin/python benchmarks/oriented_generated.py [--work out/bench_pipeline]``
(output also written to ``benchmarks/oriented_generated_latest.txt``).

Uses the 100 generated salt-box frames of ``benchmarks/pipeline.py`` (made there if missing) and
estimates with ``features: [oriented_points]`` and ``--gt-boxes`` on two disjoint sets: frames
0, 3, ..., 87 (the set the source's shared error was set on) and 1, 4, ..., 88 (the check set).
Depth cannot tell the box's four half-turn twins apart, so errors are taken against the nearest
twin of the GT; a frame's pose is "right" when its ADD-S is below 0.1 d. Printed per set: the
median rotation / translation error of the mode nearest the truth and its posterior sd, the
number of right poses, and how many of them (and of all targets) have the GT inside the 90 %
highest-density region (`mpgpose evaluate`, 2000 samples).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
from pathlib import Path

import numpy as np
from bench_common import ROOT, cli, generated_scene

sys.path.insert(0, str(ROOT))

from mpgpose.geometry import quat_to_matrix  # noqa: E402
from mpgpose.geometry.chart import from_chart  # noqa: E402

TWINS = [np.diag(d) for d in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1])]


def nearest_twin_errors(out: Path, scene: Path) -> list[tuple[float, float, float, float]]:
    """Per frame: rotation error (deg), translation error (mm) of the component nearest a GT
    twin, and that component's rotation / translation sd (deg, mm; rms over the axes)."""
    gt = json.loads((scene / "scene_gt.json").read_text())
    rows = []
    for f in sorted((out / "frames").glob("*/obj_000001.mixture.json")):
        im = int(f.parent.name.split("_")[1])
        g = gt[str(im)][0]
        Rg, tg = np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"]) / 1000
        best = None
        for c in json.loads(f.read_text())["components"]:
            mu, C = np.array(c["mean"]), np.array(c["cov"])
            R = quat_to_matrix(from_chart(np.array(c["tangent_wxyz"]), mu[:3]))
            for S in TWINS:
                e = np.rad2deg(np.arccos(np.clip((np.trace((Rg @ S).T @ R) - 1) / 2, -1, 1)))
                te = 1000 * np.linalg.norm(mu[3:] - tg)
                if best is None or e + te < best[0] + best[1]:
                    rs = np.rad2deg(2 * np.arctan(np.sqrt(np.trace(C[:3, :3]) / 3)))
                    best = (e, te, rs, 1000 * np.sqrt(np.trace(C[3:, 3:]) / 3))
        if best is not None:
            rows.append(best)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "bench_pipeline")
    args = ap.parse_args()
    scene = args.work / "scene"
    generated_scene(scene, 100)
    config = args.work / "oriented.yaml"
    config.write_text("features: [oriented_points]\n")
    diameter = json.loads((ROOT / "models/models_info.json").read_text())["1"]["diameter"]  # mm
    lines = ["# oriented points on generated frames (features: [oriented_points], --gt-boxes)"]
    for name, start in (("calibration set 0,3,..,87", 0), ("check set 1,4,..,88", 1)):
        out = args.work / f"oriented_{start}"
        if out.exists():
            shutil.rmtree(out)
        ids = [a for i in range(start, 90, 3) for a in ("--im-id", i)]
        cli("estimate", scene, "--model", ROOT / "models/taught/obj_000001", "--gt-boxes",
            "--out", out, "--config", config, "--no-progress", *ids)  # fmt: skip
        cli("evaluate", out, "--dataset", scene, "--models", ROOT / "models", "--seed", 0, "-q")
        ev = [
            r for r in csv.DictReader((out / "evaluation.csv").open()) if r["method"] == "mpgpose"
        ]
        right = [r for r in ev if float(r["adds_mm"] or "inf") < 0.1 * diameter]
        errs = np.array(nearest_twin_errors(out, scene))
        lines += [
            f"[{name}] targets {len(ev)}",
            f"  nearest-twin error median: rotation {np.median(errs[:, 0]):.2f} deg, "
            f"translation {np.median(errs[:, 1]):.2f} mm",
            f"  posterior sd of that mode, median: {np.median(errs[:, 2]):.2f} deg, "
            f"{np.median(errs[:, 3]):.2f} mm",
            f"  right poses (ADD-S < 0.1 d): {len(right)}; GT in the 90 % region: "
            f"{sum(r['hdr_90'] == '1' for r in right)} of them, "
            f"{sum(r['hdr_90'] == '1' for r in ev) / len(ev):.2f} of all targets",
        ]  # fmt: skip
    text = "\n".join(lines) + "\n"
    print(text)
    (ROOT / "benchmarks" / "oriented_generated_latest.txt").write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
