"""``mpgpose evaluate``: score an ``estimate`` output against a BOP dataset's ground truth.

Reads the output layout of :mod:`mpgpose.io.dataset` (``OUT/status.json``, ``OUT/results.csv``,
``OUT/frames/SSSSSS_IIIIII/obj_OOOOOO.{mixture.json,matches.npz}``), the dataset's
``scene_gt.json`` / ``scene_camera.json`` / depth images, and the object models (mesh +
``models_info.json``), and produces one row per (method, GT instance) plus per-object and overall
summaries. Methods: ``mpgpose`` (the mode pose of ``results.csv``, or of the mixture's chosen
mode, :func:`mpgpose.mpg.modes.main_mode`, when ``results.csv`` has no row), and the
baselines ``pnp`` and ``kabsch_icp`` (:mod:`.baselines`) on the same matches. The full
definitions are in ``docs/evaluation.md``.

Which instances count: every GT instance, in every frame listed in ``status.json`` (done *and*
failed; without a status file, every frame folder holding ``done.json``), of every object the run
estimated (the objects named in ``status.json`` or by a mixture file / results row). An instance
without an estimate has NaN errors and counts as wrong in every recall (BOP convention). With
several instances of one object in a frame, the estimate is assigned to the instance with the
smallest MSSD.

This module computes the report; :mod:`.report_output` writes it (JSON, CSV), prints its tables
and checks it against CI thresholds.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import matrix_to_quat, quat_to_matrix
from ..io.bop import (
    image_path,
    read_depth,
    read_results_csv,
    read_scene_camera,
    read_scene_gt,
    read_scene_gt_info,
)
from ..io.dataset import RESULTS_CSV, STATUS_JSON, SUMMARY_JSON, list_scenes, object_stem
from ..io.mixture_files import load_mixture
from ..mpg.modes import main_mode
from ..mpg.scoring import COVERAGE_LEVELS, NOMINAL_LEVELS, calibration_curve, hdr_coverage, nll
from ..units import MM
from . import metrics as M
from .baselines import kabsch_icp, load_matches, pnp_ransac, sample_surface

FORMAT = "mpgpose.evaluation/1"
METHODS = ("mpgpose", "pnp", "kabsch_icp")

#: Pose-error columns of a row, summarized as mean/median over the estimated instances.
ERROR_COLUMNS = [
    "rot_err_deg",
    "rot_err_sym_deg",
    "trans_err_mm",
    "add_mm",
    "adds_mm",
    "add_or_adds_mm",
    "mssd_mm",
    "mspd_px",
]

#: Per-row columns of the CSV (and of ``report["rows"]``), in order.
ROW_COLUMNS = [
    "method",
    "scene_id",
    "im_id",
    "obj_id",
    "gt_index",
    "estimated",
    *ERROR_COLUMNS,
    "diameter_mm",
    "mspd_scale",
    "correct_mssd_0.1d",
    "time_s",
    "features_s",
    "reasoning_s",
    "nll",
    "log_density_gt",
    "hdr_mass_gt",
    "hdr_50",
    "hdr_90",
    "hdr_95",
    "n_matches",
    "n_inliers",
    "icp_source",
]


#: ``report["errors"][method][name]`` arrays (one value per GT instance, NaN = not estimated),
#: the input of :func:`mpgpose.plots.evaluation.plot_evaluation`.
_ERROR_ARRAYS = {
    "rotation_deg": "rot_err_deg",
    "translation_mm": "trans_err_mm",
    "mssd_mm": "mssd_mm",
}


# ---------------------------------------------------------------------- inputs
@dataclass
class _Model:
    obj_id: int
    points: M.ModelPoints
    R_sym: np.ndarray
    t_sym: np.ndarray
    surface: tuple[np.ndarray, np.ndarray]
    has_symmetry: bool


def _read_json(path: Path) -> dict:
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(
            f"not valid JSON: {exc.msg} at line {exc.lineno}", file=str(path)
        ) from None
    if not isinstance(d, dict):
        raise InputError("expected a JSON object at top level", file=str(path))
    return d


def _frames_of_run(out: Path) -> tuple[list[tuple[int, int, str]], set[int]]:
    """``[(scene_id, im_id, status)]`` and the object ids named in ``status.json``."""
    status_path = out / STATUS_JSON
    objs: set[int] = set()
    frames: list[tuple[int, int, str]] = []
    if status_path.is_file():
        doc = _read_json(status_path)
        lst = doc.get("frames")
        if not isinstance(lst, list):
            raise InputError("expected a list", file=str(status_path), field="frames")
        for i, f in enumerate(lst):
            try:
                frames.append((int(f["scene_id"]), int(f["im_id"]), str(f.get("status", "done"))))
                objs.update(int(o) for o in f.get("objects", []) or [])
            except (KeyError, TypeError, ValueError):
                raise InputError(
                    "needs integer scene_id and im_id", file=str(status_path), field=f"frames[{i}]"
                ) from None
        return frames, objs
    fdir = out / "frames"
    if not fdir.is_dir():
        raise InputError(
            "not an estimate output: no status.json and no frames/ folder", file=str(out)
        )
    for d in sorted(fdir.iterdir()):
        parts = d.name.split("_")
        if d.is_dir() and len(parts) == 2 and all(p.isdigit() for p in parts):
            if (d / "done.json").is_file():
                frames.append((int(parts[0]), int(parts[1]), "done"))
    return frames, objs


def infer_models_dir(out: Path, dataset: Path) -> Path | None:
    """A BOP ``models/`` folder near the dataset or named in ``summary.json``, or None."""

    def is_models(p: Path) -> bool:
        return p.is_dir() and any(p.glob("obj_*.ply"))

    cands: list[Path] = []
    sp = out / SUMMARY_JSON
    if sp.is_file():
        try:
            s = json.loads(sp.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            s = {}
        settings = s.get("settings", {}) if isinstance(s, dict) else {}
        for key in ("models", "model"):
            v = settings.get(key) if isinstance(settings, dict) else None
            if isinstance(v, str):
                p = Path(v)
                cands += [p, p.parent, p.parent.parent]  # models/, models/obj.ply, taught/obj
    d = dataset.resolve()
    cands += [d / "models", d.parent / "models", d.parent.parent / "models"]
    for p in cands:
        if is_models(p):
            return p
    return None


def _load_models(
    models_dir: Path, obj_ids: list[int], max_points: int, seed: int, max_sym_disc_step: float
) -> dict[int, _Model]:
    from ..objects.info import compute_model_info
    from ..objects.mesh import load_mesh
    from ..objects.model import find_models

    out = {}
    for src in find_models(models_dir, obj_ids):
        mesh = load_mesh(src.mesh_path, unit=src.unit)
        info = src.info or compute_model_info(mesh)
        pts = M.model_points(mesh.vertices, max_points, seed, diameter=info.diameter)
        R_sym, t_sym = M.symmetry_transformations(info, max_sym_disc_step)
        surf = sample_surface(mesh.vertices, mesh.faces, 5000, np.random.default_rng(seed))
        out[src.obj_id] = _Model(src.obj_id, pts, R_sym, t_sym, surf, len(R_sym) > 1)
    return out


def _image_width(scene_dir: Path, K: np.ndarray) -> float:
    import cv2

    for kind in ("rgb", "gray", "left"):
        d = scene_dir / kind
        if d.is_dir():
            for p in sorted(d.iterdir()):
                img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                if img is not None:
                    return float(img.shape[1])
    return float(round(2.0 * K[0, 2] + 1.0))  # principal point at the centre


# ---------------------------------------------------------------------- scoring
def _pose_errors(R, t, gt, model: _Model, K) -> dict:
    Rg, tg = gt.R_cam_obj, gt.t_cam_obj
    pts = model.points
    d = pts.diameter
    ms = M.mssd(R, t, Rg, tg, model.points.extreme, model.R_sym, model.t_sym)
    return {
        "rot_err_deg": float(M.rotation_error_deg(R, Rg)),
        "rot_err_sym_deg": M.symmetric_rotation_error_deg(R, Rg, model.R_sym),
        "trans_err_mm": float(M.translation_error(t, tg)) * MM,
        "add_mm": M.add(R, t, Rg, tg, pts.vertices) * MM,
        "adds_mm": M.adds(R, t, Rg, tg, pts.vertices, pts.tree) * MM,
        "add_or_adds_mm": M.add_or_adds(R, t, Rg, tg, pts.vertices, model.has_symmetry, pts.tree)
        * MM,
        "mssd_mm": ms * MM,
        "mspd_px": M.mspd(R, t, Rg, tg, K, model.points.extreme, model.R_sym, model.t_sym),
        "correct_mssd_0.1d": bool(ms < 0.1 * d),
        "_mssd_m": ms,
    }


def _empty_row(method, sid, iid, gt_index, obj_id, model: _Model, mspd_scale) -> dict:
    row = {c: math.nan for c in ROW_COLUMNS}
    row.update(
        method=method,
        scene_id=sid,
        im_id=iid,
        obj_id=obj_id,
        gt_index=gt_index,
        estimated=False,
        diameter_mm=model.points.diameter * MM,
        mspd_scale=mspd_scale,
    )
    row["correct_mssd_0.1d"] = False
    row["icp_source"] = ""
    for k in ("hdr_50", "hdr_90", "hdr_95"):
        row[k] = None
    return row


def _assign(method, sid, iid, obj_id, gts, model, K, mspd_scale, R, t, extra) -> list[dict]:
    """One row per GT instance of ``obj_id``; the estimate goes to the lowest-MSSD instance."""
    rows = [_empty_row(method, sid, iid, gi, obj_id, model, mspd_scale) for gi, _ in gts]
    for r in rows:
        r.update({k: v for k, v in extra.items() if k in ("features_s", "reasoning_s", "time_s")})
    if R is None or not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
        return rows
    errs = [_pose_errors(R, t, g, model, K) for _, g in gts]
    best = int(np.argmin([e["_mssd_m"] for e in errs]))
    e = errs[best]
    e.pop("_mssd_m")
    rows[best].update(e, estimated=True)
    rows[best].update(extra)
    return rows


def _mixture_mode(mix) -> tuple[np.ndarray, np.ndarray] | None:
    """``(R, t)`` of the chosen mode (:func:`mpgpose.mpg.modes.main_mode`), as ``results.csv``."""
    mode = main_mode(mix)
    return None if mode is None else (quat_to_matrix(mode.q), mode.t.copy())


def _check_run_matches_dataset(frames, run_objs: set, scenes: dict, dataset: Path) -> None:
    """Raise :class:`InputError` unless some GT instance of ``dataset`` is an object of the run
    in one of its frames: evaluating against the wrong dataset would otherwise print a table
    of zeros as if the estimates had all missed."""
    gts: dict[int, dict] = {}
    shown: set[int] = set()
    n_in = 0
    for sid, iid, _ in frames:
        if sid not in scenes:
            continue
        if sid not in gts:
            gts[sid] = read_scene_gt(scenes[sid] / "scene_gt.json")
        ids = {g.obj_id for g in gts[sid].get(iid, [])}
        n_in += iid in gts[sid]
        if ids & run_objs:
            return
        shown |= ids
    raise InputError(
        f"no ground-truth instance matches the run (wrong --dataset?): {n_in} of its "
        f"{len(frames)} frames have GT here, showing objects {sorted(shown)}; the run estimated "
        f"objects {sorted(run_objs)}",
        file=str(dataset),
        field="--dataset",
    )


@dataclass
class _Scene:
    """One dataset scene's files, read once: cameras, GT, GT info and the image width (px)."""

    path: Path
    cams: dict
    gt: dict
    info: dict
    width: float

    @classmethod
    def read(cls, sdir: Path) -> _Scene:
        cams = read_scene_camera(sdir / "scene_camera.json")
        gt = read_scene_gt(sdir / "scene_gt.json")
        info_path = sdir / "scene_gt_info.json"
        info = read_scene_gt_info(info_path) if info_path.is_file() else {}
        first = cams[min(cams)].K if cams else np.eye(3)
        return cls(sdir, cams, gt, info, _image_width(sdir, first))


@dataclass
class _Frame:
    """One frame under evaluation: its scene, intrinsics and (loaded on first use) depth."""

    sid: int
    iid: int
    scene: _Scene
    K: np.ndarray
    mspd_scale: float
    _depth: np.ndarray | None = None
    _depth_loaded: bool = False

    def depth(self) -> np.ndarray | None:
        """The frame's depth image (metres), ``None`` without one; read once, when needed."""
        if not self._depth_loaded:
            self._depth_loaded = True
            dp = image_path(self.scene.path, "depth", self.iid)
            if dp.is_file():
                self._depth = read_depth(dp, self.scene.cams[self.iid].depth_scale)
        return self._depth

    def targets(self, oid: int, min_visib: float) -> list[tuple[int, object]]:
        """``[(index in scene_gt, GtPose)]`` of object ``oid`` visible at least ``min_visib``."""
        visib = [float(e.get("visib_fract", 1.0)) for e in self.scene.info.get(self.iid, [])]
        return [(gi, g) for gi, g in enumerate(self.scene.gt[self.iid]) if g.obj_id == oid
                and (gi >= len(visib) or visib[gi] >= min_visib)]  # fmt: skip


@dataclass
class _Evaluation:
    """The settings of one :func:`evaluate_run` and what it reads once (models, results.csv)."""

    out: Path
    results: dict
    objects: list[int]
    models: dict[int, _Model]
    methods: list[str]
    n_samples: int
    seed: int
    min_visib: float


def _run_objects(out: Path, frames, status_objs: set[int], results: dict) -> set[int]:
    """Objects the run estimated: named in status.json, results.csv or by a mixture file."""
    run_objs = set(status_objs) | {k[2] for k in results}
    for sid, iid, _ in frames:
        fd = object_stem(out, sid, iid, 0).parent
        if fd.is_dir():
            for p in fd.glob("obj_*.mixture.json"):
                run_objs.add(int(p.name[4:10]))
    if not run_objs:
        raise InputError(
            "the run names no objects (status.json objects, mixtures, results.csv)", file=str(out)
        )
    return run_objs


def _read_run(out: Path, dataset: Path, models, n_samples: int):
    """Check and read what an evaluation needs before scoring anything.

    Returns ``(frames, results, objects, scenes, models_dir)``: the run's frames
    ``[(scene_id, im_id, status)]``, its results.csv rows, the sorted object ids, the dataset's
    scene folders ``{scene_id: path}`` and the models folder.
    """
    if not out.is_dir():
        raise InputError("estimate output folder not found", file=str(out))
    if n_samples < 10:
        raise InputError(f"need at least 10 samples, got {n_samples}", field="--samples")
    frames, status_objs = _frames_of_run(out)
    if not frames:
        raise InputError(
            "no frames to evaluate (status.json lists none, no done.json found)", file=str(out)
        )
    results = read_results_csv(out / RESULTS_CSV) if (out / RESULTS_CSV).is_file() else {}
    run_objs = _run_objects(out, frames, status_objs, results)
    scenes = {s.scene_id: s.path for s in list_scenes(dataset)}
    _check_run_matches_dataset(frames, run_objs, scenes, dataset)
    models_dir = Path(models) if models is not None else infer_models_dir(out, dataset)
    if models_dir is None:
        raise InputError(
            "cannot infer the models folder from the dataset or summary.json: pass --models",
            file=str(dataset),
        )
    return frames, results, sorted(run_objs), scenes, models_dir


def _frame(sid: int, iid: int, scenes: dict, cache: dict, dataset: Path) -> _Frame:
    """The frame ``(sid, iid)``; an InputError when the dataset lacks its scene, GT or camera."""
    if sid not in scenes:
        raise InputError(
            f"scene {sid} of the run is not in the dataset (have {sorted(scenes)})",
            file=str(dataset),
        )
    if sid not in cache:
        cache[sid] = _Scene.read(scenes[sid])
    sc = cache[sid]
    if iid not in sc.gt or iid not in sc.cams:
        raise InputError(
            f"image {iid} of the run has no ground truth / camera",
            file=str(sc.path / "scene_gt.json"),
            field=str(iid),
        )
    return _Frame(sid, iid, sc, sc.cams[iid].K, 640.0 / sc.width)


def _mpgpose_estimate(ev: _Evaluation, key: tuple[int, int, int], mix) -> tuple:
    """``(R, t, extra)``: results.csv's pose of ``key`` or else the mixture's chosen mode
    (``None, None`` for neither), and the row's times (results.csv, mixture meta timings)."""
    R = t = None
    extra: dict = {"features_s": math.nan, "reasoning_s": math.nan, "time_s": math.nan}
    if key in ev.results:
        _, R, t, tm = ev.results[key]
        extra["time_s"] = tm
    elif mix is not None:
        mode = _mixture_mode(mix)
        if mode is not None:
            R, t = mode
    if mix is not None:
        tim = mix.meta.get("timings", {}) if isinstance(mix.meta, dict) else {}
        if isinstance(tim, dict):
            for k in ("features_s", "reasoning_s"):
                v = tim.get(k)
                if isinstance(v, int | float):
                    extra[k] = float(v)
    return R, t, extra


def _score_uncertainty(ev: _Evaluation, fr: _Frame, oid: int, mix, gts, rows) -> list:
    """Add NLL, GT log density, HDR mass and coverage flags of ``mix`` to ``rows`` (one per GT
    instance, in place); the HDR inside flags (n_levels,) of each row."""
    mdl = ev.models[oid]
    q_gt = np.stack([matrix_to_quat(g.R_cam_obj) for _, g in gts])
    t_gt = np.stack([g.t_cam_obj for _, g in gts])
    rng = np.random.default_rng([ev.seed, fr.sid, fr.iid, oid, 0])
    Rs, ts = (mdl.R_sym, mdl.t_sym) if mdl.has_symmetry else (None, None)
    inside, ld, _, mass = hdr_coverage(mix, q_gt, t_gt, NOMINAL_LEVELS, ev.n_samples, rng, Rs, ts)
    nl = nll(mix, q_gt, t_gt, Rs, ts)
    for j, r in enumerate(rows):
        r["nll"] = float(nl[j])
        r["log_density_gt"] = float(ld[j])
        r["hdr_mass_gt"] = float(mass[j])
        for lev in COVERAGE_LEVELS:
            r[f"hdr_{round(lev * 100)}"] = bool(
                inside[j, int(np.argmin(np.abs(NOMINAL_LEVELS - lev)))]
            )
    return [inside[j] for j in range(len(rows))]


def _mpgpose_rows(ev: _Evaluation, fr: _Frame, oid: int, gts) -> tuple[list[dict], list]:
    """The ``mpgpose`` rows of object ``oid`` in frame ``fr`` and their HDR inside flags."""
    stem = object_stem(ev.out, fr.sid, fr.iid, oid)
    mp = Path(str(stem) + ".mixture.json")
    mix = load_mixture(mp) if mp.is_file() else None
    R, t, extra = _mpgpose_estimate(ev, (fr.sid, fr.iid, oid), mix)
    rows = _assign("mpgpose", fr.sid, fr.iid, oid, gts, ev.models[oid], fr.K, fr.mspd_scale,
                   R, t, extra)  # fmt: skip
    inside = [] if mix is None else _score_uncertainty(ev, fr, oid, mix, gts, rows)
    return rows, inside


def _baseline_rows(ev: _Evaluation, fr: _Frame, oid: int, gts) -> list[dict]:
    """Rows of the baselines (``pnp``, ``kabsch_icp``) on the object's saved matches."""
    mdl = ev.models[oid]
    mt = Path(str(object_stem(ev.out, fr.sid, fr.iid, oid)) + ".matches.npz")
    matches = load_matches(mt) if mt.is_file() else None
    rows: list[dict] = []
    for mi, method in enumerate(ev.methods[1:], start=1):
        R = t = None
        extra: dict = {"time_s": math.nan}
        if matches is not None:
            rng = np.random.default_rng([ev.seed, fr.sid, fr.iid, oid, mi])
            if method == "pnp":
                res = pnp_ransac(matches.uv, matches.p_obj, matches.K, rng)
            else:
                res = kabsch_icp(matches, rng, mdl.surface, mdl.points.diameter, fr.depth())
            extra = {
                "icp_source": res.info.get("icp_source", ""),
                "time_s": res.time_s,
                "n_matches": res.info.get("n_matches", 0),
                "n_inliers": res.info.get("n_inliers", 0),
            }
            if res.success:
                R, t = res.R, res.t
        rows += _assign(method, fr.sid, fr.iid, oid, gts, mdl, fr.K, fr.mspd_scale, R, t, extra)
    return rows


def _frame_rows(ev: _Evaluation, fr: _Frame) -> tuple[list[dict], list]:
    """Every method's rows of one frame (per object: mpgpose, then the baselines) and the HDR
    inside flags of its mpgpose rows that have a mixture."""
    rows: list[dict] = []
    inside: list = []
    for oid in ev.objects:
        gts = fr.targets(oid, ev.min_visib)
        if not gts:
            continue
        prow, pin = _mpgpose_rows(ev, fr, oid, gts)
        rows += prow
        inside += pin
        if len(ev.methods) > 1:
            rows += _baseline_rows(ev, fr, oid, gts)
    return rows, inside


def evaluate_run(
    out: str | Path,
    dataset: str | Path,
    models: str | Path | None = None,
    *,
    baselines: bool = True,
    n_samples: int = 1000,
    seed: int = 0,
    max_points: int = 2000,
    max_sym_disc_step: float = M.MAX_SYM_DISC_STEP,
    min_visib: float = 0.1,
    log=None,
) -> dict:
    """Score an ``estimate`` output folder against a BOP dataset.

    Parameters
    ----------
    out : path
        The ``mpgpose estimate`` output folder (layout in ``docs/outputs.md``).
    dataset : path
        BOP scene folder or split folder (as given to ``estimate``).
    models : path, optional
        BOP ``models/`` folder (meshes in mm + ``models_info.json``); inferred when omitted
        (:func:`infer_models_dir`), an :class:`InputError` if that fails.
    baselines : bool
        Also run ``pnp`` and ``kabsch_icp`` on the saved matches.
    n_samples : int
        Samples per mixture for the HDR thresholds.
    seed : int
        Base seed: each (scene, image, object) draws from ``default_rng([seed, scene, im, obj,
        method])``, so results do not depend on the order of evaluation.
    max_points : int
        Cap of the random model-point subset (the convex hull is always added; see
        :mod:`.metrics`).
    max_sym_disc_step : float
        Discretization of continuous symmetries (BOP: 0.01).
    min_visib : float
        GT instances with ``visib_fract`` (``scene_gt_info.json``) below this are not targets
        (BOP: 0.1); without ``scene_gt_info.json`` every instance is one.
    log : callable, optional
        Progress messages (one string per frame).

    Returns
    -------
    dict
        ``format``, ``settings``, ``rows`` (one per method and GT instance, keys
        :data:`ROW_COLUMNS`), ``summary`` {method: metrics}, ``per_object`` {method: {obj_id:
        metrics}}, ``calibration`` (nominal levels, empirical (= observed) coverage, stderr, n),
        ``errors`` {method: {rotation_deg, translation_mm, mssd_mm}} lists for
        :func:`mpgpose.plots.evaluation.plot_evaluation`.
    """
    out, dataset = Path(out), Path(dataset)
    frames, results, objs, scenes, models_dir = _read_run(out, dataset, models, n_samples)
    ev = _Evaluation(
        out=out, results=results, objects=objs,
        models=_load_models(models_dir, objs, max_points, seed, max_sym_disc_step),
        methods=list(METHODS) if baselines else ["mpgpose"], n_samples=n_samples, seed=seed,
        min_visib=min_visib,
    )  # fmt: skip
    rows: list[dict] = []
    inside_all: list[np.ndarray] = []
    cache: dict[int, _Scene] = {}
    for n_frame, (sid, iid, status) in enumerate(frames):
        frows, finside = _frame_rows(ev, _frame(sid, iid, scenes, cache, dataset))
        rows += frows
        inside_all += finside
        if log is not None:
            log(f"[{n_frame + 1}/{len(frames)}] scene {sid} image {iid} ({status})")
    settings = {
        "out": str(out), "dataset": str(dataset), "models": str(models_dir),
        "baselines": bool(baselines), "samples": int(n_samples), "seed": int(seed),
        "min_visib": float(min_visib), "max_points": int(max_points),
        "max_sym_disc_step": float(max_sym_disc_step), "objects": objs, "frames": len(frames),
    }  # fmt: skip
    return _assemble_report(settings, ev.methods, objs, rows, inside_all)


def _assemble_report(settings: dict, methods: list[str], objs: list[int], rows: list[dict],
                     inside_all: list) -> dict:  # fmt: skip
    """The report dict of :func:`evaluate_run` from its rows and the HDR inside flags."""
    inside_all_arr = (
        np.stack(inside_all) if inside_all else np.zeros((0, len(NOMINAL_LEVELS)), bool)
    )
    calib = calibration_curve(inside_all_arr, NOMINAL_LEVELS)
    summary = {m: summarize([r for r in rows if r["method"] == m], m) for m in methods}
    if "mpgpose" in summary and calib["n"]:
        summary["mpgpose"]["calibration_max_abs_dev"] = float(
            np.max(np.abs(calib["empirical"] - calib["nominal"]))
        )
    per_object = {
        m: {
            str(o): summarize([r for r in rows if r["method"] == m and r["obj_id"] == o], m)
            for o in objs
        }
        for m in methods
    }
    return {
        "format": FORMAT,
        "settings": settings,
        "methods": methods,
        "summary": summary,
        "per_object": per_object,
        "calibration": {
            k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in calib.items()
        },
        "errors": {
            m: {
                name: [r[col] for r in rows if r["method"] == m]
                for name, col in _ERROR_ARRAYS.items()
            }
            for m in methods
        },
        "rows": rows,
    }


def _stat(vals, fn) -> float:
    a = np.asarray([v for v in vals if v is not None], dtype=float)
    a = a[np.isfinite(a)]
    return float(fn(a)) if a.size else math.nan


def summarize(rows: list[dict], method: str) -> dict:
    """Metrics over a set of rows of one method (see docs/evaluation.md for every key).

    Errors (means, medians) are over estimated instances; recalls are over all GT instances
    (missing = wrong). Times are per frame: the sum of the method's per-object times of a
    frame (mpgpose: ``features_s`` and ``reasoning_s`` summed over its objects; the estimator
    charges the frame's shared SIFT detection to the first object only).
    """
    n = len(rows)
    est = [r for r in rows if r["estimated"]]
    s: dict = {"n_gt": n, "n_estimated": len(est)}
    for k in ERROR_COLUMNS:
        vals = [r[k] for r in est]
        s[f"{k}_mean"] = _stat(vals, np.mean)
        s[f"{k}_median"] = _stat(vals, np.median)
    mssd_m = np.array([r["mssd_mm"] / MM for r in rows], dtype=float)
    diam = np.array([r["diameter_mm"] / MM for r in rows], dtype=float)
    mspd = np.array([r["mspd_px"] for r in rows], dtype=float)
    scale = np.array([r["mspd_scale"] for r in rows], dtype=float)
    rec_mssd = (
        M.recalls(mssd_m, M.MSSD_THRESHOLDS[None] * diam[:, None]) if n else np.full(10, math.nan)
    )
    rec_mspd = (
        M.recalls(mspd, M.MSPD_THRESHOLDS_PX[None] * scale[:, None]) if n else np.full(10, math.nan)
    )
    s["recall_mssd"] = float(np.mean(rec_mssd))
    s["recall_mspd"] = float(np.mean(rec_mspd))
    s["ar_mssd_mspd"] = 0.5 * (s["recall_mssd"] + s["recall_mspd"])
    s["recall_mssd_0.1d"] = float(rec_mssd[1])
    s["recall_mssd_per_threshold"] = [float(x) for x in rec_mssd]
    s["recall_mspd_per_threshold"] = [float(x) for x in rec_mspd]
    for k in ("add", "adds", "add_or_adds"):
        e = np.array([r[f"{k}_mm"] / MM for r in rows], dtype=float)
        s[f"recall_{k}_0.1d"] = float(M.recalls(e, (0.1 * diam)[:, None])[0]) if n else math.nan
    # times per frame
    frames: dict[tuple[int, int], list[dict]] = {}
    for r in rows:
        frames.setdefault((r["scene_id"], r["im_id"]), []).append(r)
    if method == "mpgpose":
        f_s = [_stat([r["features_s"] for r in fr], np.sum) for fr in frames.values()]
        r_s = [_stat([r["reasoning_s"] for r in fr], np.sum) for fr in frames.values()]
        img = [_stat([r["time_s"] for r in fr], np.max) for fr in frames.values()]
        s["features_s_per_frame"] = _stat(f_s, np.mean)
        s["reasoning_s_per_frame"] = _stat(r_s, np.mean)
        s["time_s_per_frame"] = (
            s["features_s_per_frame"] + s["reasoning_s_per_frame"]
            if np.isfinite(s["features_s_per_frame"])
            else _stat(img, np.mean)
        )
        have = [r for r in rows if r["nll"] is not None and np.isfinite(r["nll"])]
        s["n_mixtures"] = sum(1 for r in rows if r["hdr_50"] is not None)
        s["nll_mean"] = _stat([r["nll"] for r in have], np.mean)
        s["nll_median"] = _stat([r["nll"] for r in have], np.median)
        for lev in COVERAGE_LEVELS:
            k = f"hdr_{round(lev * 100)}"
            v = [r[k] for r in rows if r[k] is not None]
            s[f"coverage_{round(lev * 100)}"] = float(np.mean(v)) if v else math.nan
    else:
        per = [_stat([r["time_s"] for r in fr], np.sum) for fr in frames.values()]
        s["time_s_per_frame"] = _stat(per, np.mean)
    return s


__all__ = [
    "ERROR_COLUMNS",
    "FORMAT",
    "METHODS",
    "ROW_COLUMNS",
    "evaluate_run",
    "infer_models_dir",
    "summarize",
]
