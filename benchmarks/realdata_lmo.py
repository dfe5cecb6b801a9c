"""Real-data benchmark: the LM-O frame (scene 2, image 3), eight objects, GT visible boxes.

Run: ``.venv/bin/python benchmarks/realdata_lmo.py [--work out/bench_lmo] [--variants op,sift_op]
[--text FILE]`` (needs ``../shared/realdata/lmo_test_000002_im000003``; output also written to
``benchmarks/realdata_lmo_latest.txt``).

1. copies the eight meshes + ``models_info.json`` into ``WORK/models`` and runs
   ``mpgpose teach WORK/models`` (renders only: the real frame is not used for teaching);
2. ``mpgpose estimate DATASET/test/000002 --model WORK/models --gt-boxes --config C`` for each
   variant: ``default`` = no setting (``features: auto``: SIFT, plus oriented points where SIFT
   finds fewer than 3 matches), ``op`` = ``features: [oriented_points]``, ``sift_op`` =
   ``[sift, oriented_points]``,
   ``sift`` = ``[sift]``, ``op_nocheck`` = ``op`` with the estimator's depth check off
   (``depth_check: {enabled: false}``);
3. ``mpgpose evaluate`` (PnP RANSAC and Kabsch RANSAC + ICP on the same matches) and a per-object
   table: rotation error (symmetry-aware), translation error, MSSD and MSPD, MSSD / diameter,
   and time per object.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import sys
import time
from pathlib import Path

from bench_common import ROOT, cli

REAL = ROOT.parent / "shared" / "realdata" / "lmo_test_000002_im000003"
OBJS = [1, 5, 6, 8, 9, 10, 11, 12]
NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue",
         12: "holepuncher"}  # fmt: skip
VARIANTS = {
    "default": "# the default configuration (features: auto, pipeline/source_choice.py)\n",
    "op": "features: [oriented_points]\n",
    "op_nocheck": "features: [oriented_points]\ndepth_check: {enabled: false}\n",
    "sift_op": "features: [sift, oriented_points]\n",
    "sift": "features: [sift]\n",
}


def teach(work: Path) -> Path:
    models = work / "models"
    if not (models / "taught" / f"obj_{OBJS[-1]:06d}" / "features.json").is_file():
        models.mkdir(parents=True, exist_ok=True)
        for o in OBJS:
            shutil.copy(REAL / "models" / f"obj_{o:06d}.ply", models)
        shutil.copy(REAL / "models" / "models_info.json", models)
        ids = [a for o in OBJS for a in ("--obj-id", str(o))]
        cli("teach", models, *ids, "--no-progress", quiet=True)
    return models


def _chosen_sources(frame_dir: Path) -> dict[int, str]:
    """``obj_id -> "sift+oriented_points (3 SIFT matches)"``: the sources each object's
    estimate used (its mixture meta ``sources``, pipeline/source_choice.py)."""
    out = {}
    for f in sorted(frame_dir.glob("obj_*.mixture.json")):
        meta = json.loads(f.read_text()).get("meta", {})
        src = meta.get("sources") or {}
        n = src.get("n_sift")
        out[int(meta.get("obj_id", 0))] = ("+".join(src.get("chosen", [])) or "none") + (
            f" ({n} SIFT matches)" if n is not None else ""
        )
    return out


def table(out: Path, variant: str) -> list[str]:
    rows = list(csv.DictReader(open(out / "evaluation.csv")))
    summary = json.loads((out / "summary.json").read_text())
    frame = next((out / "frames").glob("*/done.json"))
    done = json.loads(frame.read_text())
    n_obj = max(len(OBJS), 1)
    lines = [f"### variant {variant}: {VARIANTS[variant].strip()!r}",
             f"frame time {done.get('time_s', float('nan')):.1f} s "
             f"(features {done.get('features_s', float('nan')):.1f} s, reasoning "
             f"{done.get('reasoning_s', float('nan')):.1f} s) = "
             f"{done.get('time_s', float('nan')) / n_obj:.1f} s per object", "",
             "| obj | method | rot err (sym) deg | t err mm | MSSD mm | MSSD/d | MSPD px | "
             "< 0.1 d | s | sources |", "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    chosen = _chosen_sources(frame.parent)
    counts: dict[str, int] = {}
    for r in sorted(rows, key=lambda r: (int(r["obj_id"]), r["method"] != "mpgpose",
                                         r["method"])):  # fmt: skip
        o = int(r["obj_id"])
        if not int(r["estimated"]):
            lines.append(
                f"| {o} {NAMES[o]} | {r['method']} | - | - | - | - | - | no | - | "
                f"{chosen.get(o, '') if r['method'] == 'mpgpose' else ''} |"
            )
            continue
        m = float(r["mssd_mm"]) / float(r["diameter_mm"])
        ok = int(r["correct_mssd_0.1d"])
        counts[r["method"]] = counts.get(r["method"], 0) + ok
        lines.append(
            f"| {o} {NAMES[o]} | {r['method']} | {float(r['rot_err_sym_deg']):.2f} | "
            f"{float(r['trans_err_mm']):.1f} | {float(r['mssd_mm']):.1f} | {m:.3f} | "
            f"{float(r['mspd_px']):.1f} | {'yes' if ok else 'no'} | {float(r['time_s']):.2f} | "
            f"{chosen.get(o, '') if r['method'] == 'mpgpose' else ''} |"
        )
    lines += ["", "within MSSD 0.1 d: " + ", ".join(f"{k} {v}/{len(OBJS)}"
                                                  for k, v in sorted(counts.items()))]  # fmt: skip
    lines.append(f"mode weight median {summary.get('mode_weight', {}).get('median', 'n/a')}")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "bench_lmo")
    ap.add_argument("--variants", default="default,op,op_nocheck,sift_op,sift")
    ap.add_argument("--text", type=Path, default=ROOT / "benchmarks" / "realdata_lmo_latest.txt",
                    help="where the table is written as well")  # fmt: skip
    args = ap.parse_args()
    if not REAL.is_dir():
        sys.exit(f"{REAL} is absent")
    args.work.mkdir(parents=True, exist_ok=True)
    models = teach(args.work)
    scene = REAL / "test" / "000002"
    text = [f"# LM-O scene 2 image 3, eight objects, --gt-boxes ({time.strftime('%Y-%m-%d')}, "
            f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the start)", "",
            "Commands (WORK = " + str(args.work) + "):",
            f"  mpgpose teach WORK/models {' '.join(f'--obj-id {o}' for o in OBJS)}",
            f"  mpgpose estimate {scene} --model WORK/models --gt-boxes --out WORK/VARIANT "
            "--config WORK/VARIANT.yaml",
            f"  mpgpose evaluate WORK/VARIANT --dataset {scene} --models WORK/models --seed 0",
            ""]  # fmt: skip
    for v in args.variants.split(","):
        cfg = args.work / f"{v}.yaml"
        cfg.write_text(VARIANTS[v])
        out = args.work / v
        shutil.rmtree(out, ignore_errors=True)
        cli("estimate", scene, "--model", models, "--gt-boxes", "--out", out, "--config", cfg,
            "--no-progress", quiet=True)  # fmt: skip
        cli("evaluate", out, "--dataset", scene, "--models", models, "--seed", 0, quiet=True)
        text += table(out, v) + [""]
    body = "\n".join(text)
    print(body)
    args.text.write_text(body + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
