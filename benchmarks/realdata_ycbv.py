"""Real-data benchmark: YCB-V train_real (6 frames, 26 instances) and LM-O, GT visible boxes.

Run: ``.venv/bin/python benchmarks/realdata_ycbv.py [--work out/bench_ycbv] [--variants op,sift_op]
[--datasets ycbv,lmo] [--force]`` (needs ``../shared/realdata``; output also written to
``benchmarks/realdata_ycbv_latest.txt``). Finished runs in WORK are reused (``estimate``
resumes) when they ran the variant's current overlay; ``--force`` recomputes them.

A **variant** is a configuration overlay for ``mpgpose estimate --config`` plus how its models
are taught (``mpgpose teach MODELS --views 0 --no-edges`` always: the meshes carry no texture, so
renders give SIFT nothing):

- ``op``: ``features: [oriented_points]``; no data from the frames (the issue's 10/26 baseline).
- ``sift_op``: ``features: [sift, oriented_points]`` with SIFT taught from the real frames of the
  *other* scenes (``teach --images``), leave-one-scene-out: scene ``s`` is estimated with models
  taught from the scenes ``!= s``. A scene is one video, so its frames 1 and 20 (near-duplicates
  at 30 fps) are always held out together. LM-O has no other real frame of its objects: there
  ``sift_op`` has no taught SIFT and is not run.
- ``op_nostore``: ``op`` with models taught ``--no-shape-features``: every estimate process
  builds the shape features from the meshes (the time before they were stored). Run on LM-O
  only (the timing figure); a section's summary line says whether its models had them stored.
- ``sift_op_insample``: ``sift_op`` taught from *all* frames, the estimated ones included: an
  upper bound of what taught SIFT can add, not a result (not run by default).
- ``sift_op_otherframe``: each frame estimated with SIFT taught (``--min-obs 1``) from the
  *other* frame of its video only (1 <-> 20): what texture known from another view gives, as a
  textured mesh would; optimistic (the two frames are 0.6 s apart), not a result.
- ``op_calibrated``: ``op`` with ``mpgpose calibrate``'s overlay
  (``configs/calibrated/kinect_rgbd.yaml``, fitted on these frames): in-sample, not a result; the
  leave-one-scene-out coverage is in docs/calibrate.md.
- ``op_calibrated_notwins``, ``op_notwins``: ``op_calibrated`` and ``op`` with
  ``twins: {enabled: false}``: without the twins step (pipeline/twins.py), for a comparison on
  the same code.
- ``auto_otherframe``: the default configuration (``features: auto``, appearance check and
  twins step on) with SIFT taught as in ``sift_op_otherframe`` (``--min-obs 1``, the video's
  other frame). **Texture known**: optimistic, not a held-out result (the teaching frame is
  0.6 s from the estimated one). On LM-O (no other real frame) the models have no SIFT, so
  auto runs oriented points there.
- ``auto_otherframe_loso``: ``auto_otherframe`` with, for each held-out scene, the overlay
  ``mpgpose calibrate`` fitted without that scene (its ``--report`` JSON, option
  ``--loso-report``; the calibration's datasets are the six one-frame YCB-V scenes, each with
  its other-frame models, folded by video with ``--fold``, and LM-O: docs/calibrate.md).
  The noise fit is held out; the texture is still known (the teaching frame is the other
  frame of the held-out video).

For each dataset and variant: ``mpgpose estimate SCENE --model MODELS --gt-boxes --config C``,
``mpgpose evaluate OUT --dataset SCENE --models MODELS --seed 0 --min-visib 0``, and a
per-object table: rotation error (symmetry-aware), translation error, MSSD / diameter, within
0.1 d, GT inside the posterior's 90 % highest-density region (coverage, `mpgpose evaluate`),
seconds per object (the frame's time / its objects); summary lines (recall, coverage).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from bench_common import ROOT, cli

REAL = ROOT.parent / "shared" / "realdata"
YCBV = REAL / "ycbv_train_real"
LMO = REAL / "lmo_test_000002_im000003"
YCBV_SCENES = ["000000", "000001", "000002"]
NAMES = {
    "ycbv": {1: "master_chef_can", 2: "cracker_box", 3: "sugar_box", 5: "mustard_bottle",
             7: "pudding_box", 8: "gelatin_box", 9: "potted_meat_can", 10: "banana",
             14: "mug", 16: "wood_block", 18: "large_marker", 21: "foam_brick"},
    "lmo": {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue",
            12: "holepuncher"},
}  # fmt: skip
CALIBRATED = ROOT / "configs" / "calibrated" / "kinect_rgbd.yaml"


def overlay_body(path: Path) -> str:
    """A configuration file's settings without its comment lines (the header of a calibrated
    overlay is long; the variant's title shows the settings)."""
    lines = path.read_text().splitlines(keepends=True)
    return "".join(ln for ln in lines if ln.strip() and not ln.lstrip().startswith("#"))


NO_TWINS = "twins: {enabled: false}\n"
# variants without taught SIFT give the appearance check (pipeline/appearance_check.py) nothing
# to look for; off, it cannot fail there (2026-12-21: NaN weights on YCB-V scene 2 image 1 with
# no taught feature, "mixture has no positive weight")
NO_APPEARANCE = "appearance: {enabled: false}\n"

#: name -> (estimate overlay, which real frames SIFT is taught from: none | other | all,
#: shape features stored with the taught model)
VARIANTS = {
    "op": ("features: [oriented_points]\n", "none", True),
    "op_nostore": ("features: [oriented_points]\n", "none", False),
    "sift_op": ("features: [sift, oriented_points]\n", "other", True),
    "sift_op_insample": ("features: [sift, oriented_points]\n", "all", True),
    "sift_op_otherframe": ("features: [sift, oriented_points]\n", "otherframe", True),
    # mpgpose calibrate's overlay, fitted on these same frames: in-sample (its
    # leave-one-scene-out figures are in docs/calibrate.md)
    "op_calibrated": (overlay_body(CALIBRATED) + NO_APPEARANCE, "none", True),
    # the same without the twins step (pipeline/twins.py): what the twins change, same tree
    "op_calibrated_notwins": (overlay_body(CALIBRATED) + NO_APPEARANCE + NO_TWINS, "none", True),
    "op_notwins": ("features: [oriented_points]\n" + NO_APPEARANCE + NO_TWINS, "none", True),
    # the default configuration (features: auto) with texture known from the other frame
    "auto_otherframe": ("{}\n", "otherframe", True),
    # the same with the calibrate overlay fitted without the held-out scene (LOSO)
    "auto_otherframe_loso": ("{}\n", "otherframe", True),
}
#: variants whose overlay is the base one plus the settings ``mpgpose calibrate --report``
#: fitted without the held-out scene (its ``rows``: fold label -> settings)
LOSO_VARIANTS = {"auto_otherframe_loso"}
LOSO_REPORT = ROOT / "configs" / "calibrated" / "kinect_rgbd_textured.loso.json"
#: calibrate's fold label of each dataset's scene (``--fold ycbv`` / ``--fold lmo``)
FOLDS = {"ycbv": "ycbv/{}", "lmo": "lmo/{}"}
TEACH_ARGS = ("--views", 0, "--no-edges", "--no-progress")


def scene_objects(scene: Path) -> list[int]:
    """Object ids of a BOP scene's ``scene_gt.json`` (sorted, unique)."""
    gt = json.loads((scene / "scene_gt.json").read_text())
    return sorted({int(g["obj_id"]) for im in gt.values() for g in im})


def one_frame_scene(src: Path, dst: Path, im: int) -> Path:
    """``dst`` (a folder named like ``src``, so the scene id stays): ``src`` with image ``im``
    only (rgb, depth and the three JSON files)."""
    if (dst / "scene_gt.json").is_file():
        return dst
    for sub in ("rgb", "depth"):
        (dst / sub).mkdir(parents=True, exist_ok=True)
        shutil.copy(src / sub / f"{im:06d}.png", dst / sub)
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        d = json.loads((src / name).read_text())
        (dst / name).write_text(json.dumps({str(im): d[str(im)]}))
    return dst


def teach(
    models: Path, src: Path, objs: list[int], images: list[Path], store: bool,
    extra: tuple = (),
) -> Path:  # fmt: skip
    """``models`` with links to ``src``'s meshes of ``objs``, taught from ``images`` (once);
    ``store``: with shape features."""
    if all((models / "taught" / f"obj_{o:06d}" / "features.json").is_file() for o in objs):
        return models
    models.mkdir(parents=True, exist_ok=True)
    for o in objs:
        link = models / f"obj_{o:06d}.ply"
        if not link.exists():
            link.symlink_to(src / f"obj_{o:06d}.ply")
    shutil.copy(src / "models_info.json", models)
    ids = [a for o in objs for a in ("--obj-id", o)]
    imgs = [a for d in images for a in ("--images", d)]
    extra = (*extra, *(() if store else ("--no-shape-features",)))
    cli("teach", models, *ids, *imgs, *TEACH_ARGS, *extra, quiet=True)
    return models


def loso_overlay(variant: str, fold: str, report: Path) -> tuple[str, str]:
    """The overlay of ``variant`` for held-out ``fold`` (``ycbv/0``): the base overlay with the
    settings calibrate fitted without that fold, and a file-name suffix."""
    sys.path.insert(0, str(ROOT))
    import yaml

    from mpgpose.pipeline.calibrate import overlay_mapping

    rows = {r["label"]: r for r in json.loads(report.read_text())["rows"]}
    if fold not in rows:
        sys.exit(f"{report}: no leave-one-scene-out row {fold!r} (have {sorted(rows)})")
    base = yaml.safe_load(VARIANTS[variant][0]) or {}
    body = overlay_mapping(base, rows[fold]["settings"])
    text = f"# {report.name}: fitted without {fold}\n" + yaml.safe_dump(
        body, sort_keys=False, default_flow_style=None)  # fmt: skip
    return text, "_" + fold.replace("/", "_")


def run_one(work: Path, variant: str, scene: Path, models: Path, force: bool,
            overlay: tuple[str, str] | None = None) -> Path:  # fmt: skip
    """Estimate + evaluate ``scene`` with ``models`` under ``variant`` (``overlay``: its text
    and a file-name suffix, for per-scene overlays); the output folder."""
    text, suffix = overlay if overlay is not None else (VARIANTS[variant][0], "")
    cfg = work / f"{variant}{suffix}.yaml"
    cfg.write_text(text)
    out = work / "runs" / variant / models.name / scene.name
    # a finished run is reused only if it ran this variant's overlay (a variant that reads a
    # file, op_calibrated, changes when the file does)
    ran = out / "bench_config.yaml"
    stale = not ran.is_file() or ran.read_text() != cfg.read_text()
    if force or stale:
        shutil.rmtree(out, ignore_errors=True)
    if not (out / "evaluation.csv").is_file():
        # other work changes the tree while the benchmark runs: record what each run ran on
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "status", "--short", "mpgpose"], cwd=ROOT, text=True,
                               capture_output=True).stdout.count("\n")  # fmt: skip
        stamp = f"{head} ({dirty} changed files under mpgpose/), {time.strftime('%H:%M')}"
        cli("estimate", scene, "--model", models, "--gt-boxes", "--out", out, "--config", cfg,
            "--no-progress", quiet=True)  # fmt: skip
        cli("evaluate", out, "--dataset", scene, "--models", models, "--seed", 0,
            "--min-visib", 0, "--quiet", quiet=True)  # fmt: skip
        if not (out / "bench_code.txt").is_file():  # kept when only evaluate was redone
            (out / "bench_code.txt").write_text(stamp + "\n")
        ran.write_text(cfg.read_text())
    return out


def _overlay(variant: str, dataset: str, scene: Path, report: Path):
    if variant not in LOSO_VARIANTS:
        return None
    return loso_overlay(variant, FOLDS[dataset].format(int(scene.name)), report)


def runs_for(work: Path, variant: str, dataset: str, force: bool,
             report: Path = LOSO_REPORT) -> list[Path]:  # fmt: skip
    """The estimate outputs of one variant on one dataset (one per held-out scene)."""
    _, mode, store = VARIANTS[variant]
    suffix = "" if store else "_nostore"
    if dataset == "lmo":
        scene = LMO / "test" / "000002"
        models = teach(work / "models" / f"lmo_op{suffix}", LMO / "models", scene_objects(scene),
                       [], store)  # fmt: skip
        return [run_one(work, variant, scene, models, force,
                        _overlay(variant, dataset, scene, report))]  # fmt: skip
    if mode == "otherframe":
        return otherframe_runs(work, variant, force, report)
    outs = []
    for s in YCBV_SCENES:
        scene = YCBV / "train_real" / s
        others = [YCBV / "train_real" / o for o in YCBV_SCENES if o != s]
        images = {"none": [], "other": others, "all": [scene, *others]}[mode]
        name = {"none": "ycbv_op", "other": f"ycbv_without_{s}", "all": "ycbv_all"}[mode] + suffix
        # every object of the dataset in one folder when the teaching does not depend on s
        objs = scene_objects(scene) if mode == "other" else sorted(NAMES["ycbv"])
        models = teach(work / "models" / name, YCBV / "models", objs, images, store)
        outs.append(run_one(work, variant, scene, models, force))
    return outs


def otherframe_runs(work: Path, variant: str, force: bool, report: Path = LOSO_REPORT) -> list:
    """The ``*_otherframe*`` variants: each YCB-V frame, SIFT taught from its video's other
    one."""
    outs = []
    for s in YCBV_SCENES:
        full = YCBV / "train_real" / s
        ims = sorted(int(k) for k in json.loads((full / "scene_gt.json").read_text()))
        for im in ims:
            (other,) = [i for i in ims if i != im]
            test = one_frame_scene(full, work / "frames" / f"im{im:06d}" / s, im)
            ref = one_frame_scene(full, work / "frames" / f"im{other:06d}" / s, other)
            models = teach(work / "models" / f"ycbv_{s}_from_im{other:06d}", YCBV / "models",
                           scene_objects(full), [ref], True, ("--min-obs", 1))  # fmt: skip
            outs.append(run_one(work, variant, test, models, force,
                                _overlay(variant, "ycbv", full, report)))  # fmt: skip
    return outs


def error_rotations(out: Path, scene: Path) -> dict[tuple[int, int, int], str]:
    """(scene_id, im_id, obj_id) -> the mode's rotation error as ``angle° about axis``.

    ``R_gt^T R_est`` in the object frame (no symmetry applied): a shape twin shows as ~180°
    (or 90°) about one of the object's axes.
    """
    import numpy as np

    gt = json.loads((scene / "scene_gt.json").read_text())
    res = {}
    with open(out / "results.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            im, o = int(r["im_id"]), int(r["obj_id"])
            g = next((g for g in gt.get(str(im), []) if int(g["obj_id"]) == o), None)
            if g is None:
                continue
            Rg = np.array(g["cam_R_m2c"], float).reshape(3, 3)
            Re = np.array(r["R"].split(), float).reshape(3, 3)
            D = Rg.T @ Re
            ang = np.degrees(np.arccos(np.clip((np.trace(D) - 1) / 2, -1, 1)))
            w, V = np.linalg.eigh(D + D.T)  # the axis: eigenvector of eigenvalue 2
            ax = V[:, np.argmax(w)]
            ax = ax * np.sign(ax[np.argmax(np.abs(ax))])
            res[(int(r["scene_id"]), im, o)] = f"{ang:.0f}° ({ax[0]:.2f}, {ax[1]:.2f}, {ax[2]:.2f})"
    return res


def _f(r: dict, k: str, fmt: str) -> str:
    v = r.get(k)
    return "-" if v in (None, "", "nan") else format(float(v), fmt)


def table(outs: list[Path], dataset: str, variant: str) -> tuple[list[str], dict]:
    """Markdown rows (mpgpose only) and the counts over ``outs``' evaluation.csv."""
    lines = ["| scene/im | obj | rot err (sym) deg | t err mm | MSSD/d | < 0.1 d | in 90 % | "
             "s/obj | R_gt^T R_est (obj axis) |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    n = ok = cov = n_cov = 0
    per_obj: dict[int, list[int]] = {}
    # scene id -> [instances, within 0.1 d, GT in the 50 / 90 / 95 % region]
    per_scene: dict[int, list[int]] = {}
    stored, stamps = set(), []
    for out in outs:
        sp = out / "bench_code.txt"
        stamps.append(sp.read_text().strip() if sp.is_file() else "not recorded")
        fp = json.loads((out / "fingerprint.json").read_text())
        errs = error_rotations(out, Path(fp["input"]["dataset"]))
        stored.add(any(k.endswith("shape_features.npz") for k in fp["models"]))
        with open(out / "evaluation.csv", newline="") as fh:
            rows = [r for r in csv.DictReader(fh) if r["method"] == "mpgpose"]
        per_im: dict[tuple[int, int], int] = {}
        for r in rows:  # time_s is the whole image's: shared by its objects
            per_im[(int(r["scene_id"]), int(r["im_id"]))] = (
                per_im.get((int(r["scene_id"]), int(r["im_id"])), 0) + 1
            )
        for r in sorted(rows, key=lambda r: (int(r["im_id"]), int(r["obj_id"]))):
            o, key = int(r["obj_id"]), (int(r["scene_id"]), int(r["im_id"]))
            n += 1
            est = int(r["estimated"])
            good = est and int(r["correct_mssd_0.1d"])
            inside = r.get("hdr_90") in ("True", "true", "1")
            ok += bool(good)
            cov += inside
            n_cov += r.get("hdr_90") not in (None, "")
            per_obj.setdefault(o, [0, 0])[0] += bool(good)
            per_obj[o][1] += 1
            sc = per_scene.setdefault(key[0], [0] * 5)
            hits = [r.get(f"hdr_{a}") in ("True", "true", "1") for a in (50, 90, 95)]
            for j, x in enumerate([1, bool(good), *hits]):
                sc[j] += int(x)
            t, k = float(r["time_s"] or "nan"), per_im[key]
            md = float(r["mssd_mm"]) / float(r["diameter_mm"]) if est else float("nan")
            lines.append(
                f"| {key[0]}/{key[1]} | {o} {NAMES[dataset].get(o, '')} | "
                f"{_f(r, 'rot_err_sym_deg', '.1f')} | {_f(r, 'trans_err_mm', '.1f')} | "
                f"{md:.3f} | {'yes' if good else 'no'} | {'yes' if inside else 'no'} | "
                f"{t / max(k, 1):.2f} | {errs.get((*key, o), '-')} |"
            )
    return lines, {"n": n, "recall": ok, "coverage": cov, "n_mixtures": n_cov,
                   "per_obj": per_obj, "per_scene": per_scene, "stored": stored,
                   "code": stamps}  # fmt: skip


def scene_lines(per_scene: dict) -> list[str]:
    """Per-scene and total counts: recall and coverage at 50 / 90 / 95 %."""
    lines = ["| scene | n | recall | in 50 % | in 90 % | in 95 % |", "|---|---|---|---|---|---|"]
    tot = [0] * 5
    for sid, c in sorted(per_scene.items()):
        lines.append(f"| {sid} | " + " | ".join(str(x) for x in c) + " |")
        tot = [a + b for a, b in zip(tot, c, strict=True)]
    n = max(tot[0], 1)
    lines.append("| all | " + f"{tot[0]} | " + " | ".join(f"{x} ({x / n:.2f})" for x in tot[1:])
                 + " |")  # fmt: skip
    return lines


def shape_feature_timing(models: Path, objs: list[int]) -> list[str]:
    """Seconds to build each object's shape features from the mesh vs. to load the stored file,
    in this one process (the ratio is what holds on a loaded machine)."""
    sys.path.insert(0, str(ROOT))
    from mpgpose.objects import shape_features as sfm
    from mpgpose.objects.model import load_model

    lines = ["| obj | build s | load s | ratio |", "|---|---|---|---|"]
    tb = tl = 0.0
    for o in objs:
        m = load_model(models, obj_id=o)
        d, digest = float(m.info.diameter), sfm.mesh_digest(m.mesh)
        t0 = time.perf_counter()
        sfm.build_shape_features(m.mesh, d, sfm.DEFAULT_PARAMS)
        t1 = time.perf_counter()
        got = sfm.load_shape_features(m.taught_dir / sfm.FILE_NAME, sfm.DEFAULT_PARAMS, d, digest)
        t2 = time.perf_counter()
        assert got is not None, f"no matching stored shape features for object {o}"
        tb, tl = tb + t1 - t0, tl + t2 - t1
        lines.append(f"| {o} | {t1 - t0:.2f} | {t2 - t1:.3f} | {(t1 - t0) / (t2 - t1):.0f} |")
    return lines + [f"| all | {tb:.2f} | {tl:.3f} | {tb / tl:.0f} |"]


def report(work: Path, variants: list[str], datasets: list[str], force: bool,
           report_path: Path = LOSO_REPORT) -> list[str]:  # fmt: skip
    """The benchmark's text: one section per (dataset, variant), then the summary lines."""
    text, summary = [], []
    for ds in datasets:
        for v in variants:
            # auto_* variants run on LM-O with its untaught models (auto: oriented points)
            if ds == "lmo" and VARIANTS[v][1] != "none" and not v.startswith("auto_"):
                summary.append(f"{ds:5s} {v:18s} not run (no other real frames of these objects)")
                continue
            if ds == "ycbv" and v == "op_nostore":
                continue
            t0 = time.perf_counter()
            outs = runs_for(work, v, ds, force, report_path)
            lines, c = table(outs, ds, v)
            n = max(c["n"], 1)
            line = (f"{ds:5s} {v:18s} recall {c['recall']}/{c['n']} ({c['recall'] / n:.2f}), "
                    f"coverage (GT in 90 %) {c['coverage']}/{c['n']} "
                    f"({c['coverage'] / n:.2f})")  # fmt: skip
            c50, c95 = (sum(x[j] for x in c["per_scene"].values()) for j in (2, 4))
            line += f", in 50 % {c50}, in 95 % {c95}"
            summary.append(line)
            by_obj = ", ".join(f"{o}: {a}/{b}" for o, (a, b) in sorted(c["per_obj"].items()))
            st = {frozenset([True]): "yes", frozenset([False]): "no"}.get(
                frozenset(c["stored"]), "some runs"
            )
            line += f"; shape features stored: {st}"
            code = "code (commit, per run): " + "; ".join(c["code"])
            text += [f"### {ds}, variant {v}: {VARIANTS[v][0].strip()!r}, SIFT taught from "
                     f"{VARIANTS[v][1]} real frames ({time.perf_counter() - t0:.0f} s incl. "
                     "teaching)", "", *lines, "", line, f"per object (within 0.1 d): {by_obj}",
                     code, "", *scene_lines(c["per_scene"]), ""]  # fmt: skip
            if v in LOSO_VARIANTS:
                text.append(f"overlays: per held-out scene from {report_path} (its settings "
                            "fitted without that scene)\n")  # fmt: skip
    if "lmo" in datasets:
        objs = scene_objects(LMO / "test" / "000002")
        text += ["### Shape features of the LM-O models: built from the mesh vs. loaded from "
                 "shape_features.npz (one process)", "",
                 *shape_feature_timing(work / "models" / "lmo_op", objs), ""]  # fmt: skip
    return text + ["## Summary", "", *summary]


def _tail_log_density(comp, table, rt: tuple, eps: float, k: float):
    """``log p̄(T_gt)`` per instance under the heavy-tailed shared error: the posterior's
    components convolved with ``N(rt)`` (weight ``1 - eps``) and with ``N(k rt)`` (``eps``);
    ``comp``: the TwinTable without its uniform part."""
    import numpy as np

    c1, c2 = comp.log_density(*rt), comp.log_density(k * rt[0], k * rt[1])
    u = table.uniform - table.log_s
    return np.logaddexp(np.logaddexp(np.log1p(-eps) + c1, np.log(eps) + c2), u)


def _fit_tail(comp, table, rt: tuple, mask) -> tuple[float, float, float]:
    """``(eps, k, scale)`` maximizing the summed log density over ``mask``: the fitted shared
    error ``rt`` times ``scale``, a fraction ``eps`` of it ``k`` times wider."""
    import math

    import numpy as np
    from scipy.optimize import minimize

    def unpack(x):
        return 1 / (1 + math.exp(-x[0])), 1 + math.exp(x[1]), math.exp(x[2])

    def neg(x):
        eps, k, sc = unpack(x)
        v = np.sum(_tail_log_density(comp, table, (rt[0] * sc, rt[1] * sc), eps, k)[mask])
        return -v if np.isfinite(v) else 1e300

    x0 = min(([a, b, 0.0] for a in (-3, -2, -1) for b in (0.5, 1.5, 2.5)), key=neg)
    return unpack(minimize(neg, x0, method="Nelder-Mead", options={"maxiter": 600}).x)


def _tail_mixture(post, rt_i: tuple, eps: float, k: float):
    """One posterior with the heavy-tailed shared error (two copies of its components)."""
    import math

    import numpy as np

    from mpgpose.mpg.mixture import MPG
    from mpgpose.pipeline.estimator import add_shared_error

    if len(post) == 0:
        return post
    a = add_shared_error(post, *rt_i)
    b = add_shared_error(post, k * rt_i[0], k * rt_i[1])
    return MPG(np.concatenate([a.tangent, b.tangent]), np.concatenate([a.mean, b.mean]),
               np.concatenate([a.cov, b.cov]),
               np.concatenate([a.log_weight + math.log1p(-eps), b.log_weight + math.log(eps)]),
               post.uniform_log_weight, post.box, {})  # fmt: skip


def tail_analysis(posteriors: Path) -> list[str]:
    """What a heavier-tailed shared error would give, held out (docs/calibrate.md): on the
    posteriors ``mpgpose calibrate --posteriors`` cached, for each fold: (A) calibrate's own
    leave-one-scene-out fit (grid point and shared errors fitted without the fold), (B) A's
    posteriors with the shared error a two-scale mixture, ``(1 - eps) N(s σ) + eps N(k s σ)``
    with ``eps, k, s`` fitted without the fold too; coverage of the fold's GTs (1000 exact
    samples, seed ``(0, i)``) and mean log density. Also A at each grid point (no selection)."""
    import pickle

    import numpy as np

    sys.path.insert(0, str(ROOT))
    from mpgpose.mpg.scoring import hdr_coverage
    from mpgpose.pipeline import calibrate as C
    from mpgpose.pipeline.config import EstimateConfig

    doc = pickle.loads(posteriors.read_bytes())
    insts, key = doc["instances"], doc["key"]
    base = EstimateConfig(**key["config"])
    grid = C.Grid(tuple(key["grid"]), key["grid"])
    tables = {p: C.TwinTable(insts, p) for p in grid.points()}
    scenes = np.array([i.scene for i in insts])

    def cover(m, i):
        g = insts[i]
        return hdr_coverage(m, g.q_gt, g.t_gt, C.LEVELS, 1000, np.random.default_rng([0, i]),
                            g.R_sym, g.t_sym)[0][0]  # fmt: skip

    out = [
        f"posteriors: {posteriors} ({len(insts)} instances, grid {key['grid']})",
        "",
        "| held-out fold | n | A: in 50/90/95 % | A mean log p | B: in 50/90/95 % | "
        "B mean log p | B fit (eps, k, s) | A grid point |",
        "|---|---|---|---|---|---|---|---|",
    ]
    per_point: dict = {}  # (grid point, dataset) -> held-out counts in 50/90/95 %
    tot = {}
    for h in sorted(set(scenes)):
        mask, idx = scenes != h, np.nonzero(scenes == h)[0]
        p, cfg, _ = C.select(insts, tables, base, grid, mask)
        rt = C.effective_shared(insts, p, cfg)
        comp = C.TwinTable(insts, p)
        comp.uniform = np.full(len(insts), -np.inf)
        eps, k, sc = _fit_tail(comp, tables[p], rt, mask)
        ld_a = tables[p].log_density(*rt)[idx]
        ld_b = _tail_log_density(comp, tables[p], (rt[0] * sc, rt[1] * sc), eps, k)[idx]
        a = np.array([cover(C.with_shared_error(insts[i], p, cfg), i) for i in idx])
        b = np.array([cover(_tail_mixture(insts[i].posteriors[p],
                                          (rt[0][i] * sc, rt[1][i] * sc), eps, k), i)
                      for i in idx])  # fmt: skip
        ds = h.split("/")[0]
        for q in grid.points():
            cq, _ = C.fit_point(insts, tables[q], q, grid.config(base, q), mask)
            got = np.array([cover(C.with_shared_error(insts[i], q, cq), i) for i in idx])
            per_point[(q, ds)] = per_point.get((q, ds), np.zeros(3)) + got.sum(0)
        t = tot.setdefault(ds, [0, np.zeros(3), np.zeros(3), 0.0, 0.0])
        t[0] += len(idx)
        t[1], t[2] = t[1] + a.sum(0), t[2] + b.sum(0)
        t[3], t[4] = t[3] + ld_a.sum(), t[4] + ld_b.sum()
        out.append(f"| {h} | {len(idx)} | {'/'.join(str(int(x)) for x in a.sum(0))} | "
                   f"{ld_a.mean():.2f} | {'/'.join(str(int(x)) for x in b.sum(0))} | "
                   f"{ld_b.mean():.2f} | {eps:.3f}, {k:.1f}, {sc:.2f} | {p} |")  # fmt: skip
    for ds, (n, a, b, la, lb) in tot.items():
        out.append(
            f"| **{ds} (all folds)** | {n} | {'/'.join(str(int(x)) for x in a)} | "
            f"{la / n:.2f} | {'/'.join(str(int(x)) for x in b)} | {lb / n:.2f} | | |"
        )
    out += ["", f"A at each grid point {grid.keys} (held out, all folds; in 50/90/95 %):"]
    out += [f"  {q} {ds}: {'/'.join(str(int(x)) for x in v)} of {tot[ds][0]}"
            for (q, ds), v in sorted(per_point.items(), key=str)]  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "bench_ycbv")
    ap.add_argument("--variants", default="op,sift_op")
    ap.add_argument("--datasets", default="ycbv,lmo")
    ap.add_argument("--force", action="store_true", help="recompute finished runs")
    ap.add_argument("--loso-report", type=Path, default=LOSO_REPORT,
                    help="mpgpose calibrate --report JSON of the *_loso variants")  # fmt: skip
    ap.add_argument("--text", type=Path, default=ROOT / "benchmarks" / "realdata_ycbv_latest.txt",
                    help="where the output is also written")  # fmt: skip
    ap.add_argument("--tail-analysis", type=Path, default=None, metavar="POSTERIORS",
                    help="only print the heavier-tailed shared error analysis of a "
                    "`mpgpose calibrate --posteriors` file")  # fmt: skip
    args = ap.parse_args()
    if args.tail_analysis is not None:
        print("\n".join(tail_analysis(args.tail_analysis)))
        return
    if not YCBV.is_dir() or not LMO.is_dir():
        sys.exit(f"{YCBV} or {LMO} is absent")
    variants, datasets = args.variants.split(","), args.datasets.split(",")
    for v in variants:
        if v not in VARIANTS:
            sys.exit(f"unknown variant {v!r} (have {sorted(VARIANTS)})")
    args.work.mkdir(parents=True, exist_ok=True)
    head = [f"# Real frames, --gt-boxes ({time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores, "
            f"load average {os.getloadavg()[0]:.1f} at the start)", "",
            "Commands (WORK = " + str(args.work) + "; MODELS = WORK/models/<name>, links to "
            "the dataset's meshes):",
            "  mpgpose teach MODELS --obj-id ... --views 0 --no-edges [--images SCENE ...]",
            "  mpgpose estimate SCENE --model MODELS --gt-boxes --out OUT --config "
            "WORK/VARIANT.yaml",
            "  mpgpose evaluate OUT --dataset SCENE --models MODELS --seed 0 --min-visib 0",
            ""]  # fmt: skip
    body = "\n".join(head + report(args.work, variants, datasets, args.force, args.loso_report))
    print(body)
    args.text.write_text(body + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
