"""One frame's work, wherever it runs: this process, a pool process or a Dask worker.

Each process holds the run's state once (models, configurations, detections, the estimator;
:func:`init_process`, called by every executor's worker set-up in :mod:`mpgpose.pipeline.run`
and :mod:`mpgpose.pipeline.distributed`); :func:`compute_frame` loads a frame, estimates it
with a generator seeded from ``(seed, scene_id, im_id)`` only, and renders its files in memory;
a frame that raises becomes a record by :func:`failed_record`. Writing the files into the
output folder is the client's (:func:`mpgpose.pipeline.run.commit_frame`).
"""

from __future__ import annotations

import io
import json
import logging
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, MpgposeError
from ..io.atomic import write_bytes_atomic, write_text_atomic
from ..units import MM
from .frames import LoadedFrame, SceneFrames, load_single_frame
from .regions import read_detections

DONE_JSON = "done.json"
"""Written last into a frame folder: the frame is finished."""
# spawn keys of the per-frame seed: estimator, samples, plots
_SEED_ESTIMATE, _SEED_SAMPLES, _SEED_PLOTS = 0, 1, 2


@dataclass
class FrameJob:
    """One frame to process: ``scene_dir`` (None for a single frame) and its ids."""

    scene_id: int
    im_id: int
    scene_dir: Path | None = None


# ---------------------------------------------------------------------- models
def load_models(paths: list[Path], obj_ids: list[int] | None = None) -> dict:
    """``obj_id -> ObjectModel`` for ``--model`` paths (taught folders or BOP models folders).

    A BOP folder contributes all its objects (or those in ``obj_ids``); a taught folder its one
    object. Two paths giving the same object id are an error.
    """
    from ..objects.model import find_models, load_model

    models: dict = {}
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise InputError("model not found", file=str(p))
        if p.is_dir() and (p / "features.json").is_file():
            ms = [load_model(p)]
        elif p.is_dir():
            srcs = find_models(p)
            ids = [s.obj_id for s in srcs if not obj_ids or s.obj_id in obj_ids]
            ms = [load_model(p, obj_id=i) for i in ids]
        else:
            ms = [load_model(p)]
        for m in ms:
            if m.obj_id in models:
                raise InputError(f"object {m.obj_id} given twice by --model", file=str(p))
            models[m.obj_id] = m
    if not models:
        raise InputError("no model loaded (check --model and --obj-id)", field="--model")
    return models


# ---------------------------------------------------------------------- geometry helpers
def mixture_to_frame(m, R_out_cam: np.ndarray):
    """The mixture of ``T_out_obj = R_out_cam ∘ T_cam_obj`` for a fixed rotation ``R_out_cam``.

    Exact for the components (tangent ``r ⊗ p``, chart coordinates unchanged, translation mean
    and covariance rotated: ``cov' = T cov Tᵀ``, ``T = blkdiag(I, R)``); the uniform component's
    box becomes the axis-aligned box bounding the rotated box (a slightly larger volume).
    """
    from ..geometry import matrix_to_quat, qmul
    from ..mpg.mixture import MPG, Box

    R = np.asarray(R_out_cam, np.float64)
    if np.array_equal(R, np.eye(3)):
        return m.copy()
    r = matrix_to_quat(R)
    T = np.eye(6)
    T[3:, 3:] = R
    tangent = qmul(np.broadcast_to(r, m.tangent.shape), m.tangent)
    mean = m.mean.copy()
    mean[:, 3:] = m.mean[:, 3:] @ R.T
    cov = T @ m.cov @ T.T
    box = None
    if m.box is not None:
        corners = np.array(np.meshgrid(*zip(m.box.lo, m.box.hi, strict=True))).reshape(3, -1).T
        rc = corners @ R.T
        box = Box(rc.min(axis=0), rc.max(axis=0))
    meta = dict(m.meta)
    meta["R_out_cam"] = R.reshape(-1).tolist()
    return MPG(tangent, mean, 0.5 * (cov + np.swapaxes(cov, -1, -2)), m.log_weight.copy(),
               m.uniform_log_weight, box, meta)  # fmt: skip


def mode_pose(m) -> tuple[float, np.ndarray, np.ndarray] | None:
    """``(mass, R (3,3), t (3,) m)`` of the mixture's chosen mode; None without components.

    The mode and its mass follow :func:`mpgpose.mpg.modes.main_mode` (components within
    Mahalanobis distance 2 of the heaviest one counted together; ``docs/outputs.md``); the pose
    is the heaviest member's mean pose ``from_chart(tangent, mean[:3])``, ``mean[3:]``.
    """
    from ..geometry import quat_to_matrix
    from ..mpg.modes import main_mode

    mode = main_mode(m)
    if mode is None:
        return None
    return mode.mass, quat_to_matrix(mode.q), mode.t.copy()


# ---------------------------------------------------------------------- per-process state
_STATE: dict = {}


def init_process(payload: dict) -> None:
    """Worker initializer: load models, configs and detections once per process."""
    _STATE.clear()
    _STATE.update(payload)
    if _STATE.get("models") is None:
        # the parent process loaded these models first and printed their warnings (a missing
        # texture): one line per run, not one more per worker
        mesh_log = logging.getLogger("mpgpose.objects.mesh")
        was, mesh_log.disabled = mesh_log.disabled, True
        try:
            _STATE["models"] = load_models(payload["model_paths"], payload["obj_ids"])
        finally:
            mesh_log.disabled = was
    det = payload.get("detections_path")
    _STATE["detections"] = read_detections(det) if det is not None else None
    _STATE["scenes"] = {}


def reset_process() -> None:
    """Forget this process's state (models, configs, scenes) at the end of a run."""
    _STATE.clear()


def _scene(job: FrameJob) -> SceneFrames:
    key = (job.scene_id, str(job.scene_dir))
    sc = _STATE["scenes"].get(key)
    if sc is None:
        sc = SceneFrames(job.scene_dir, job.scene_id, _STATE["source"], _STATE["frame_cfg"],
                         _STATE["detections"], _STATE["gt_boxes"])  # fmt: skip
        _STATE["scenes"][key] = sc
    return sc


def _load(job: FrameJob) -> LoadedFrame:
    available = sorted(_STATE["models"])
    only = _STATE["obj_ids"]
    if job.scene_dir is None:
        single = _STATE["single"]  # a mpgpose.pipeline.run.SingleFrame
        lf = load_single_frame(single.camera, _STATE["frame_cfg"], rgb=single.rgb,
                               depth=single.depth, left=single.left, right=single.right,
                               scene_id=job.scene_id, im_id=job.im_id)  # fmt: skip
        f = lf.frame
        dets = [d for d in (_STATE["detections"] or [])
                if d.scene_id == job.scene_id and d.im_id == job.im_id]  # fmt: skip
        ids = sorted({d.obj_id for d in dets}) or available
        keep = set(available) & (set(only) if only else set(available))
        f.objects = [i for i in ids if i in keep]
        if _STATE["detections"] is not None:
            from .regions import regions_from_detections

            reg = regions_from_detections(dets, f.depth.shape,
                                          _STATE["frame_cfg"].min_detection_score)  # fmt: skip
            f.regions = {k: v for k, v in reg.items() if k in f.objects}
        return lf
    lf = _scene(job).load(job.im_id, available, only)
    if lf.frame.regions and not np.array_equal(lf.R_out_cam, np.eye(3)):
        raise InputError("regions (--detections/--gt-boxes) are not supported for raw stereo "
                         "pairs, which are rectified on loading", field="--detections")  # fmt: skip
    return lf


def _frame_seed(scene_id: int, im_id: int, purpose: int, obj_id: int = 0) -> np.random.Generator:
    ss = np.random.SeedSequence(_STATE["seed"], spawn_key=(scene_id, im_id, purpose, obj_id))
    return np.random.default_rng(ss)


def _npz_bytes(arrays: dict) -> bytes:
    b = io.BytesIO()
    np.savez(b, **arrays)
    return b.getvalue()


def _matches_arrays(matches: dict, K: np.ndarray) -> dict:
    def arr(key, shape, dtype=np.float64):
        v = matches.get(key) if matches else None
        return np.zeros(shape, dtype) if v is None else np.asarray(v, dtype)

    return {
        "uv": arr("uv", (0, 2)),
        "p_obj": arr("p_obj", (0, 3)),
        "p_cam": arr("p_cam", (0, 3)),
        "kind": arr("kind", (0,), np.int64),
        "K": np.asarray(K, np.float64),
    }


def _write_frame(job: FrameJob, lf: LoadedFrame, ests: list, time_s: float, dest: Path) -> dict:
    """Write one frame's files into ``dest`` (a fresh folder), ``done.json`` last."""
    from ..io.mixture_files import save_mixture, save_samples

    f = lf.frame
    rows, objects = [], []
    feat_s = reas_s = 0.0
    for est in sorted(ests, key=lambda e: e.obj_id):
        oid = int(est.obj_id)
        if oid not in f.objects:
            raise RuntimeError(f"estimator returned object {oid}, not among the frame's "
                               f"objects {f.objects}")  # fmt: skip
        if oid in objects:
            raise RuntimeError(f"estimator returned object {oid} twice")
        objects.append(oid)
        stem = dest / f"obj_{oid:06d}"
        m = mixture_to_frame(est.mixture, lf.R_out_cam)
        timings = {k: float(v) for k, v in (est.timings or {}).items()}
        meta = dict(m.meta)
        meta.setdefault("timings", timings)
        meta.setdefault("trace", [])
        meta.setdefault("features_used", len(meta["trace"]))
        meta.update({"scene_id": job.scene_id, "im_id": job.im_id, "obj_id": oid,
                     "source": f.source})  # fmt: skip
        m.meta = meta
        save_mixture(m, Path(str(stem) + ".mixture.json"))
        if _STATE["samples"] > 0:
            rng = _frame_seed(job.scene_id, job.im_id, _SEED_SAMPLES, oid)
            q, t, comp = m.sample(_STATE["samples"], rng)
            save_samples(Path(str(stem) + ".samples.csv"), q, t, comp)
        write_bytes_atomic(Path(str(stem) + ".matches.npz"),
                           _npz_bytes(_matches_arrays(est.matches, f.K)))  # fmt: skip
        if _STATE["plots"]:
            from ..plots.frame import plot_frame_posteriors

            plot_frame_posteriors(
                est.mixture, list(est.feature_mixtures or []),
                Path(str(stem) + ".posterior.png"),
                rng=_frame_seed(job.scene_id, job.im_id, _SEED_PLOTS, oid),
                camera=f.K, image=f.rgb, model=_STATE["models"].get(oid),
                title=f"scene {job.scene_id}, image {job.im_id}, object {oid}",
            )  # fmt: skip
        feat_s += float(timings.get("features_s", 0.0))
        reas_s += float(timings.get("reasoning_s", 0.0))
        mp = mode_pose(m)
        if mp is not None:
            w, R, t = mp
            rows.append({"obj_id": oid, "score": w, "R": R.reshape(-1).tolist(),
                         "t_mm": (t * MM).tolist()})  # fmt: skip
    done = {
        "format": "mpgpose.done/1",
        "scene_id": job.scene_id,
        "im_id": job.im_id,
        "source": f.source,
        "objects": objects,
        "time_s": time_s,
        "features_s": feat_s,
        "reasoning_s": reas_s,
        "results": rows,
    }
    write_text_atomic(dest / DONE_JSON, json.dumps(done, indent=1) + "\n")
    return done


def failed_record(rec: dict, exc: BaseException, debug: bool | None = None) -> dict:
    """``rec`` marked failed by ``exc`` (one-line reason; internal errors name the type).

    The traceback is kept when ``debug`` (default: this process's ``--debug`` setting).
    """
    text = str(exc).splitlines()[0] if str(exc).strip() else ""
    reason = text if isinstance(exc, MpgposeError) else type(exc).__name__
    if text and not isinstance(exc, MpgposeError):
        reason = f"{reason}: {text}"
    rec.update({"status": "failed", "reason": reason,
                "user_error": isinstance(exc, MpgposeError), "objects": []})  # fmt: skip
    if _STATE.get("debug") if debug is None else debug:
        rec["traceback"] = "".join(traceback.format_exception(exc))
    return rec


def compute_frame(job: FrameJob) -> dict:
    """Estimate one frame and render its files in memory; never raises: returns a record.

    Runs wherever frames are computed (this process, a pool process or a Dask worker; the
    per-process state comes from :func:`init_process`). The files are rendered by
    :func:`_write_frame` into a private temporary folder and read back, so their bytes do not
    depend on where the frame ran; :func:`mpgpose.pipeline.run.commit_frame` writes them into
    the output folder.

    Returns
    -------
    dict
        ``scene_id``, ``im_id``, ``status`` (``done``/``failed``), ``reason``, ``user_error``,
        ``objects``, ``time_s``, ``features_s``, ``reasoning_s``, ``results`` and, when done,
        ``files``: ``[(name, bytes), ...]`` with ``done.json`` last.
    """
    rec = {"scene_id": job.scene_id, "im_id": job.im_id}
    try:
        t0 = time.perf_counter()
        lf = _load(job)
        rng = _frame_seed(job.scene_id, job.im_id, _SEED_ESTIMATE)
        ests = _STATE["estimator"].estimate_frame(lf.frame, _STATE["models"],
                                                  _STATE["est_cfg"], rng)  # fmt: skip
        time_s = time.perf_counter() - t0
        with tempfile.TemporaryDirectory(prefix="mpgpose-frame-") as d:
            done = _write_frame(job, lf, list(ests), time_s, Path(d))
            names = sorted(p.name for p in Path(d).iterdir() if p.name != DONE_JSON)
            files = [(n, (Path(d) / n).read_bytes()) for n in [*names, DONE_JSON]]
        rec.update(done)
        rec.update({"status": "done", "reason": "", "files": files})
    except Exception as exc:  # recorded, the caller decides whether to stop
        failed_record(rec, exc)
    return rec
