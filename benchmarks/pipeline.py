"""Pipeline benchmark on a generated set of frames (not committed): accuracy, calibration, time.

Run: ``.venv/bin/python benchmarks/pipeline.py [--frames 100] [--work out/bench_pipeline]``;
the robustness run: ``... --name est_out30 --outlier-fraction 0.3``; the stereo variant:
``... --source stereo`` (writes ``benchmarks/pipeline_stereo_latest.txt``); the rates of the
appearance check: ``... --appearance-rates``.

1. ``mpgpose synth`` renders N RGB-D frames of the salt box (0.4-1.2 m, clutter, occluders;
   ``configs/synth_samples.yaml``, seed 101); with ``--source stereo`` the same kind of frames
   with rectified stereo pairs too (``synth --stereo``, its own folder);
2. ``mpgpose estimate`` on them (``--source stereo``: once from the RGB-D depth and once from
   the stereo pairs, on the same frames); 3. ``mpgpose evaluate`` (with the PnP and Kabsch+ICP
   baselines on the same matches). Prints the summary: median errors, MSSD recall, coverage of
   the 50/90/95 % highest-density regions, and time per frame split into feature extraction and
   reasoning, with the ratio to the PnP baseline measured in the same run.

``--appearance-rates`` instead renders ``--rates-frames`` stereo frames with another seed
(``--rates-seed``, 202: not the benchmark's frames) and measures the detection and false-alarm
rates of guided matching per predicted keypoint size (``appearance.p_detect`` / ``p_false``:
mpgpose/pipeline/appearance_check.py ``measure_rates``), from the RGB-D and the stereo depth.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import yaml
from bench_common import ROOT, cli, generated_scene

KEYS = ["n_gt", "rot_err_deg_median", "trans_err_mm_median", "recall_mssd_0.1d", "coverage_50",
        "coverage_90", "coverage_95", "time_s_per_frame", "features_s_per_frame",
        "reasoning_s_per_frame"]  # fmt: skip


def _args() -> argparse.Namespace:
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
    ap.add_argument(
        "--source",
        choices=("rgbd", "stereo"),
        default="rgbd",
        help="stereo: frames with stereo pairs, estimated from RGB-D and from stereo",
    )
    ap.add_argument("--latest", type=Path, default=None,
                    help="write the printed figures here (--source stereo: default "
                         "benchmarks/pipeline_stereo_latest.txt)")  # fmt: skip
    ap.add_argument(
        "--appearance-rates",
        action="store_true",
        help="measure appearance.p_detect / p_false instead of benchmarking",
    )
    ap.add_argument("--rates-frames", type=int, default=30)
    ap.add_argument("--rates-seed", type=int, default=202)
    return ap.parse_args()


def _config(args) -> Path:
    """The estimate config, with the command line's sift.outlier_* overrides written in."""
    overrides = {"outlier_fraction": args.outlier_fraction, "outlier_seed": args.outlier_seed}
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if not overrides:
        return args.config
    data = yaml.safe_load(args.config.read_text()) or {}
    data.setdefault("sift", {}).update(overrides)  # outlier_* live in the sift section
    config = args.work / f"{args.name}.yaml"
    config.parent.mkdir(parents=True, exist_ok=True)
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    return config


def stereo_scene(scene: Path, frames: int, seed: int) -> Path:
    """``scene`` with ``frames`` generated salt-box frames with RGB-D and rectified stereo
    pairs (``mpgpose synth --stereo``, configs/synth_samples.yaml), unless it has them."""
    if not (scene / "scene_gt.json").exists():
        s = cli("synth", "-o", scene, "--config", ROOT / "configs/synth_samples.yaml",
                "--obj-id", 1, "--frames", frames, "--seed", seed, "--stereo",
                "--no-progress")  # fmt: skip
        print(f"synth --stereo: {s:.1f} s for {frames} frames")
    return scene


def run(scene: Path, out: Path, args, config: Path, source: str | None) -> dict:
    """estimate + evaluate into ``out`` (fresh); the evaluation summary."""
    if out.exists():  # a fresh run every time (estimate would resume and skip frames)
        shutil.rmtree(out)
    extra = ["--source", source] if source else []
    cli("estimate", scene, "--model", args.model, "--out", out, "--config", config,
        "--no-progress", *extra)  # fmt: skip
    cli("evaluate", out, "--dataset", scene, "--models", ROOT / "models", "--seed", 0, "-q")
    return json.loads((out / "evaluation.json").read_text())["summary"]


def report(title: str, summary: dict) -> list[str]:
    """Lines of one run's summary (every method, then mpgpose's time ratios)."""
    lines = [f"\n# pipeline benchmark: {title}"]
    for method, vals in summary.items():
        lines.append(f"[{method}]")
        lines += [f"  {k:24s} {vals[k]:.4g}" for k in KEYS if vals.get(k) is not None]
    mp_, pnp = summary["mpgpose"], summary.get("pnp", {})
    if pnp.get("time_s_per_frame"):
        lines.append(f"  reasoning share of mpgpose frame time: "
                     f"{mp_['reasoning_s_per_frame'] / mp_['time_s_per_frame']:.2f}")  # fmt: skip
        lines.append(f"  mpgpose / PnP time per frame: "
                     f"{mp_['time_s_per_frame'] / pnp['time_s_per_frame']:.1f}")  # fmt: skip
    return lines


def side_by_side(summaries: dict) -> list[str]:
    """mpgpose's figures of each source in one table (same frames)."""
    names = list(summaries)
    lines = ["\n# mpgpose, same frames: " + " vs ".join(names),
             f"  {'':24s} " + " ".join(f"{n:>10s}" for n in names)]  # fmt: skip
    for k in KEYS:
        vals = [summaries[n]["mpgpose"].get(k) for n in names]
        if all(v is not None for v in vals):
            lines.append(f"  {k:24s} " + " ".join(f"{v:10.4g}" for v in vals))
    return lines


def appearance_rates(args) -> None:
    """Print p_detect / p_false of guided matching per size bin (module docstring)."""
    import numpy as np

    from mpgpose.pipeline.appearance_check import measure_rates
    from mpgpose.pipeline.config import EstimateConfig
    from mpgpose.pipeline.frame_task import load_models
    from mpgpose.pipeline.frames import FrameConfig, SceneFrames

    scene = stereo_scene(args.work / f"rates_scene_{args.rates_seed}", args.rates_frames,
                         args.rates_seed)  # fmt: skip
    cfg = EstimateConfig.from_yaml(args.config)
    model = load_models([args.model])[1]
    for source in ("rgbd", "stereo"):
        sf = SceneFrames(scene, 0, source, FrameConfig.from_yaml(args.config))
        frames = [(sf.load(i, [1]).frame, g.R_cam_obj, g.t_cam_obj)
                  for i in sf.im_ids for g in sf.gt[i][:1]]  # fmt: skip
        r = measure_rates(frames, model, cfg, np.random.default_rng(args.rates_seed))
        print(f"\n# guided-matching rates, {source} depth, {len(frames)} frames "
              f"(seed {args.rates_seed}), bins from {r['size_bins_px']} px")  # fmt: skip
        for k in ("expected_true", "matched_true", "p_detect", "expected_wrong",
                  "matched_wrong", "p_false"):  # fmt: skip
            print(f"  {k:15s} " + " ".join(f"{v:9.4g}" for v in r[k]))


def main() -> None:
    args = _args()
    if args.appearance_rates:
        appearance_rates(args)
        return
    config = _config(args)
    title = f"{args.frames} frames"
    if args.source == "rgbd":
        scene = generated_scene(args.work / "scene", args.frames, args.seed)
        lines = report(title, run(scene, args.work / args.name, args, config, None))
    else:
        scene = stereo_scene(args.work / "scene_stereo", args.frames, args.seed)
        sums = {s: run(scene, args.work / f"{args.name}_{s}", args, config, s)
                for s in ("rgbd", "stereo")}  # fmt: skip
        lines = [
            *report(f"{title}, RGB-D depth", sums["rgbd"]),
            *report(f"{title}, stereo depth", sums["stereo"]),
            *side_by_side(sums),
        ]
        if args.latest is None:
            args.latest = ROOT / "benchmarks" / "pipeline_stereo_latest.txt"
    print("\n".join(lines))
    if args.latest is not None:
        opts = [("frames", args.frames), ("seed", args.seed), ("source", args.source),
                ("config", args.config), ("outlier-fraction", args.outlier_fraction)]  # fmt: skip
        cmd = "benchmarks/pipeline.py " + " ".join(f"--{k} {v}" for k, v in opts if v is not None)
        args.latest.write_text(f"# {cmd}\n" + "\n".join(lines).lstrip("\n") + "\n")


if __name__ == "__main__":
    main()
