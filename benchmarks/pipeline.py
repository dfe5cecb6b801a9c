"""Pipeline benchmark on a generated set of frames (not committed): accuracy, calibration, time.

Run: ``.venv/bin/python benchmarks/pipeline.py [--frames 100] [--work out/bench_pipeline]``;
the robustness run: ``... --name est_out30 --outlier-fraction 0.3``.

1. ``mpgpose synth`` renders N RGB-D frames of the salt box (0.4-1.2 m, clutter, occluders;
   ``configs/synth_samples.yaml``, seed 101);
2. ``mpgpose estimate`` on them; 3. ``mpgpose evaluate`` (with the PnP and Kabsch+ICP baselines on
   the same matches). Prints the summary: median errors, MSSD recall, coverage of the 50/90/95 %
   highest-density regions, and time per frame split into feature extraction and reasoning, with
   the ratio to the PnP baseline measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import yaml
from bench_common import ROOT, cli, generated_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "bench_pipeline")
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--config", type=Path, default=ROOT / "configs/estimate.yaml",
                    help="estimate config")  # fmt: skip
    ap.add_argument("--outlier-fraction", type=float, default=None,
                    help="override the config's sift.outlier_fraction (e.g. 0.3: replace 30 %% of "
                         "the matches by wrong ones)")  # fmt: skip
    ap.add_argument("--name", default="est", help="output folder name under --work")
    ap.add_argument("--model", type=Path, default=ROOT / "models/taught/obj_000001",
                    help="taught model of the salt box")  # fmt: skip
    ap.add_argument(
        "--outlier-seed",
        type=int,
        default=None,
        help="override the config's sift.outlier_seed (another draw of wrong matches)",
    )
    args = ap.parse_args()
    scene, out = args.work / "scene", args.work / args.name
    config = args.config
    overrides = {"outlier_fraction": args.outlier_fraction, "outlier_seed": args.outlier_seed}
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if overrides:  # the config with these values changed
        data = yaml.safe_load(args.config.read_text()) or {}
        data.setdefault("sift", {}).update(overrides)  # outlier_* live in the sift section
        config = args.work / f"{args.name}.yaml"
        config.parent.mkdir(parents=True, exist_ok=True)
        config.write_text(yaml.safe_dump(data, sort_keys=False))
    if out.exists():  # a fresh run every time (estimate would resume and skip frames)
        shutil.rmtree(out)
    generated_scene(scene, args.frames, args.seed)
    cli("estimate", scene, "--model", args.model, "--out", out,
        "--config", config, "--no-progress")  # fmt: skip
    cli("evaluate", out, "--dataset", scene, "--models", ROOT / "models", "--seed", 0, "-q")
    summary = json.loads((out / "evaluation.json").read_text())["summary"]
    keys = ["n_gt", "rot_err_deg_median", "trans_err_mm_median", "recall_mssd_0.1d",
            "coverage_50", "coverage_90", "coverage_95", "time_s_per_frame",
            "features_s_per_frame", "reasoning_s_per_frame"]  # fmt: skip
    print("\n# pipeline benchmark:", args.frames, "frames")
    for method, vals in summary.items():
        print(f"[{method}]")
        for k in keys:
            if k in vals and vals[k] is not None:
                print(f"  {k:24s} {vals[k]:.4g}")
    mp_, pnp = summary["mpgpose"], summary.get("pnp", {})
    if pnp.get("time_s_per_frame"):
        print(f"  reasoning share of mpgpose frame time: "
              f"{mp_['reasoning_s_per_frame'] / mp_['time_s_per_frame']:.2f}")  # fmt: skip
        print(f"  mpgpose / PnP time per frame: "
              f"{mp_['time_s_per_frame'] / pnp['time_s_per_frame']:.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
